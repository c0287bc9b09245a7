"""Tests of the periodic LQR gait controller and the perturbation battery (real
plugins, the shipped low-SCI reference gait, no mocks).

The 20-cycle walk, the policy-equals-act check and the large push use
``ACCURATE_PHYSICS`` (Euler at 0.05 ms); the battery trials run at the
environment's default physics, as the battery does (README, "Physics step",
for how each setting walks).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import time

import mujoco
import numpy as np
import pytest

from crutchenv import cli, load_model, model_parameters
from crutchenv.controller import GaitController
from crutchenv.gains import NS, Gains, box_qp, clear_cache, compute_gains, expm
from crutchenv.env import ACCURATE_PHYSICS, CrutchGaitEnv
from crutchenv.env import default_reference_path
from crutchenv.battery import (BATTERY_CYCLES, BATTERY_HIP_STRENGTHS, BATTERY_IMPULSES,
                               BATTERY_STEPS, SETTLE_CYCLES, battery_trials,
                               largest_push_survived, run_trial)
from crutchenv.perturb import Push
from crutchenv.references import load_reference
from crutchenv.solution import Solution
from crutchenv.state import set_state

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def reference():
    return Solution.load(default_reference_path("low"))   # the env's low-SCI gait


@pytest.fixture(scope="module")
def controller(reference):
    return GaitController(reference)


def walk(env, ctrl, n_steps):
    """Step env with the controller; (steps done, terminated, last info)."""
    info: dict = {}
    for i in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(ctrl.act(env))
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if terminated:
            return i + 1, True, info
    return n_steps, False, info


# ----------------------------------------------------------------------------- pieces

def test_expm_and_box_qp():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    w, v = np.linalg.eig(a)
    np.testing.assert_allclose(expm(a), (v @ np.diag(np.exp(w)) @ np.linalg.inv(v)).real,
                               atol=1e-12)
    assert expm(np.array([[-90.0]]))[0, 0] == pytest.approx(math.exp(-90.0))  # stiff: damped
    S = np.array([[2.0, -0.5], [-0.5, 1.0]])
    lo, hi = np.zeros(2), np.ones(2)
    np.testing.assert_allclose(box_qp(S, np.array([0.3, 0.4]), lo, hi), [0.3, 0.4])
    # the first is held at 0; the second makes up for it along S's coupling:
    # v2 = 0.2 - S12 / S22 * (0 - (-0.5)) = 0.45 (clipping alone would give 0.2)
    np.testing.assert_allclose(box_qp(S, np.array([-0.5, 0.2]), lo, hi), [0.0, 0.45])
    np.testing.assert_allclose(box_qp(S, np.array([2.0, -1.0]), lo, hi), [1.0, 0.0])


def test_gains_stable_and_cached(reference, tmp_path):
    """Stable gains, and both caches really used: the in-memory one returns the
    same object, the on-disk one the file's content (a file altered on disk
    comes back altered, so it was read, not recomputed).  The times of the
    computation and of the cache look-ups are measured in
    benchmarks/bench_perturb.py, not asserted here."""
    clear_cache()
    gains = compute_gains(reference, cache_dir=tmp_path)     # computed, then saved
    n = int(round(reference.cycle_time / 0.01))
    assert gains.K.shape == (n, 6, NS) and gains.S.shape == (n, 6, 6)
    # unstable -> stable: the linear closed loop shrinks errors >= 5-fold per cycle
    # (measured 0.104 per 1.2 s cycle on low_brisk, 0.0017 per 2.5 s on low)
    assert gains.open_loop_rho > 1.0 > 0.2 > gains.closed_loop_rho
    assert np.nanmin(gains.swing_heights[:, 0]) > 0.0   # the swinging foot clears the ground
    assert compute_gains(reference) is gains             # the in-memory cache
    files = list(tmp_path.glob("gains_*.npz"))
    assert len(files) == 1 and gains.key in files[0].name
    again = Gains.load(files[0])
    np.testing.assert_array_equal(again.K, gains.K)
    assert again.closed_loop_rho == gains.closed_loop_rho and again.key == gains.key
    clear_cache()
    from_disk = compute_gains(reference, cache_dir=tmp_path)    # read back, not computed
    assert from_disk is not gains
    np.testing.assert_array_equal(from_disk.S, gains.S)
    assert from_disk.compute_time == gains.compute_time
    altered = dataclasses.replace(gains, K=2 * gains.K)
    altered.save(files[0])
    clear_cache()
    np.testing.assert_array_equal(compute_gains(reference, cache_dir=tmp_path).K, 2 * gains.K)
    clear_cache()
    # other settings, another key
    other = compute_gains(reference, cocontraction=0.0, clearance_iterations=0)
    assert other.key != gains.key


def test_the_gains_key_covers_the_physics_that_steps_them(reference, monkeypatch):
    """Gains cached by another MuJoCo or other plugin sources (another physics:
    the nominal is projected onto it) have another key, so a cache folder
    shared across versions never hands them back."""
    from crutchenv import gains as gains_module
    m = load_model(reference.body)
    key = gains_module._fingerprint(reference, m, {"dt": 0.01})
    assert gains_module._fingerprint(reference, m, {"dt": 0.01}) == key
    monkeypatch.setattr(gains_module._plugins, "source_hash", lambda: "other sources")
    assert gains_module._fingerprint(reference, m, {"dt": 0.01}) != key
    monkeypatch.undo()
    monkeypatch.setattr(gains_module.mujoco, "__version__", "0.0.0")
    assert gains_module._fingerprint(reference, m, {"dt": 0.01}) != key


def test_the_nominal_is_a_periodic_trajectory_of_the_physics(reference):
    """The controller's nominal (the reference projected onto the model's own
    physics, gains step 2): each knot stepped with mj_step at the model's
    timestep and integrator for one control step, its excitations held, lands on
    the next knot (the last on the first), to far less than the reference's own
    joins, while the knots stay within millimetres of the reference."""
    gains = compute_gains(reference)
    m = load_model(reference.body, second_order=False)      # compute_gains' default model
    d = mujoco.MjData(m)
    scale = np.asarray(gains.info["state_scale"])
    n = len(gains.t)
    steps = int(round(gains.dt / m.opt.timestep))

    def joins(s_nom, u_nom):
        out = np.empty((n, NS))
        for k in range(n):
            mujoco.mj_resetData(m, d)
            set_state(d, np.concatenate([[0.0], s_nom[k]]))
            d.ctrl[:6] = u_nom[k]
            for _ in range(steps):
                mujoco.mj_step(m, d)
            out[k] = np.concatenate([d.qpos[1:], d.qvel, d.act]) - s_nom[(k + 1) % n]
        return np.abs(out / scale).max()

    plain = compute_gains(reference, projection_iterations=0)
    assert plain.key != gains.key and "projection_steps" not in plain.info
    before, after = joins(plain.s_ref, plain.u_ff), joins(gains.s_ref, gains.u_ff)
    info = gains.info
    assert info["projection_defect_before"] == pytest.approx(before, rel=1e-6)
    assert info["projection_defect"] == pytest.approx(after, rel=1e-6)
    assert after < 0.01 * before and after < 1e-3
    assert 1 <= info["projection_steps"] <= info["projection_iterations"]
    assert info["projection_stop"] in ("joined up", "steps used up")
    assert np.all((gains.u_ff >= 0.0) & (gains.u_ff <= 1.0))
    assert np.abs(gains.s_ref[:, 0] - plain.s_ref[:, 0]).max() < 0.005           # m
    assert np.abs(gains.s_ref[:, 1:4] - plain.s_ref[:, 1:4]).max() < np.radians(1.0)
    assert np.abs(gains.defect / scale).max() == pytest.approx(after, rel=1e-6)


def test_retiming_moves_the_clock_slowly_and_within_its_limit(reference):
    """The re-timed clock drifts towards the nearest reference state by at most
    retime_rate per control step and retime_limit in all, and a body exactly
    on the nominal leaves the clock where it is (to within the parabola's
    between-knot estimate, under a millisecond)."""
    ctrl = GaitController(reference, retime_rate=0.002, retime_limit=0.01)
    g = ctrl.gains
    ctrl.reset()
    assert abs(ctrl._gait_clock(0.0, g.s_ref[0])) < 1e-3
    # the body walks the nominal 4 knots (0.04 s) ahead of the environment's clock
    offsets = [ctrl._gait_clock(k * g.dt, g.s_ref[k + 4]) - k * g.dt for k in range(1, 12)]
    steps = np.diff([0.0, *offsets])
    assert np.all(steps >= 0) and np.all(steps <= 0.002 + 1e-12) and steps[1:4].min() == pytest.approx(0.002)
    assert offsets[-1] == pytest.approx(0.01)            # held at the limit
    assert ctrl.clock_offset == pytest.approx(0.01)
    ctrl.reset()
    assert ctrl.clock_offset == 0.0
    with pytest.raises(ValueError, match="retime_rate"):
        GaitController(reference, retime_rate=-1.0)


def test_the_controllers_model_is_the_solved_body(reference):
    reference.check_model(model_parameters(load_model(reference.body)))   # no raise
    weak = load_model(reference.body, hip_strength=0.5)
    assert model_parameters(weak)["actuators"]["glutei"]["strength"] == 0.5


# ----------------------------------------------------------------------------- walking

def test_controller_walks_20_cycles_unperturbed(reference, controller):
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, **ACCURATE_PHYSICS)
    assert env.dt == controller.gains.dt
    env.reset(seed=0)
    T = env.cycle_time
    n = int(math.ceil(20 * T / env.dt))
    wraps, last_phase = 0, env.phase
    t0 = time.perf_counter()
    for i in range(n):
        _, _, terminated, _, info = env.step(controller.act(env))
        assert not terminated, f"fell after {env.gait_time / T:.2f} cycles"
        wraps += info["phase"] < last_phase
        last_phase = info["phase"]
    wall = time.perf_counter() - t0
    strides = info["x_position"] / reference.stride_length
    print(f"\n20 cycles ({n} steps) in {wall:.1f} s; {strides:.2f} strides walked")
    assert wraps == 19 or wraps == 20
    assert strides > 19.0                                  # it walks, not stands
    assert abs(info["trunk_angle"] - reference.x[:, 2].mean()) < 0.3


def test_policy_from_observation_equals_act_on_flat_ground(reference, controller):
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, **ACCURATE_PHYSICS)
    a, b = pickle.loads(pickle.dumps(controller)), pickle.loads(pickle.dumps(controller))
    np.testing.assert_array_equal(a.gains.K, controller.gains.K)
    obs, _ = env.reset(seed=0)
    for _ in range(60):
        u_act, u_obs = a.act(env), b.policy(obs)
        np.testing.assert_allclose(u_obs, u_act, atol=1e-9)
        assert u_act.shape == (6,) and np.all((0 <= u_act) & (u_act <= 1))
        obs, *_ = env.step(u_act)
    with pytest.raises(ValueError, match="observation"):
        a.policy(np.zeros(15))


def test_large_push_falls_and_terminates_without_nan(reference, controller):
    push = Push(impulse=(-150.0, 0.0), phase=0.3, duration=0.1)
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, pushes=[push],
                        **ACCURATE_PHYSICS)
    controller.reset()
    env.reset(seed=0)
    steps, terminated, info = walk(env, controller, int(3 * env.cycle_time / env.dt))
    assert terminated and info["finite"]
    assert steps * env.dt < 0.3 * env.cycle_time + 1.5          # soon after the push
    assert not env.is_healthy
    assert all(np.all(np.isfinite(v)) for v in info.values()
               if isinstance(v, (float, np.ndarray)))


# ----------------------------------------------------------------------------- battery

def test_battery_trials_and_largest_push(reference):
    trials = battery_trials(reference)
    kinds = [t.kind for t in trials]
    assert kinds.count("baseline") == 1 and kinds.count("push") == 2 * 5 * 4
    assert kinds.count("step") == 4 and kinds.count("weakness") == 3
    assert len({t.name for t in trials}) == len(trials)
    # the pushes: both ways, every impulse, at the middle of every phase (from
    # the phase durations)
    bounds = np.concatenate([[0.0], np.cumsum(reference.phase_durations)])
    mids = dict(zip(reference.phase_names, 0.5 * (bounds[:-1] + bounds[1:]) / bounds[-1]))
    pushes = [t for t in trials if t.kind == "push"]
    assert {(t.phase_name, t.impulse) for t in pushes} == {
        (name, sign * j) for name in mids for sign in (1, -1) for j in BATTERY_IMPULSES}
    for t in pushes:
        assert t.phase == pytest.approx(mids[t.phase_name], abs=1e-12)
        assert t.direction == ("forward" if t.impulse > 0 else "backward")
    assert sorted(t.step_height for t in trials if t.kind == "step") == sorted(BATTERY_STEPS)
    assert [t.hip_strength for t in trials if t.kind == "weakness"] == \
        list(BATTERY_HIP_STRENGTHS)
    # weakness trials only for a full-strength low-SCI gait
    assert "weakness" not in {t.kind for t in battery_trials(load_reference("high"))}
    quick = battery_trials(reference, quick=True)
    assert [(t.kind, t.impulse, t.phase_name) for t in quick] == [
        ("baseline", 0.0, None), ("push", 10.0, "crutch_stance"),
        ("push", -80.0, "crutch_stance")]
    res = [{"kind": "push", "direction": "forward", "phase_name": "p", "impulse_Ns": j,
            "survived": ok} for j, ok in ((5, True), (10, True), (20, False), (40, True))]
    res += [{"kind": "push", "direction": "backward", "phase_name": "p", "impulse_Ns": -j,
             "survived": ok} for j, ok in ((10, True), (5, True))]   # unsorted input
    res += [{"kind": "step", "survived": False}]                  # not a push: ignored
    assert largest_push_survived(res) == {("forward", "p"): 10, ("backward", "p"): 10}
    # nothing survives: 0 for every group, not a missing entry
    none = [{"kind": "push", "direction": d, "phase_name": ph, "impulse_Ns": s * j,
             "survived": False}
            for d, s in (("forward", 1), ("backward", -1)) for ph in ("a", "b")
            for j in (5, 10)]
    assert largest_push_survived(none) == {(d, ph): 0 for d in ("forward", "backward")
                                           for ph in ("a", "b")}
    assert largest_push_survived([]) == {}


def test_battery_step_and_weakness_trials(reference, controller):
    """The battery's ground steps and hip weakness, run as the battery runs them
    (default physics, 1 + 1 + 5 cycles; ~4 s in all).  Measured on the
    environment's low-SCI gait, ``low_brisk`` (0.5 m/s, 1.2 s cycle, 2 cm swing
    clearance; README): the 2 cm step down and hip strengths 0.75 and 0.5 are
    walked through; both steps up fall (at 3.37 and 3.03 cycles), and the 5 cm
    step down (2.98 cycles), after the feet first meet the edge; hip strength
    0.25 falls (3.49 cycles).  (At the implicitfast step the 5 cm step down was
    walked, and hip strength 0.25 fell at 3.68 cycles.)  (The
    effort optimum ``low``, whose swinging foot clears the ground by
    millimetres, fell on every step at 1.64-1.68 cycles and walked only hip
    strength 0.75.)"""
    trials = {t.name: t for t in battery_trials(reference)
              if t.kind in ("step", "weakness")}
    res = {name: run_trial(reference, t, controller) for name, t in trials.items()}
    total = SETTLE_CYCLES + 1 + BATTERY_CYCLES
    stride = reference.stride_length
    for name, r in res.items():
        assert r["finite"], name
        if r["survived"]:
            assert not r["fell"] and r["cycles_walked"] == pytest.approx(total, abs=0.01)
            assert r["last_cycle_progress_m"] >= 0.5 * stride
            assert r["distance_m"] == pytest.approx(total * stride, rel=0.25), name
        else:
            assert r["fell"] and r["cycles_walked"] < total, name
    steps = {r["step_height_m"]: r for r in res.values() if r["kind"] == "step"}
    assert set(steps) == set(BATTERY_STEPS)
    assert not steps[0.02]["survived"] and not steps[0.05]["survived"]
    assert steps[-0.02]["survived"] and not steps[-0.05]["survived"]
    # the edge is half a stride ahead of the crutch strike that starts cycle
    # SETTLE_CYCLES, so the feet first meet it at that cycle's foot strike; no
    # fall before (measured 1.97, 2.42, 3.97 cycles; with the edge one stride
    # earlier 1.15, 1.44, 1.79)
    bounds = np.concatenate([[0.0], np.cumsum(reference.phase_durations)])
    first_contact = SETTLE_CYCLES + bounds[2] / bounds[-1]      # foot strike: phase 2 starts
    for r in steps.values():
        if r["fell"]:
            assert r["cycles_walked"] > first_contact, (r["name"], r["cycles_walked"])
    weak = sorted((r for r in res.values() if r["kind"] == "weakness"),
                  key=lambda r: -r["hip_strength"])
    assert [r["hip_strength"] for r in weak] == [0.75, 0.5, 0.25]
    assert [r["survived"] for r in weak] == [True, True, False]
    assert weak[2]["fell"]


def test_perturb_command_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "perturb.json"
    code = cli.main(["perturb", str(default_reference_path("low")), "--quick", "--workers", "2",
                     "--json", str(out)])
    assert code == 0
    assert [f.name for f in tmp_path.iterdir()] == ["perturb.json"]   # no temporary left
    doc = json.loads(out.read_text())
    trials = doc["solutions"][default_reference_path("low").stem]["trials"]
    assert len(trials) == 3 and all(isinstance(t["survived"], bool) for t in trials)
    by_name = {t["name"]: t for t in trials}
    assert by_name["baseline"]["survived"]
    assert by_name["push -80 N s @ crutch_stance"]["fell"]
    summary = doc["solutions"][default_reference_path("low").stem]["summary"]
    assert summary["baseline_survived"] and summary["trials"] == 3
    printed = capsys.readouterr()
    assert "largest push survived" in printed.out and "[3/3]" in printed.err
    assert doc["retime"] is True


def test_perturb_command_without_retiming(tmp_path, capsys):
    """--no-retime: the battery's controller runs on the environment's clock
    (said on stderr and in the JSON); the environment's low-SCI gait still walks
    its baseline (README "Gaits beyond the shipped ones": 20 of 20 either way)."""
    out = tmp_path / "perturb.json"
    code = cli.main(["perturb", str(default_reference_path("low")), "--quick", "--workers", "1",
                     "--no-retime", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["retime"] is False
    trials = doc["solutions"][default_reference_path("low").stem]["trials"]
    assert {t["name"]: t for t in trials}["baseline"]["survived"]
    assert "re-timing off" in capsys.readouterr().err
    # the battery's controllers are built without the clock (trials carry no clock)
    from crutchenv.commands.perturb import _controllers
    sol = Solution.load(default_reference_path("low"))
    ctrls, _ = _controllers({"g": sol}, None, False)
    assert ctrls["g"].retime is False and _controllers({"g": sol}, None, True)[0]["g"].retime


def test_perturb_command_with_the_implicitfast_step(tmp_path, capsys):
    """--implicitfast: the battery at IMPLICITFAST_PHYSICS (the MJCF's own 1 ms
    step, the default before BDF2), said on stderr and in the JSON; the
    environment's low-SCI gait walks its baseline.  With --fast-physics as
    well it is refused (exit 2, the two named)."""
    out = tmp_path / "perturb.json"
    code = cli.main(["perturb", str(default_reference_path("low")), "--quick", "--workers", "1",
                     "--implicitfast", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["physics"] == {"timestep": 1e-3, "integrator": "implicitfast"}
    trials = doc["solutions"][default_reference_path("low").stem]["trials"]
    assert {t["name"]: t for t in trials}["baseline"]["survived"]
    assert "1 ms implicitfast physics" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["perturb", str(default_reference_path("low")), "--implicitfast",
                  "--fast-physics"])
    assert exit_info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_perturb_command_bad_input(tmp_path):
    assert cli.main(["perturb", str(tmp_path / "missing.npz"), "--quick"]) == 2
    assert cli.main(["perturb", str(default_reference_path("low")), "--workers", "0"]) == 2
