"""Tests of the CrutchGait-v0 environment and its perturbations (real plugins, no mocks)."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.envs.mujoco.utils import check_mujoco_reset_state
from gymnasium.utils.env_checker import check_env

import crutchenv
from crutchenv.body import Body
from crutchenv.bdf2 import has_step
from crutchenv.env import (ACCURATE_PHYSICS, DEFAULT_PHYSICS, ENV_ID, FAST_PHYSICS,
                           IMPLICITFAST_PHYSICS, INTEGRATORS, CrutchGaitEnv,
                           default_reference_path, register_envs)
from crutchenv.perturb import (ActionDelay, ObservationNoise, Push, RandomPushes,
                               ground_height, ground_profile, ground_slope, ground_step)
from crutchenv.references import ENV_REFERENCES, load_reference, reference_path
from crutchenv.solution import Solution, package_versions

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def synthetic_solution(n: int = 21, cycle: float = 1.0, speed: float = 0.6) -> Solution:
    """A short, kinematically consistent gait-like cycle around the stand keyframe:
    the hip moves forward at ``speed`` while trunk, hip and shoulder oscillate;
    velocities are the exact derivatives; activations and excitations 0.1-0.2."""
    m = crutchenv.load_model()
    t = np.linspace(0.0, cycle, n)
    w = 2 * np.pi / cycle
    amp = np.array([0.0, 0.0, 0.05, 0.1, 0.1])
    q = np.tile(m.key("stand").qpos, (n, 1)) + amp * np.sin(w * t)[:, None]
    q[:, 0] = speed * t
    qd = amp * w * np.cos(w * t)[:, None]
    qd[:, 0] = speed
    act = 0.15 + 0.05 * np.sin(w * t)[:, None] * np.ones(6)
    nodes = np.array([0, 2, 10, 12, n - 1])
    return Solution(
        t=t, x=np.hstack([q, qd, act]), u=act.copy(),
        phase_names=["double_support_1", "crutch_stance", "double_support_2", "foot_stance"],
        phase_contacts=[(True, True), (True, False), (True, True), (False, True)],
        phase_durations=np.diff(t[nodes]), phase_start_nodes=nodes, objective=0.2,
        status="synthetic", success=True, iterations=0, solve_time=0.0,
        options={"speed": speed}, model_params=crutchenv.model_parameters(m),
        versions=package_versions())


def stand_env(**kwargs) -> CrutchGaitEnv:
    """The environment started from the keyframe ``stand`` (no reference gait),
    whatever default reference gait the package ships."""
    return CrutchGaitEnv(reference="stand", **kwargs)


@pytest.fixture(scope="module")
def reference() -> Solution:
    return synthetic_solution()


def rollout(env, seed: int, n: int, actions=None):
    """Observations of n steps after reset(seed) (random actions from a seeded space)."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for i in range(n):
        a = env.action_space.sample() if actions is None else actions[i]
        obs, reward, terminated, truncated, _ = env.step(a)
        out.append(obs)
        if terminated or truncated:
            break
    return np.array(out)


# ----------------------------------------------------------------------------- API

def test_check_env_and_reset_state_stand():
    env = CrutchGaitEnv(reference="stand")
    check_env(env, skip_render_check=True)
    check_mujoco_reset_state(env)
    assert env.observation_space.shape == (15,)
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (6,), np.float32)
    assert env.dt == pytest.approx(0.01) and env.metadata["render_fps"] == 100


def test_check_env_with_reference(reference):
    env = CrutchGaitEnv(reference=reference, tracking_weight=1.0)
    check_env(env, skip_render_check=True)
    check_mujoco_reset_state(env)
    assert env.observation_space.shape == (17,)
    assert env.observation_structure["phase"] == 2
    assert env.target_speed == pytest.approx(0.6)


def test_make_after_import_and_register_idempotent():
    register_envs()
    register_envs()
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 1000
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for key in ("x_position", "grf_foot", "grf_crutch_tip", "activations", "phase"):
        assert key in info
    env.close()


def test_default_reference_is_the_shipped_low_sci_gait():
    assert default_reference_path("low") == reference_path(ENV_REFERENCES["low"])
    assert default_reference_path("low").is_file()     # crutchenv/data/low_brisk.npz
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    ref = env.unwrapped.reference
    assert ref is not None and obs.shape == (17,) and info["phase"] == 0.0
    assert ref == load_reference(ENV_REFERENCES["low"])
    np.testing.assert_allclose(env.unwrapped.data.qpos, ref.x[0, :5], atol=5e-3)
    assert env.unwrapped.target_speed == pytest.approx(ref.speed)
    env.close()


def test_default_reference_high_falls_back_to_stand_while_missing(tmp_path, monkeypatch):
    # the shipped gait is used while it is there ...
    shipped = CrutchGaitEnv(Body(sci="high"))
    assert shipped.reference is not None and shipped.reference.options.get("sci") == "high"
    # ... and with the data folder pointed at an empty directory the environment
    # falls back to the keyframe (the branch a fresh checkout without data takes)
    empty = tmp_path / "data"
    empty.mkdir()
    monkeypatch.setattr(crutchenv.references, "reference_path",
                        lambda name: empty / f"{name}.npz")
    assert default_reference_path("high") is None and default_reference_path("low") is None
    env = CrutchGaitEnv(Body(sci="high"))
    obs, info = env.reset(seed=0)
    assert env.reference is None and obs.shape == (15,) and info["phase"] is None
    assert env.observation_space.shape == (15,)
    # the keyframe, within the reset noise (5e-3)
    np.testing.assert_allclose(env.data.qpos, env.model.key("stand").qpos, atol=5e-3)
    np.testing.assert_array_equal(env.data.act, 0.0)
    with pytest.raises(FileNotFoundError, match="regenerate"):
        crutchenv.references.load_reference("high")
    assert default_reference_path("bogus") is None    # load_model reports the bad sci
    with pytest.raises(ValueError, match="sci"):
        CrutchGaitEnv({"sci": "bogus"})


def test_physics_arguments_and_default_control_rate():
    """The default is DEFAULT_PHYSICS (1 ms BDF2); ACCURATE_PHYSICS,
    IMPLICITFAST_PHYSICS, FAST_PHYSICS and a finer step take effect and keep
    the 100 Hz control rate.  From the keyframe (no noise), 0.4 s at constant
    excitation, each within about twice what it measured from the default:
    ACCURATE_PHYSICS (0.05 ms Euler) 0.03 mm / 0.00011 rad, a 0.5 ms BDF2 step
    0.005 mm / 0.000014 rad, IMPLICITFAST_PHYSICS 0.61 mm / 0.0019 rad and
    FAST_PHYSICS (2 ms implicitfast) 1.22 mm / 0.0038 rad; each differs by at
    least 5e-6 (it really runs another step or integrator)."""
    def run(**kw):
        env = CrutchGaitEnv(reference="stand", reset_noise_scale=0.0, **kw)
        env.reset(seed=0)
        out = []
        for _ in range(40):
            _, _, terminated, _, info = env.step(np.full(6, 0.3))
            assert not terminated
            out.append(env.data.qpos.copy())
        assert info["time"] == pytest.approx(0.4) and env.data.time == pytest.approx(0.4)
        return env, np.array(out)

    default, q_default = run()
    assert default.model.opt.timestep == 1e-3 and default.frame_skip == 10
    assert default.model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert has_step(default.model) and DEFAULT_PHYSICS == {"timestep": 1e-3,
                                                           "integrator": "BDF2"}
    assert default.dt == pytest.approx(0.01)
    implicit, q_implicit = run(**IMPLICITFAST_PHYSICS)
    assert implicit.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert not has_step(implicit.model) and implicit.frame_skip == 10
    fine, q_fine = run(**ACCURATE_PHYSICS)
    assert fine.model.opt.timestep == ACCURATE_PHYSICS["timestep"] == 5e-5
    assert fine.model.opt.integrator == INTEGRATORS[ACCURATE_PHYSICS["integrator"]] \
        == mujoco.mjtIntegrator.mjINT_EULER
    assert fine.frame_skip == 200 and fine.dt == pytest.approx(0.01)
    half, q_half = run(timestep=5e-4)
    assert half.model.opt.timestep == 5e-4 and half.frame_skip == 20
    fast, q_fast = run(**FAST_PHYSICS)
    assert FAST_PHYSICS == {"timestep": 2e-3, "integrator": "implicitfast"}
    assert fast.model.opt.timestep == 2e-3 and fast.frame_skip == 5
    assert fast.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert fast.dt == pytest.approx(0.01)
    for q, (mm, rad) in ((q_fine, (0.06e-3, 2.2e-4)), (q_half, (0.01e-3, 3e-5)),
                         (q_implicit, (1.2e-3, 3.8e-3)), (q_fast, (2.4e-3, 7.5e-3))):
        d = np.abs(q - q_default).max(axis=0)
        assert d[:2].max() < mm and d[2:].max() < rad and d.max() > 5e-6, d
    assert CrutchGaitEnv(reference="stand", timestep=0.001, frame_skip=4).dt == \
        pytest.approx(0.004)
    clone = pickle.loads(pickle.dumps(fast))
    assert clone.model.opt.timestep == 2e-3 and clone.frame_skip == 5
    assert clone.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    with pytest.raises(ValueError, match="timestep"):
        CrutchGaitEnv(reference="stand", timestep=0.0)
    with pytest.raises(ValueError, match="integrator"):
        CrutchGaitEnv(reference="stand", integrator="leapfrog")


def test_contact_outputs_match_plugin_outputs():
    env = stand_env()
    env.reset(seed=0)
    env.step(np.full(6, 0.2))
    layout = crutchenv.model.plugin_state_layout(env.model)
    assert layout is crutchenv.model.plugin_state_layout(env.model)     # cached
    assert set(layout) == {"grf_foot", "height_foot", "step_friction_foot", "normal_slopes_foot",
                           "grf_crutch_tip", "height_crutch_tip", "step_friction_crutch_tip",
                           "normal_slopes_crutch_tip", "passive_hip", "passive_shoulder"}
    ref = crutchenv.plugin_outputs(env.model, env.data)
    out = env.contact_outputs()
    for key, value in out.items():
        np.testing.assert_array_equal(value, ref[key])
    assert ref["grf_foot"][1] > 100.0                  # it stands on its feet


def test_observation_is_the_state_and_phase_and_a_new_array(reference):
    """Every observation is [qpos[1:], qvel, act] and, with a reference, the
    phase's (sin, cos), exactly; each is an array of its own (kept observations
    do not change with later steps)."""
    for env in (stand_env(), CrutchGaitEnv(reference=reference)):
        obs, _ = env.reset(seed=1)
        kept = []
        for k in range(3):
            d = env.data
            expected = [d.qpos[1:], d.qvel, d.act]
            if env.cycle_time is not None:
                angle = 2.0 * math.pi * env.gait_time / env.cycle_time
                expected.append([math.sin(angle), math.cos(angle)])
            np.testing.assert_array_equal(obs, np.concatenate(expected))
            kept.append((obs, obs.copy()))
            obs = env.step(np.full(6, 0.1 * (k + 1)))[0]
        assert all(np.array_equal(o, copy) for o, copy in kept)
        assert len({id(o) for o, _ in kept}) == len(kept)


def test_make_with_module_prefix_in_fresh_process():
    code = ("import gymnasium as gym; env = gym.make('crutchenv:CrutchGait-v0', "
            "reference='stand'); obs, info = env.reset(seed=0); "
            "assert obs.shape == (15,), obs.shape; assert info['phase'] is None")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_same_seed_same_trajectory():
    env = gym.make(ENV_ID, reference="stand")
    a, b = rollout(env, 7, 60), rollout(env, 7, 60)
    c = rollout(env, 8, 60)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_sync_vector_env():
    venv = gym.vector.SyncVectorEnv(
        [lambda: gym.make(ENV_ID, reference="stand") for _ in range(2)])
    obs, info = venv.reset(seed=[0, 1])
    assert obs.shape == (2, 15)
    for _ in range(5):
        obs, reward, term, trunc, info = venv.step(np.full((2, 6), 0.2, np.float32))
    assert obs.shape == (2, 15) and reward.shape == (2,)
    assert info["grf_foot"].shape == (2, 2)
    assert np.all(np.isfinite(obs))
    venv.close()


def test_a_reference_without_a_body_brings_its_own():
    """reference= alone: the environment simulates the body the gait was solved
    for (the high-SCI gait gets no hip muscles; check_reference_model agrees);
    an explicit body still overrides it."""
    path = reference_path("high")
    env = CrutchGaitEnv(reference=path, check_reference_model=True)
    assert env.body == Solution.load(path).body and env.body.sci == "high"
    assert CrutchGaitEnv(Body(), reference=path).body.sci == "low"
    assert CrutchGaitEnv(reference="stand").body == Body()


def test_pickle_roundtrip(reference):
    env = CrutchGaitEnv(Body(hip_strength=0.5), reference=reference)
    clone = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(env.reset(seed=3)[0], clone.reset(seed=3)[0])


# ----------------------------------------------------------------------------- actions

def test_actions_outside_range_are_clipped():
    env = stand_env()
    wild = np.array([2.0, -1.0, 0.5, 1.5, -0.2, 0.3])
    env.reset(seed=0)
    env.step(wild)
    np.testing.assert_array_equal(env.data.ctrl[:6], np.clip(wild, 0, 1))
    wild_run = rollout(env, 0, 20, [wild] * 20)
    clipped_run = rollout(env, 0, 20, [np.clip(wild, 0, 1)] * 20)
    np.testing.assert_array_equal(wild_run, clipped_run)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0, 0, 0], [0, 0, np.inf, 0, 0, 0],
                                 [0.1] * 5])
def test_bad_action_raises(bad):
    env = stand_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(bad))


def test_invalid_arguments_raise(tmp_path):
    with pytest.raises(ValueError, match="frame_skip"):
        stand_env(frame_skip=0)
    with pytest.raises(ValueError, match="reference"):
        CrutchGaitEnv(reference=42)
    with pytest.raises(ValueError, match="target_speed"):
        stand_env(target_speed=-1)
    with pytest.raises(ValueError, match="healthy_trunk_range"):
        stand_env(healthy_trunk_range=(1, 0))
    with pytest.raises(ValueError, match="phase"):
        stand_env(pushes=[Push(impulse=10, phase=0.3)])
    with pytest.raises(ValueError, match="body"):
        stand_env(pushes=[Push(impulse=10, time=0.3, body="head")])
    with pytest.raises(ValueError):
        CrutchGaitEnv(reference=tmp_path / "missing.npz")
    env = stand_env()
    with pytest.raises(ValueError, match="unknown"):
        env.reset(options={"bogus": 1})


# ----------------------------------------------------------------------------- reference

def _half_step_shift(env, x) -> np.ndarray:
    """-(v1 - v0) / 2: v0 the velocity of x, v1 the velocity after one mj_step
    from exactly x (reset with options['state'] starts there unchanged)."""
    env.reset(seed=0, options={"state": x})
    np.testing.assert_array_equal(env.data.qvel, x[5:10])
    mujoco.mj_step(env.model, env.data)
    return -0.5 * (env.data.qvel - x[5:10])


def test_start_velocity_is_half_a_step_back(reference):
    """At MuJoCo's own step (implicitfast) a gait start moves the velocity half
    a step back for its leapfrog stepping (crutchenv.model.leapfrog_start), by
    the step's own velocity change; qpos and act stay the gait's.  (The
    default BDF2 step starts at the gait's state itself: tests/test_bdf2.py.)"""
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, **IMPLICITFAST_PHYSICS)
    x0 = reference.x[0]
    shift = _half_step_shift(env, x0)
    assert np.abs(shift).max() > 1e-6        # this start has an acceleration
    env.reset(seed=0)
    np.testing.assert_allclose(env.data.qvel, x0[5:10] + shift, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.data.qpos, x0[:5], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(env.data.act, x0[10:])


def test_leapfrog_start_makes_a_constant_force_exact():
    """Semi-implicit Euler started with the velocity half a step back is exact
    for a body under a constant force (the leapfrog); started with the velocity
    at the positions' time it drifts by g dt t / 2.  RK4 is left alone."""
    xml = ('<mujoco><option timestep="0.01" integrator="{}"/><worldbody><body>'
           '<joint type="slide" axis="0 0 1"/><geom size="0.1" mass="1"/>'
           '</body></worldbody></mujoco>')
    m = mujoco.MjModel.from_xml_string(xml.format("implicitfast"))
    g, dt, n, v0 = 9.81, 0.01, 100, 2.0
    for start, expected_error in ((True, 0.0), (False, 0.5 * g * dt * n * dt)):
        d = mujoco.MjData(m)
        d.qvel[0] = v0
        mujoco.mj_forward(m, d)
        if start:
            crutchenv.model.leapfrog_start(m, d)
        for _ in range(n):
            mujoco.mj_step(m, d)
        t = n * dt
        assert d.qpos[0] - (v0 * t - 0.5 * g * t ** 2) == pytest.approx(-expected_error,
                                                                        abs=1e-9)
    m = mujoco.MjModel.from_xml_string(xml.format("RK4"))
    d = mujoco.MjData(m)
    d.qvel[0] = v0
    mujoco.mj_forward(m, d)
    crutchenv.model.leapfrog_start(m, d)
    assert d.qvel[0] == v0


def test_reference_start_state_and_phase(reference, tmp_path):
    path = reference.save(tmp_path / "ref.npz")
    # RK4: the start velocity is the gait's (the Euler family moves it half a
    # step back: test_start_velocity_is_half_a_step_back)
    env = CrutchGaitEnv(reference=str(path), reset_noise_scale=1e-3, integrator="RK4")
    obs, info = env.reset(seed=0)
    x0 = reference.x[0]
    np.testing.assert_allclose(env.data.qpos, x0[:5], atol=1e-3)
    np.testing.assert_allclose(env.data.qvel, x0[5:10], atol=1e-3)
    np.testing.assert_array_equal(env.data.act, x0[10:])
    np.testing.assert_allclose(obs[-2:], [0.0, 1.0], atol=1e-12)
    assert info["phase"] == 0.0
    for _ in range(25):
        obs, *_rest, info = env.step(reference.u[0])
    assert info["phase"] == pytest.approx(0.25)
    np.testing.assert_allclose(obs[-2:], [1.0, 0.0], atol=1e-9)
    # start elsewhere in the cycle; reference states continue over cycles
    env.reset(seed=0, options={"phase": 0.5})
    assert env.phase == pytest.approx(0.5)
    np.testing.assert_allclose(env.reference_state(0.5)[:5], reference.x[10, :5])
    assert env.reference_state(1.5)[0] == pytest.approx(reference.x[10, 0] + 0.6)
    np.testing.assert_allclose(env.reference_control(0.0), reference.u[0])


def test_tracking_term(reference):
    env = CrutchGaitEnv(reference=reference, tracking_weight=10.0)
    env.reset(seed=0, options={"state": reference.x[0] + np.r_[0, 0.02, 0.1, 0, 0, [0] * 11]})
    _, _, _, _, info = env.step(reference.u[0])
    assert info["reward_tracking"] < -0.05
    env.reset(seed=0, options={"state": reference.x[0]})
    _, _, _, _, info = env.step(reference.u[0])
    assert -0.05 < info["reward_tracking"] <= 0.0


def test_reward_terms_add_up(reference):
    """Every term recomputed from the simulation itself, with non-default weights:
    the velocity from root_x before and after the step over the control period
    (timestep x frame_skip), the effort from the activations (exponent 3), the
    tracking error against the reference interpolated here with np.interp."""
    w = dict(forward_reward_weight=2.5, effort_weight=0.7, p=3.0,
             healthy_reward=0.4, tracking_weight=3.0, target_speed=0.8)
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, **w)
    env.reset(seed=0)
    dt = env.model.opt.timestep * env.frame_skip
    for action in (np.full(6, 0.3), np.linspace(0.0, 1.0, 6)):
        x_before = float(env.data.qpos[0])
        _, reward, terminated, _, info = env.step(action)
        assert not terminated
        v = (float(env.data.qpos[0]) - x_before) / dt
        assert abs(v) > 1e-3                               # it moves: the term is not trivial
        forward = 2.5 * (1 - ((v - 0.8) / 0.8) ** 2)
        effort = 0.7 * float(np.sum(np.abs(env.data.act) ** 3))
        t = float(env.data.time)                           # gait time: reset at phase 0
        q_ref = [np.interp(t, reference.t, reference.x[:, j]) for j in range(1, 5)]
        tracking = 3.0 * float(np.sum((env.data.qpos[1:] - q_ref) ** 2))
        assert tracking > 0 and effort > 0
        assert info["x_velocity"] == pytest.approx(v, rel=1e-12)
        assert info["reward_forward"] == pytest.approx(forward, rel=1e-9)
        assert info["reward_survive"] == 0.4
        assert info["reward_effort"] == pytest.approx(-effort, rel=1e-9)
        assert info["reward_tracking"] == pytest.approx(-tracking, rel=1e-9)
        assert reward == pytest.approx(forward + 0.4 - effort - tracking, rel=1e-9)


# ----------------------------------------------------------------------------- falls

def test_large_push_falls_and_terminates():
    def episode(pushes):
        env = gym.make(ENV_ID, reference="stand", pushes=pushes)
        obs, _ = env.reset(seed=0)
        for i in range(1000):
            obs, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))
            assert np.all(np.isfinite(obs)) and math.isfinite(reward)
            if terminated or truncated:
                break
        assert terminated and not truncated
        assert not (-1.2 < info["trunk_angle"] < 0.7 and 0.6 < info["hip_height"] < 1.3)
        return i, info["x_position"]
    # unexcited, the model sinks backward within about 1.4 s; a 120 N s forward push
    # throws it forward and down much sooner
    steps_free, x_free = episode(())
    steps_push, x_push = episode([Push(impulse=(120.0, 0.0), time=0.1, duration=0.1)])
    assert steps_push < 0.7 * steps_free
    assert x_push > x_free + 0.5 and x_push > 0.5


def test_diverging_state_terminates_with_finite_output(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # MuJoCo logs its divergence warnings to ./MUJOCO_LOG.TXT
    env = stand_env(pushes=[Push(force=(1e13, 0.0), time=0.0, duration=0.001)])
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.zeros(6))
    assert terminated and not info["finite"]
    assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    assert all(np.all(np.isfinite(v)) for v in info.values()
               if isinstance(v, (float, np.ndarray)))


# ----------------------------------------------------------------------------- rendering

def test_rgb_array_render_headless():
    env = stand_env(render_mode="rgb_array", render_width=160, render_height=120)
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0


# ----------------------------------------------------------------------------- perturbations

@pytest.mark.parametrize("mass", [75.0, 90.0])
def test_push_changes_com_velocity_by_impulse_over_mass(mass):
    env = stand_env(body=Body(contact="none", mass=mass), reset_noise_scale=0.0,
                        pushes=[Push(impulse=(20.0, 0.0), time=0.05, duration=0.02)])
    assert env.total_mass == pytest.approx(80.2 * mass / 75.0)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(6))
    v_before = env.com_velocity()
    for _ in range(5):
        env.step(np.zeros(6))
    dv = env.com_velocity() - v_before
    # Euler-type steps conserve momentum to first order in the step: 1.2e-5 relative
    # at the default 1 ms (it was below 1e-6 at 0.05 ms)
    assert dv[0] == pytest.approx(20.0 / env.total_mass, rel=1e-4)


def test_push_with_contact_moves_body_in_push_direction():
    def x_after(pushes):
        env = stand_env(reset_noise_scale=0.0, pushes=pushes)
        env.reset(seed=0)
        for _ in range(20):
            env.step(np.zeros(6))
        return env.com_velocity()[0]
    free = x_after(())
    assert x_after([Push(impulse=30.0, time=0.05, duration=0.05)]) > free + 0.1
    assert x_after([Push(impulse=-30.0, time=0.05, duration=0.05)]) < free - 0.1


def test_phase_push_schedule_and_reset_override(reference):
    env = CrutchGaitEnv(reference=reference, pushes=[Push(force=50, phase=0.5, cycle=1)])
    h = env.model.opt.timestep                     # the schedule counts simulation steps
    env.reset(seed=0)
    (first, end, body, force), = env._schedule
    # the synthetic cycle lasts 1 s: phase 0.5 of cycle 1 is 1.5 s, for 0.1 s
    assert (first, end) == (round(1.5 / h), round(1.6 / h)) and force[0] == 50.0
    env.reset(seed=0, options={"phase": 0.25})
    assert env._schedule[0][0] == round(1.25 / h)
    env.reset(seed=0, options={"pushes": []})
    assert env._schedule == []


def test_ground_flat_offset_starts_on_raised_ground():
    flat, raised = stand_env(), stand_env(body=Body(ground=0.05))
    _, info_flat = flat.reset(seed=0)
    _, info_raised = raised.reset(seed=0)
    dz = raised.data.site("foot").xpos[2] - flat.data.site("foot").xpos[2]
    assert dz == pytest.approx(0.05)
    assert info_raised["height_foot"] == pytest.approx(info_flat["height_foot"])
    assert info_raised["hip_height"] == pytest.approx(info_flat["hip_height"])


def test_ground_step_raises_contact_height():
    # stand: foot at x = 0, crutch tip at x = 0.27; a 3 cm step at x = 0.1 lies under the tip
    flat, step = stand_env(), stand_env(body=Body(ground=ground_step(x=0.1, height=0.03)))
    _, info_flat = flat.reset(seed=0)
    _, info_step = step.reset(seed=0)
    assert info_step["height_crutch_tip"] == pytest.approx(info_flat["height_crutch_tip"] - 0.03)
    assert info_step["height_foot"] == pytest.approx(info_flat["height_foot"])
    assert info_step["grf_crutch_tip"][1] > info_flat["grf_crutch_tip"][1] + 100.0
    # at rest on the step, the tip stands higher in the world
    for env in (flat, step):
        for _ in range(30):
            env.step(np.zeros(6))
    assert (step.data.site("crutch_tip").xpos[2]
            > flat.data.site("crutch_tip").xpos[2] + 0.015)


def test_ground_slope_and_profile_heights():
    profile = ground_slope(grade=0.1, x_start=-1.0, length=5.0)
    env = stand_env(body=Body(ground=profile))
    _, info = env.reset(seed=0)
    assert env.data.qpos[1] == pytest.approx(0.938 + 0.1, abs=0.01)  # started on the slope
    for site in ("foot", "crutch_tip"):
        pos = env.data.site(site).xpos
        assert info[f"height_{site}"] == pytest.approx(pos[2] - ground_height(*profile, pos[0]))
    assert ground_height(*profile, -2.0) == 0.0 and ground_height(*profile, 10.0) == 0.5
    xs, zs = ground_profile(ground_step(0.5, 0.02), ground_step(1.5, 0.02))
    np.testing.assert_allclose(zs, [0, 0.02, 0.02, 0.04])
    with pytest.raises(ValueError):
        ground_profile(ground_step(0.5, 0.02), ground_step(0.3, 0.02))


def test_hip_weakness_removes_active_hip_force():
    flexors = np.array([1.0, 0, 0, 1.0, 0, 0])
    runs = {}
    for strength in (0.0, 1.0):
        env = stand_env(body=Body(hip_strength=strength), reset_noise_scale=0.0)
        runs[strength, "on"] = rollout(env, 0, 10, [flexors] * 10)
        runs[strength, "off"] = rollout(env, 0, 10, [np.zeros(6)] * 10)
    np.testing.assert_array_equal(runs[0.0, "on"][:, :9], runs[0.0, "off"][:, :9])
    hip_vel = 7   # obs index of the hip angular velocity
    assert runs[1.0, "on"][-1, hip_vel] > runs[1.0, "off"][-1, hip_vel] + 0.5


def test_crutch_length_and_body_size():
    env = stand_env(body=Body(crutch_length=1.35, mass=60.0, height=1.65))
    env.reset(seed=0)
    d = env.data
    assert np.linalg.norm(d.site("crutch_tip").xpos - d.site("shoulder").xpos) == \
        pytest.approx(1.35)
    assert env.total_mass == pytest.approx(80.2 * 60 / 75)
    assert env._healthy_hip_height_range == pytest.approx((0.6 * 1.65 / 1.8, 1.3 * 1.65 / 1.8))


def test_observation_noise_reproducible_and_sized(reference):
    env = ObservationNoise(CrutchGaitEnv(reference=reference), std=0.01)
    a, b = rollout(env, 4, 30), rollout(env, 4, 30)
    np.testing.assert_array_equal(a, b)
    env.reset(seed=5)
    diffs = []
    for _ in range(100):
        obs, *_ = env.step(reference.u[0])
        diffs.append(obs - env.unwrapped._get_obs())
    diffs = np.array(diffs)
    assert np.all(diffs[:, -2:] == 0.0)              # the phase clock is exact
    assert np.std(diffs[:, :-2]) == pytest.approx(0.01, rel=0.1)
    with pytest.raises(ValueError):
        ObservationNoise(stand_env(), std=np.ones(3))


def test_action_delay(reference):
    env = ActionDelay(stand_env(), steps=3)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(0, 1, (8, 6))
    for i, a in enumerate(actions):
        _, _, _, _, info = env.step(a)
        expected = actions[i - 3] if i >= 3 else np.zeros(6)
        np.testing.assert_array_equal(env.unwrapped.data.ctrl[:6], expected)
        np.testing.assert_array_equal(info["applied_action"], expected)
    with pytest.raises(ValueError):
        env.step(np.full(6, np.nan))
    ref_env = ActionDelay(CrutchGaitEnv(reference=reference), steps=2)
    ref_env.reset(seed=0)
    ref_env.step(np.zeros(6))
    np.testing.assert_allclose(ref_env.unwrapped.data.ctrl[:6], reference.u[0])


def test_random_pushes_reproducible_from_seed():
    env = RandomPushes(stand_env(), impulse_range=(10, 40), time_range=(0.5, 2.0), n=2)
    _, info_a = env.reset(seed=11)
    _, info_b = env.reset(seed=11)
    _, info_c = env.reset(seed=12)
    assert info_a["pushes"] == info_b["pushes"] != info_c["pushes"]
    assert env.unwrapped.pushes == tuple(info_c["pushes"])
    for p in info_a["pushes"]:
        assert 10 <= abs(p.impulse[0]) <= 40 and 0.5 <= p.time <= 2.0


def test_push_validation():
    with pytest.raises(ValueError):
        Push(force=1.0, impulse=1.0, time=0.0)
    with pytest.raises(ValueError):
        Push(force=1.0)
    with pytest.raises(ValueError):
        Push(force=(1.0, 2.0, 3.0, 4.0), time=0.0)
    with pytest.raises(ValueError):
        Push(impulse=5.0, time=0.0, duration=0.0)
    p = Push(impulse=(10.0, 5.0), time=0.0, duration=0.05)
    np.testing.assert_allclose(p.force_vector(50, 0.001), [200.0, 0.0, 100.0])
    np.testing.assert_allclose(p.force_vector(25, 0.002), [200.0, 0.0, 100.0])
    assert mujoco.mj_name2id(crutchenv.load_model(), mujoco.mjtObj.mjOBJ_BODY, "trunk") == 1
