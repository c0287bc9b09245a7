"""The physics step: the contact plugin's friction helpers and the MJCF's own
implicitfast step at 1 ms (crutchenv/plugins/contact.c, mjcf/crutch_gait.xml;
``load_model(..., second_order=False)``, ``IMPLICITFAST_PHYSICS``, the default
before BDF2), and the default BDF2 step's open-loop faithfulness
(``tests/test_bdf2.py`` has the rest of BDF2).

Real MuJoCo with the compiled plugins.  The faithfulness checks are CI-sized
versions of ``benchmarks/bench_physics_step.py`` (README "Physics step"): the
converged reference is semi-implicit Euler at 0.01 ms.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

import mujoco

import crutchenv
from crutchenv import load_model, references
from crutchenv.contacts import StepFriction, contact_outputs, step_friction
from crutchenv.state import set_state
from crutchenv.env import IMPLICITFAST_PHYSICS, CrutchGaitEnv
from crutchenv.model import friction_helpers, full_controls, n_excitations
from crutchenv.replay import replay, replay_errors
from crutchenv.solution import Solution

SHIPPED = sorted(p.stem for p in references.data_dir().glob("*.npz"))
SCALE = np.array([1e3, 1e3, *[180.0 / np.pi] * 3])     # m -> mm, rad -> deg


@pytest.fixture(scope="module")
def model():
    return crutchenv.load_model(second_order=False)


@pytest.fixture(scope="module")
def gait() -> Solution:
    return Solution.load(references.reference_path("low"))


def _without_helpers() -> mujoco.MjModel:
    """The model with the friction helpers removed (friction fully explicit),
    as the BDF2 model has it."""
    spec = crutchenv.load_spec()
    crutchenv.model._remove_friction_helpers(spec)
    return spec.compile()


def _set(m, d, x, u) -> None:
    d.qpos[:], d.qvel[:], d.act[:] = x[:5], x[5:10], x[10:]
    d.ctrl[:len(u)] = u
    mujoco.mj_forward(m, d)


def _site_x_jacobian(m, d, site: str) -> np.ndarray:
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, m.site(site).id)
    return jac[0]


def _secant(m, d, site_index: int, params: dict) -> float:
    """The slope the plugin should hand over: -mu Fy tanh(x) / (2 v0 x)."""
    site = params["sites"][site_index]
    fy = crutchenv.plugin_outputs(m, d)[f"grf_{site}"][1]
    if fy <= 0:
        return 0.0
    w0 = 2 * params["v0"][site_index]
    x = _site_x_jacobian(m, d, site) @ d.qvel / w0
    ratio = 1 - x * x / 3 if abs(x) < 1e-4 else np.tanh(x) / x
    return -params["friction"][site_index] * fy * ratio / w0


# ----------------------------------------------------------------------------- structure

def test_helpers_come_after_the_excitations(model):
    assert model.nu == 10 and n_excitations(model) == 6
    assert friction_helpers(model) == (6, 7, 8, 9)
    assert list(crutchenv.model_parameters(model)["actuators"]) == list(crutchenv.ACTUATORS)
    assert "ground_frame" not in crutchenv.model_parameters(model)["sites"]
    assert full_controls(model, np.ones((3, 6))).shape == (3, 10)
    with pytest.raises(ValueError, match="6 columns"):
        full_controls(model, np.ones(10))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_solutions_still_match_the_model(name):
    """model_parameters leaves the helpers out: the shipped files pass check_model."""
    sol = Solution.load(references.reference_path(name))
    sol.check_model(crutchenv.model_parameters(crutchenv.model.load_model(sol.body)))


def test_a_bad_helper_is_a_clear_error():
    spec = crutchenv.load_spec()
    for p in spec.plugins:
        if p.name == crutchenv.model.CONTACT_INSTANCE:
            cfg = dict(p.config)
            cfg["friction_actuators"] = ("glutei friction_comp_foot friction_dv_crutch_tip "
                                         "friction_comp_crutch_tip")
            p.config = cfg
    with pytest.raises(ValueError, match="friction actuator 'glutei' needs a site"):
        spec.compile()


# ----------------------------------------------------------------------------- ordering

def test_plugin_writes_the_slope_before_actuation(model, gait):
    """Garbage in the helpers' ctrl is replaced in the passive stage, before the
    actuators use it: the slope actuator's force is the new ctrl times its
    velocity, the pair cancels exactly, and the slope is the secant."""
    d = mujoco.MjData(model)
    params = crutchenv.model.contact_parameters(model)
    loaded = 0
    for k in range(0, gait.n_nodes, 7):
        d.ctrl[6:] = 1e3
        _set(model, d, gait.x[k], gait.u[k])
        for s, (dv, comp) in enumerate(((6, 7), (8, 9))):
            assert d.ctrl[dv] == pytest.approx(_secant(model, d, s, params), rel=1e-12,
                                               abs=1e-9)
            assert d.actuator_force[dv] == d.ctrl[dv] * d.actuator_velocity[dv]
            assert d.actuator_force[dv] + d.actuator_force[comp] == 0.0
            loaded += d.ctrl[dv] < -1e3
    assert loaded >= 5, "too few loaded contacts seen"


def test_implicitfast_gets_the_friction_slope_as_qderiv(model, gait):
    """qDeriv after an implicitfast step is sum_s g_s Jx_s' Jx_s (the joint_passive
    plugin and the muscles are not differentiated by MuJoCo)."""
    d = mujoco.MjData(model)
    _set(model, d, gait.x[10], gait.u[10])
    g = d.ctrl[[6, 8]].copy()
    assert g[0] < -1e4                                 # the foot is loaded at node 10
    jx = [_site_x_jacobian(model, d, s) for s in ("foot", "crutch_tip")]
    expected = sum(gi * np.outer(j, j) for gi, j in zip(g, jx))
    mujoco.mj_step(model, d)
    q_deriv = np.zeros((model.nv, model.nv))
    mujoco.mju_sparse2dense(q_deriv, d.qDeriv, model.D_rownnz, model.D_rowadr,
                            model.D_colind)
    np.testing.assert_allclose(q_deriv, expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("integrator", ["Euler", "RK4", "implicitfast"])
def test_forces_and_qacc_equal_the_model_without_helpers(gait, integrator):
    """Same qacc and act_dot as the explicit-friction model at every gait node
    (the ODE of the CasADi side); with Euler and RK4 the helpers' forces are
    exactly 0, so those steps are bit for bit the same."""
    m1 = crutchenv.load_model(second_order=False)
    m0 = _without_helpers()
    ints = {"Euler": mujoco.mjtIntegrator.mjINT_EULER,
            "RK4": mujoco.mjtIntegrator.mjINT_RK4,
            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}
    for m in (m0, m1):
        m.opt.integrator = ints[integrator]
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    for k in range(gait.n_nodes):
        _set(m0, d0, gait.x[k], gait.u[k])
        _set(m1, d1, gait.x[k], gait.u[k])
        scale = 1.0 + np.abs(d0.qacc).max()
        np.testing.assert_allclose(d1.qacc, d0.qacc, rtol=0, atol=1e-12 * scale)
        np.testing.assert_array_equal(d1.act_dot, d0.act_dot)
        np.testing.assert_array_equal(d1.qfrc_passive, d0.qfrc_passive)
        if integrator != "implicitfast":
            np.testing.assert_array_equal(d1.qacc, d0.qacc)
            assert np.all(d1.actuator_force[6:] == 0)
            mujoco.mj_step(m0, d0)
            mujoco.mj_step(m1, d1)
            np.testing.assert_array_equal(d1.qvel, d0.qvel)


@pytest.mark.parametrize("contact", ["native", "none"])
def test_other_contact_modes_step(contact):
    m = crutchenv.load_model(contact=contact, second_order=False)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.ctrl[:6] = 0.2
    mujoco.mj_step(m, d, nstep=300)
    assert np.isfinite(d.qpos).all() and np.all(d.ctrl[6:] == 0)   # no plugin friction


# ----------------------------------------------------------------------------- environment

def test_env_acts_on_the_excitations_only():
    env = CrutchGaitEnv(reference="stand", **IMPLICITFAST_PHYSICS)
    assert env.action_space.shape == (6,) and env.frame_skip == 10
    env.reset(seed=0)
    env.data.ctrl[6:] = 123.0                       # a user's ctrl is overwritten
    env.step(np.full(6, 0.3))
    np.testing.assert_array_equal(env.data.ctrl[:6], 0.3)
    assert np.all(env.data.ctrl[6:] != 123.0)


def test_step_friction_is_what_each_step_applied(gait):
    """The friction the plugin records after each mj_step (C, its advance
    callback) equals step_friction's, computed in Python from the run's states
    (two implementations of the applied friction, checked against each other);
    under Euler (no friction slope) it is the friction at
    the step's start state; at the default implicit step it differs from the
    friction re-evaluated at the step's end state (the spurious slope * dt *
    (dJ/dt) qvel term), and mj_forward leaves it alone."""
    m = crutchenv.load_model(gait.body, second_order=False)
    for integrator in ("implicitfast", "Euler"):
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        d = mujoco.MjData(m)
        set_state(d, gait.x[0])
        reader = StepFriction(m)
        xs, us, recorded = [np.concatenate([d.qpos, d.qvel, d.act])], [], []
        for k in range(60):
            d.ctrl[:6] = gait.u[k // 30]
            us.append(d.ctrl[:6].copy())
            mujoco.mj_step(m, d)
            recorded.append(reader.read(m, d).copy())
            mujoco.mj_forward(m, d)
            np.testing.assert_array_equal(reader.read(m, d), recorded[-1])
            xs.append(np.concatenate([d.qpos, d.qvel, d.act]))
        xs, us, recorded = np.array(xs), np.array(us), np.array(recorded)
        rebuilt = step_friction(m, xs, us)
        np.testing.assert_allclose(rebuilt["foot"], recorded[:, 0], rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(rebuilt["crutch_tip"], recorded[:, 1], rtol=1e-9, atol=1e-7)
        at_start = contact_outputs(m, xs[:-1], us)["grf_crutch_tip"][:, 0]
        at_end = contact_outputs(m, xs[1:], us)["grf_crutch_tip"][:, 0]
        if integrator == "Euler":
            np.testing.assert_allclose(recorded[:, 1], at_start, rtol=1e-12, atol=1e-9)
        else:
            assert np.abs(recorded[:, 1] - at_end).max() > 1.0       # N
    with pytest.raises(ValueError, match="one excitation row per step"):
        step_friction(m, xs, us[:-2])


def test_env_reports_the_friction_its_last_step_applied():
    """The environment's info: Fx of each contact as its last physics step
    applied it (rebuilt here from the substeps), Fz at the returned state."""
    env = CrutchGaitEnv(reset_noise_scale=0.0, **IMPLICITFAST_PHYSICS)
    env.reset(seed=0)
    m, d = env.model, env.data
    for _ in range(3):
        u = np.full(6, 0.2)
        twin = copy.deepcopy(d)
        twin.ctrl[:6] = u
        mujoco.mj_step(m, twin, nstep=env.frame_skip - 1)
        x_start = np.concatenate([twin.qpos, twin.qvel, twin.act])
        _, _, _, _, info = env.step(u)
        x_end = np.concatenate([d.qpos, d.qvel, d.act])
        fx = step_friction(m, np.array([x_start, x_end]), u[None])
        for site in ("foot", "crutch_tip"):
            assert info[f"grf_{site}"][0] == pytest.approx(fx[site][0], rel=1e-9, abs=1e-9)
            assert info[f"grf_{site}"][1] == env.contact_outputs()[f"grf_{site}"][1]


# ----------------------------------------------------------------------------- faithfulness

@pytest.mark.parametrize("name", SHIPPED)
def test_both_steps_are_faithful_open_loop(name):
    """0.3 s open loop from the crutch strike vs 0.01 ms Euler: the default step
    (1 ms BDF2) within 3 mm, 0.2 deg, and the ground forces each step applied
    within 2% of the peak force of the reference's mean over that step; the
    implicitfast step too, but for the high-SCI gaits' friction, 2.5% (where
    the crutch tip, sliding since its strike, sticks, the 1 ms step keeps it
    sliding a few steps longer; README "Physics step")."""
    sol = Solution.load(references.reference_path(name))
    window = 0.3
    ref = replay(sol, dt=1e-5, integrator="Euler", stop_on_fall=False)
    bdf2 = replay(sol, dt=1e-3, integrator="BDF2", stop_on_fall=False)
    mm, deg, fx, fy = replay_errors(bdf2, ref, load_model(sol.body), window)
    assert mm < 3.0 and deg < 0.2 and fx < 0.02 and fy < 0.02
    rep = replay(sol, dt=1e-3, integrator="implicitfast", stop_on_fall=False)
    mm, deg, fx, fy = replay_errors(rep, ref, load_model(sol.body, second_order=False), window)
    assert mm < 3.0 and deg < 0.2
    assert fy < 0.02 and fx < (0.025 if sol.body.sci == "high" else 0.02)


def _closed_loop_deviation(gait: Solution, physics: dict | None = None,
                           env_class=CrutchGaitEnv) -> tuple[float, float]:
    """Largest difference (mm of root_x/root_z, deg of the angles) over one
    cycle under the gait's controller between the implicitfast step (or
    ``physics`` in ``env_class``) and 0.01 ms Euler, compared at the control
    steps; fails if either run falls."""
    from crutchenv.controller import GaitController
    ctrl = GaitController(gait, dt=0.01)
    runs = []
    converged = ({"timestep": 1e-5, "integrator": "Euler"}, CrutchGaitEnv)
    for settings, make_env in (converged, (physics or IMPLICITFAST_PHYSICS, env_class)):
        env = make_env(gait.body, reference=gait, reset_noise_scale=0.0, **settings)
        env.reset(seed=0)
        ctrl.reset()
        q = []
        for _ in range(int(round(gait.cycle_time / env.dt))):
            _, _, terminated, _, _ = env.step(ctrl.act(env))
            assert not terminated
            q.append(env.data.qpos.copy())
        runs.append(np.array(q))
    dq = np.abs(runs[1] - runs[0]) * SCALE
    return float(dq[:, :2].max()), float(dq[:, 2:].max())


def test_implicitfast_step_walks_a_closed_loop_cycle(gait):
    """The controller walks a whole cycle of the shipped low gait at the
    implicitfast step as at the converged one (1 ms: 3.6 mm / 1.42 deg apart after the 2.5 s
    cycle of the planted 0.5 m/s gait; 5.5 mm / 1.48 deg before the gait's start
    velocity was moved half a step back, 13.0 mm / 1.84 deg with the former
    whole-knot clock): a regression bound, not the issue's 3 mm / 0.2 deg, which
    this gait's closed loop misses (README, "Physics step")."""
    mm, deg = _closed_loop_deviation(gait)
    assert mm < 6.0 and deg < 2.5


@pytest.mark.parametrize("name", ["low_fast", "low_brisk"])
def test_implicitfast_step_meets_the_closed_loop_bound(name):
    """On the 1.0 m/s low-SCI gait and on the environment's low-SCI gait
    (``low_brisk``, 0.5 m/s in 1.2 s cycles) a whole closed-loop cycle at the
    implicitfast step stays within the issue's 3 mm / 0.2 deg of the converged run
    (measured 0.71 mm / 0.10 deg and 0.59 mm / 0.15 deg; ``low_fast`` 3.7 mm /
    0.84 deg before the start velocity was moved half a step back).  Positions
    only: their ground forces differ by 2.3-4.1% (friction, against the
    converged mean over the step) and 2.7-3.3% (normal force) of the peak,
    above the issue's 2% (README, "Physics step")."""
    mm, deg = _closed_loop_deviation(Solution.load(references.reference_path(name)))
    assert mm < 3.0 and deg < 0.2


def test_a_second_order_step_outside_mj_step_meets_the_closed_loop_bound(monkeypatch):
    """The prototype of ``benchmarks/bench_second_order_step.py`` (README, "A
    second-order step, prototyped outside mj_step"): linearly implicit BDF2 at
    1 ms, the whole ODE's Jacobian by differences, walks a closed-loop cycle of
    the high-SCI gait within the issue's 3 mm / 0.2 deg of the converged run
    (measured 0.42 mm / 0.05 deg; the default step 1.01 / 0.75), and BDF2 on
    the velocities alone, in the form of MuJoCo's steps, does not (10.1 / 1.35)."""
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "benchmarks"))
    import bench_second_order_step as proto
    gait = Solution.load(references.reference_path("high"))

    def deviation(scheme: str, start: str) -> tuple[float, float]:
        step = type("Step", (proto.PrototypeStep,), {"scheme": scheme})
        return _closed_loop_deviation(gait, {"timestep": proto.STEP, "integrator": start}, step)

    mm, deg = deviation("bdf2", "RK4")         # RK4: the reset keeps the gait's start
    assert mm < 3.0 and deg < 0.2
    mm, deg = deviation("bdf2 in MuJoCo's form", "implicitfast")
    assert mm > 3.0 and deg > 0.2


def test_the_analytic_derivatives_give_the_finite_difference_bdf2_step(monkeypatch, gait):
    """The BDF2 step of ``benchmarks/bench_second_order_step.py`` in the form a C
    step would take (README, "What the analytic route would cost"): the
    derivatives from the CasADi model (the implicit residual's Jacobian
    ``R_y`` and ``d act_dot / d act``) and two small solves give the same
    increment as the whole ODE's finite-difference Jacobian and one solve of
    size 16, at every knot of the low-SCI gait (first step and later ones);
    the two differ by the differences' truncation, below 1e-5 of the step."""
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "benchmarks"))
    import bench_second_order_step as proto
    m = load_model(gait.body)
    d = mujoco.MjData(m)
    derivatives = proto.ResidualDerivatives(m)
    for k in range(0, len(gait.x), 10):
        y, previous = gait.x[k], (None if k == 0 else gait.x[k - 1])
        d.ctrl[:] = full_controls(m, gait.u[k])
        f0, J = proto.jacobian(m, d, y)            # leaves d at y: its qacc and M
        full = proto.increment("bdf2", y, previous, f0, J, m.nq, m.nv)
        R, D = derivatives(y, d.qacc, gait.u[k])
        assert np.count_nonzero(D - np.diag(np.diag(D))) == 0    # one activation each
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        reduced = proto.reduced_increment(y, previous, f0, R, M, D, m.nq, m.nv)
        assert np.abs(reduced - full).max() < 1e-5 * np.abs(full).max()


def test_replay_starts_half_a_step_back_except_with_rk4(gait):
    """The replay starts the Euler family with the gait's velocity moved half a
    step back (crutchenv.model.leapfrog_start: by half the first step's own
    velocity change) and RK4 with the gait's velocity; positions and
    activations are the gait's either way."""
    x0 = gait.x[0]
    rk4 = replay(gait, dt=1e-4, integrator="RK4", stop_on_fall=False)
    np.testing.assert_array_equal(rk4.qvel[0], x0[5:10])
    rep = replay(gait, dt=1e-3, integrator="implicitfast", stop_on_fall=False)
    np.testing.assert_allclose(rep.qpos[0], x0[:5], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(rep.act[0], x0[10:])
    # the shift is minus half the velocity change of one step from the exact
    # start, taken here on a model of its own
    shift = rep.qvel[0] - x0[5:10]
    assert np.abs(shift).max() > 1e-6
    step = rep.t[1] - rep.t[0]
    m = load_model(gait.body, second_order=False)
    m.opt.integrator, m.opt.timestep = mujoco.mjtIntegrator.mjINT_IMPLICITFAST, step
    d = mujoco.MjData(m)
    set_state(d, x0)
    d.ctrl[:n_excitations(m)] = rep.ctrl[0]
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d)
    np.testing.assert_allclose(shift, -0.5 * (d.qvel - x0[5:10]), rtol=0, atol=1e-12)
