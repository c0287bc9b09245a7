"""The second-order step (``crutchenv.bdf2``, ``crutchenv/plugins/bdf2.c``):
linearly implicit BDF2 (blended with the trapezoid at equal steps) of the
whole ODE inside ``mj_step``, its derivatives
generated from the CasADi model.  Real MuJoCo with the compiled plugins, real
generated and compiled derivatives; README, "Physics step"."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from mujoco import rollout

from crutchenv import load_model, references
from crutchenv.bdf2 import BLEND, MAX_STEP_RATIO, add_step, derivatives_library, has_step
from crutchenv.bdf2 import step_friction as bdf2_step_friction
from crutchenv.contacts import SITES, StepFriction
from crutchenv.env import SECOND_ORDER_PHYSICS, CrutchGaitEnv
from crutchenv.model import (friction_helpers, full_controls, leapfrog_start, load_spec,
                             model_parameters, n_excitations, plugin_state_layout)
from crutchenv.replay import reference_step_forces, replay, step_forces
from crutchenv.solution import Solution
from crutchenv.state import set_state


@pytest.fixture(scope="module")
def gait() -> Solution:
    return Solution.load(references.reference_path("low"))


@pytest.fixture(scope="module")
def model(gait) -> mujoco.MjModel:
    return load_model(gait.body, second_order=True)


@pytest.fixture(scope="module")
def proto(request):
    """``benchmarks/bench_second_order_step.py``: the NumPy form of the step."""
    import sys
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        import bench_second_order_step
    finally:
        sys.path.pop(0)
    return bench_second_order_step


@pytest.fixture(scope="module")
def physics_bench():
    """``benchmarks/bench_physics_step.py``: the closed-loop faithfulness measure."""
    import sys
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        import bench_physics_step
    finally:
        sys.path.pop(0)
    return bench_physics_step


def _state(d) -> np.ndarray:
    return np.concatenate([d.qpos, d.qvel, d.act])


def _numpy_step(proto, plain, derivatives, y, previous, u, h=1e-3, ratio=1.0,
                kink=False) -> np.ndarray:
    """The state after one BDF2 step from ``y`` in NumPy (``previous``: the
    last step's start, None for a first step; ``h`` s, ``ratio`` to the last
    step's length; ``kink``: new excitations since the last step; the
    friction's solve at the step's end included), on a model
    without the plugin (``derivatives``: the prototype's ``ResidualDerivatives``
    of it)."""
    d = mujoco.MjData(plain)
    d.ctrl[:] = full_controls(plain, u)
    f0 = proto.derivative(plain, d, y)
    R, D = derivatives(y, d.qacc, u)
    M = np.zeros((plain.nv, plain.nv))
    mujoco.mj_fullM(plain, d, M)
    return y + proto.friction_increment(plain, d, y, previous, f0, R, M, D, h, ratio, kink,
                                     blend=BLEND)


def test_the_model_steps_under_euler_with_the_plugin(model, gait):
    """The BDF2 model: the plugin, Euler at 1 ms, no friction helpers (unused
    by the step; ``ctrl`` holds the six excitations only), and the same
    ``model_parameters`` as the default model's (solutions replay on it)."""
    assert has_step(model)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.timestep == 1e-3
    assert has_step(load_model()) and not has_step(load_model(second_order=False))
    assert not has_step(load_model(contact="native"))
    assert friction_helpers(model) == () and model.nu == n_excitations(model) == 6
    assert model_parameters(model) == model_parameters(load_model(gait.body,
                                                                  second_order=False))


@pytest.mark.parametrize("name", ["low", "high"])
def test_mj_step_takes_the_bdf2_step_of_the_numpy_prototype(name, proto):
    """Stepped by ``mj_step``, the model follows the NumPy step of the
    prototype (``reduced_increment``, derivatives from CasADi) to rounding:
    the first step linearly implicit Euler, then BDF2 with the last step's
    start, variable-step BDF2 where the step changes (1 ms, then 0.6 ms as a
    replay's intervals may have it, then 1.3 ms) and Euler again after a
    growth beyond BDF2's zero-stability (3.5 ms after 1.3 ms), the activations'
    Euler step where the excitations change (every 10 steps); 60 steps of the
    gait's excitations from its first knot (the high-SCI gait's crutch tip
    comes to rest 22 ms in: the friction's solve at the step's end)."""
    gait = Solution.load(references.reference_path(name))
    model = load_model(gait.body, second_order=True)
    plain = load_model(gait.body, second_order=False)
    derivatives = proto.ResidualDerivatives(plain)
    d = mujoco.MjData(model)
    set_state(d, gait.x[0])
    previous, last_h, worst = None, None, 0.0
    for k in range(60):
        h = 1e-3 if k < 20 else 6e-4 if k < 40 else 1.3e-3 if k < 59 else 3.5e-3
        model.opt.timestep = h
        u = gait.u[k // 10]
        d.ctrl[:] = full_controls(model, u)
        y = _state(d)
        ratio = 1.0 if last_h is None else h / last_h
        fresh = previous is None or ratio > MAX_STEP_RATIO
        expected = _numpy_step(proto, plain, derivatives, y, None if fresh else previous,
                               u, h, ratio, kink=not fresh and k % 10 == 0)
        mujoco.mj_step(model, d)
        worst = max(worst, np.abs(_state(d) - expected).max() / np.abs(expected - y).max())
        previous, last_h = y, h
    assert worst < 1e-10


def test_the_friction_does_not_ring_where_a_slide_ends():
    """Open loop from the high-SCI gait's crutch strike, the crutch tip slides
    and comes to rest 22 ms in.  Linearized there, the saturated friction made
    the BDF2 step overshoot through zero (+62 N for one step where the
    converged run's mean is -54 N, 7.8% of the peak force); with the friction
    solved at the step's end the friction each step applied (``step_forces``:
    the step's mean over the step) stays within the issue's 2% of the peak of the
    converged run's mean over the step, over 0.3 s (measured 0.4%), and so does
    the friction at the steps' start states (1.4%)."""
    gait = Solution.load(references.reference_path("high"))
    ref = replay(gait, dt=1e-5, integrator="Euler", stop_on_fall=False)
    rep = replay(gait, dt=1e-3, integrator="BDF2", stop_on_fall=False)
    n = int(np.sum(rep.t <= 0.3 + 1e-12))
    converged = reference_step_forces(ref, rep.t[:n])[:, ::2]
    peak = np.abs(np.hstack([ref.grf_foot, ref.grf_tip])[ref.t <= 0.3 + 1e-12]).max()
    applied = step_forces(rep, load_model(gait.body, second_order=True), samples=n)[:, ::2]
    at_starts = np.column_stack([rep.grf_foot[:n - 1, 0], rep.grf_tip[:n - 1, 0]])
    assert np.abs(applied - converged).max() < 0.02 * peak
    assert np.abs(at_starts - converged).max() < 0.02 * peak


def test_a_foot_that_stops_under_a_rising_load_does_not_turn_back():
    """``low_fast``'s foot strike, closed loop (0.69-0.70 s into the cycle): the
    foot, sliding forward at 0.07 m/s, stops in a step in which its load rises
    from 1115 to 1575 N.  The secant iteration the friction's solve replaced
    ended that step at -0.025 m/s (the foot turned back) and the control
    sample recorded +575 N of friction; the converged run's foot sticks, its
    friction -620 N.  Now, at the first loaded sample, the foot has not turned
    back and the friction opposes its slide (measured +0.006 m/s, -739 N)."""
    from crutchenv.controller import GaitController

    gait = Solution.load(references.reference_path("low_fast"))
    env = CrutchGaitEnv(gait.body, reference=gait, reset_noise_scale=0.0)
    controller = GaitController(gait, dt=env.dt)
    env.reset(seed=0)
    controller.reset()
    foot = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_SITE, "foot")
    jac = np.zeros((3, env.model.nv))
    for _ in range(int(gait.cycle_time / env.dt)):
        _, _, terminated, _, info = env.step(controller.act(env))
        assert not terminated
        if info["grf_foot"][1] > 100.0 and env.gait_time > 0.5:     # the strike's first sample
            break
    mujoco.mj_jacSite(env.model, env.data, jac, None, foot)
    assert jac[0] @ env.data.qvel > 0.0
    assert info["grf_foot"][0] < -0.2 * info["grf_foot"][1]


def test_the_friction_record_is_the_mean_bdf2_applied(model, gait):
    """After each step (and the forward at its end state) the contact's record
    ``StepFriction`` holds the step's mean friction (at equal steps the blend's
    3/23 of the last step's, 13/23 of the friction at the end state and 7/23 of
    that at the start; the first step: the end state's), as
    ``crutchenv.bdf2.step_friction`` computes it from a run's states; a reset
    starts it afresh."""
    d = mujoco.MjData(model)
    reader, layout = StepFriction(model), plugin_state_layout(model)
    for _ in range(2):
        mujoco.mj_resetData(model, d)
        set_state(d, gait.x[0])
        mujoco.mj_forward(model, d)
        at_states, records = [], []
        for k in range(30):
            at_states.append([d.plugin_state[layout[f"grf_{s}"]][0] for s in SITES])
            d.ctrl[:] = full_controls(model, gait.u[k // 10])
            mujoco.mj_step(model, d)
            mujoco.mj_forward(model, d)
            records.append(reader.read(model, d).copy())
        at_states.append([d.plugin_state[layout[f"grf_{s}"]][0] for s in SITES])
        expected = bdf2_step_friction(np.array(at_states), np.full(30, model.opt.timestep))
        np.testing.assert_allclose(np.array(records), expected, rtol=1e-12, atol=1e-9)
        assert np.abs(expected[1:] - np.array(at_states)[1:-1]).max() > 1e-3   # not the start's


def test_a_state_written_from_outside_restarts_with_the_euler_step(model, gait, proto):
    """A push (``qvel`` written between steps) is not the state the last step
    left: the next step starts afresh (its first-step form), as after a reset.
    (The push turns the foot's slide around within the step: the linear step
    ends it at -0.047 m/s, and the friction's solve at the step's end corrects
    it by 475 N, as the NumPy form's own Newton solve does.)"""
    plain = load_model(gait.body, second_order=False)
    d = mujoco.MjData(model)
    set_state(d, gait.x[0])
    d.ctrl[:] = full_controls(model, gait.u[0])
    for _ in range(5):
        mujoco.mj_step(model, d)
    d.qvel[0] += 0.05
    y = _state(d)
    fresh = _numpy_step(proto, plain, proto.ResidualDerivatives(plain), y, None, gait.u[0])
    mujoco.mj_step(model, d)
    np.testing.assert_allclose(_state(d), fresh, rtol=0, atol=1e-12)


def test_rollout_takes_the_same_step(model, gait):
    """``mujoco.rollout`` (its own loop in C) gives the ``mj_step`` loop's
    states bit for bit, and not those of the model without the step."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    excitations = np.repeat(gait.u[:5], 10, axis=0)
    controls = full_controls(model, excitations)

    def start(m):
        d = mujoco.MjData(m)
        set_state(d, gait.x[0])
        mujoco.mj_forward(m, d)
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        return d, state

    d, state = start(model)
    rolled = rollout.rollout(model, mujoco.MjData(model), state[None], controls[None])[0][0]
    for u in controls:
        d.ctrl[:] = u
        mujoco.mj_step(model, d)
    qpos = slice(1, 1 + model.nq)            # after the time in the full state
    np.testing.assert_array_equal(rolled[-1, qpos], d.qpos)
    plain = load_model(gait.body, second_order=False)
    plain.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    d_plain, state_plain = start(plain)
    rolled_plain = rollout.rollout(plain, d_plain, state_plain[None],
                                   full_controls(plain, excitations)[None])[0][0]
    assert np.abs(rolled_plain[-1, qpos] - d.qpos).max() > 1e-6


def test_another_integrator_is_refused_with_the_fix(model):
    m = load_model(second_order=True)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    with pytest.raises(mujoco.FatalError, match="set opt.integrator to Euler"):
        mujoco.mj_step(m, d)


def test_native_contacts_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="native MuJoCo contacts"):
        load_model(contact="native", second_order=True)


def test_coupled_activation_dynamics_are_refused(monkeypatch):
    """The step divides by the diagonal of d act_dot / d act: a model whose
    activation rates depend on each other's activations is refused where the
    derivatives are generated, with the reason; this one's gives the diagonal."""
    import optimize.dynamics
    from crutchenv.bdf2 import derivatives_function
    plain = load_model(second_order=False)
    real = optimize.dynamics.model_functions(plain)

    class Coupled:                       # the model's functions, one rate coupled
        def __getattr__(self, name):
            return getattr(real, name)

        def act_dot(self, act, u):
            rates = real.act_dot(act, u)
            rates[0] += 0.1 * act[1]
            return rates

    assert derivatives_function(plain).size_out(1) == (plain.na, 1)
    monkeypatch.setattr(optimize.dynamics, "model_functions", lambda model: Coupled())
    with pytest.raises(ValueError, match="own activation only"):
        derivatives_function(plain)


def test_a_missing_library_is_named(tmp_path):
    spec = load_spec()
    add_step(spec, tmp_path / "gone.so", 6)
    with pytest.raises(ValueError, match="cannot use the derivatives library .*gone.so"):
        spec.compile()


def test_the_derivatives_compile_once_per_body(gait, monkeypatch):
    """One library per body: on disk, the same source is not compiled again
    (the file is untouched), and within a process a model seen before is not
    even generated again; another body gets another library."""
    from crutchenv import bdf2
    a = derivatives_library(load_model(gait.body))
    written = a.stat().st_mtime_ns
    monkeypatch.setattr(bdf2, "_LIBRARIES", {})           # a fresh process's memo
    assert derivatives_library(load_model(gait.body)) == a
    assert a.stat().st_mtime_ns == written                # the disk cache's hit

    def not_again(model):
        raise AssertionError("the derivatives were generated again")
    monkeypatch.setattr(bdf2, "generated_source", not_again)
    assert derivatives_library(load_model(gait.body)) == a        # the memo's hit
    monkeypatch.undo()
    assert derivatives_library(load_model(sci="high")) != a


def test_runs_start_at_the_gait_state_itself(model, gait):
    """The half-step start (``leapfrog_start``) is for MuJoCo's own steps, whose
    velocities lag the positions; BDF2's are at the positions' time, so it
    leaves the state alone, and the environment steps with the plugin."""
    d = mujoco.MjData(model)
    set_state(d, gait.x[0])
    leapfrog_start(model, d)
    np.testing.assert_array_equal(d.qvel, gait.x[0][5:10])
    env = CrutchGaitEnv(gait.body, reference=gait, **SECOND_ORDER_PHYSICS)
    assert has_step(env.model) and env.frame_skip == 10
    env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    assert np.all(np.isfinite(obs))
    env.close()


# the observation space is unbounded, as Walker2d's: check_env warns of it
@pytest.mark.filterwarnings("ignore:.*A Box observation space:UserWarning")
def test_the_environment_at_the_second_order_step_passes_gymnasiums_checker():
    """``gym.make("CrutchGait-v0", **SECOND_ORDER_PHYSICS)``: Gymnasium's
    ``check_env`` (headless), and two runs of the same seed and actions give
    the same observations bit for bit (the step carries state across steps)."""
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    check_env(CrutchGaitEnv(**SECOND_ORDER_PHYSICS), skip_render_check=True)
    runs = []
    for _ in range(2):
        env = gym.make("CrutchGait-v0", **SECOND_ORDER_PHYSICS)
        env.reset(seed=3)
        env.action_space.seed(3)
        runs.append([env.step(env.action_space.sample())[0] for _ in range(30)])
        env.close()
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


def test_replay_with_bdf2_needs_the_step_in_the_model(gait):
    rep = replay(gait, dt=1e-3, integrator="BDF2", stop_on_fall=False, cycles=1)
    assert rep.integrator == "BDF2" and len(rep.t) > 100
    with pytest.raises(ValueError, match="second_order=True"):
        replay(gait, dt=1e-3, integrator="BDF2", model=load_model(gait.body,
                                                                 second_order=False))
    with pytest.raises(ValueError, match="second_order=False"):
        replay(gait, dt=1e-4, integrator="RK4", model=load_model(gait.body))
    implicit = replay(gait, dt=1e-3, integrator="implicitfast", stop_on_fall=False, cycles=1)
    with pytest.raises(ValueError, match="second_order=False"):     # friction of its steps
        step_forces(implicit, load_model(gait.body))


@pytest.mark.parametrize("name", ["low", "high", "low_fast"])
def test_the_bdf2_step_meets_the_closed_loop_bound(name, physics_bench):
    """A whole closed-loop cycle at ``SECOND_ORDER_PHYSICS`` lies within the
    issue's 3 mm / 0.2 deg and 2% of the peak ground force of the converged run
    (``bench_physics_step``'s measure: positions and the normal force at the
    control steps, the friction the last step applied against the converged
    run's mean over that step): the gait the MJCF's step misses worst (``low``:
    measured 0.16 mm / 0.09 deg, friction 0.1%, normal force 0.2%; implicitfast
    3.61 / 1.42), the high-SCI gait (0.51 / 0.10, 1.1 / 1.9%; pure BDF2 missed
    its normal force, 2.7%) and the fast gait (0.25 / 0.08, 1.8 / 1.5%; pure
    BDF2 2.8 / 2.4%, and 1.43 mm / 0.49 deg without the activations' Euler step
    at new excitations)."""
    from crutchenv.controller import GaitController

    gait = Solution.load(references.reference_path(name))
    controller = GaitController(gait, dt=0.01)
    converged = physics_bench.closed_loop(gait, controller, {"timestep": 1e-5,
                                                             "integrator": "Euler"},
                                          physics_bench._FrictionLog)
    run = physics_bench.closed_loop(gait, controller, SECOND_ORDER_PHYSICS)
    mm, deg, fx, fy, fell = physics_bench.closed_loop_errors(run, converged, 1e-3)
    assert not fell and not converged[2]
    assert mm < 3.0 and deg < 0.2 and fx < 2.0 and fy < 2.0
