"""Open-loop replay of an optimized gait cycle in MuJoCo.

:func:`replay` sets MuJoCo's full state at t = 0 from a :class:`Solution`
(qpos, qvel *and* act; for Euler, implicit and implicitfast the velocity is
moved half a step back, as their leapfrog stepping needs:
:func:`crutchenv.model.leapfrog_start`), drives the six actuators with the solution's
excitations interpolated as its transcription defines them, and integrates
with a fine step over one or more cycles (the controls repeat with the cycle
time).  It records every step: states, the control applied, the ground
reaction forces and the contact heights.

Step grid.  Every mesh interval [t_k, t_k+1] of length h_k is split into
``n_k = ceil(h_k / dt)`` equal steps (so the step is at most ``dt`` and every
node time is a sample time exactly: no interpolation is needed to compare the
replay with the solution).  MuJoCo holds ``ctrl`` constant during a step,
including the RK4 stages; it is set to the excitation at the middle of the
step (the midpoint rule: second order in the step, like the RK4 error in the
controls).  Excitations between nodes:

- trapezoidal: piecewise linear between u_k and u_k+1;
- hermite-simpson: the quadratic through u_k, u_mid,k (the interval's midpoint
  control, ``solution.extra["u_mid"]``) and u_k+1.

Values are clipped to the actuators' [0, 1] range (MuJoCo would clamp them
anyway).  :func:`control_schedule` returns this grid and table, so that other
integrators (e.g. the CasADi one of :mod:`optimize.validate`) can use exactly
the same controls.

Model check.  Before replaying, ``crutchenv.model_parameters(model)`` is
compared with ``solution.model_params``; a difference raises
:class:`~crutchenv.solution.SolutionError` listing it (``allow_mismatch=True``
replays anyway, with a warning, and records the differences).  With
``contact="native"`` the known differences of MuJoCo's native contacts (the
contact plugin's stiffnesses set to 0, ``native_contact`` True) are expected
and accepted.

Sign conventions: ground reaction forces are [Fx, Fy] in N acting on the body
(forward +, up +); heights are the contact points' heights above the ground
(m, negative = penetration).  This module must not import ``optimize`` or
CasADi (the MuJoCo world).
"""

from __future__ import annotations

import copy
import math
import time as _time
import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np
from mujoco import rollout as _rollout

from .model import (CONTACT_MODES, full_controls, leapfrog_start, load_model,
                    model_parameters)
from .bdf2 import SECOND_ORDER, has_step
from .bdf2 import step_friction as bdf2_step_friction
from .solution import Solution, SolutionError, compare_params
from .contacts import contact_outputs, step_friction
from .state import NX, QPOS, QVEL, set_state, split

INTEGRATORS = {"RK4": mujoco.mjtIntegrator.mjINT_RK4,
               "Euler": mujoco.mjtIntegrator.mjINT_EULER,
               "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
               "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}
# parameters that differ, by construction, between a plugin-contact solution and
# the same model with MuJoCo's native contacts (crutchenv.model._set_contact_mode)
NATIVE_CONTACT_DIFFERENCES = (("contact", "stiffness"), ("contact", "offground_stiffness"),
                              ("native_contact",))
_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
_BAD_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL,
                 mujoco.mjtWarning.mjWARN_BADQPOS)


@dataclass(frozen=True)
class FallCriteria:
    """When an open-loop replay counts as fallen.

    ``trunk_deg``: allowed trunk angle range (deg; + leans backward, forward
    lean negative); ``min_hip_height``: lowest allowed hip height (root_z, m).
    Non-finite states and MuJoCo's bad-state warnings count as a fall too.
    """
    trunk_deg: tuple[float, float] = (-80.0, 60.0)
    min_hip_height: float = 0.5


# ----------------------------------------------------------------------------- controls

@dataclass
class ControlSchedule:
    """The step grid and control table of one cycle (see the module docstring).

    ``steps`` (S,) step lengths (s); ``ctrl`` (S, 6) the excitation held during
    each step; ``t`` (S+1,) sample times (s), t[0] = 0, t[-1] = cycle time;
    ``node_sample`` (N,) index into ``t`` of every node; ``chunks`` list of
    (first step, last step + 1, step length) runs of equal steps.
    """
    steps: np.ndarray
    ctrl: np.ndarray
    t: np.ndarray
    node_sample: np.ndarray
    chunks: list[tuple[int, int, float]]

    @property
    def n_steps(self) -> int:
        """S, the number of integration steps over the cycle."""
        return int(self.steps.shape[0])


def _interval_controls(solution: Solution, method: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(u at the nodes (N, 6), u at interval midpoints (N-1, 6) or None)."""
    if method == "hermite-simpson":
        u_mid = solution.extra.get("u_mid")
        if u_mid is None:
            raise SolutionError(
                "a hermite-simpson solution needs its interval midpoint controls "
                "(extra['u_mid']); this one has none: re-solve it with crutchgait optimize")
        return solution.u, np.asarray(u_mid, float)
    if method != "trapezoidal":
        raise SolutionError(f"unknown transcription method {method!r}: expected "
                            f"'trapezoidal' or 'hermite-simpson'")
    return solution.u, None


def control_schedule(solution: Solution, dt: float = 1e-4) -> ControlSchedule:
    """Step grid and per-step excitations of one cycle, at most ``dt`` s per step.

    The transcription method is ``solution.options["method"]`` (default
    trapezoidal).  See the module docstring for the interpolation rules.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive step in s, got {dt!r}")
    method = solution.options.get("method", "trapezoidal")
    u, u_mid = _interval_controls(solution, method)
    h = np.diff(solution.t)
    n_sub = np.maximum(1, np.ceil(h / dt - 1e-9)).astype(int)
    steps, ctrl, chunks = [], [], []
    for k, (hk, nk) in enumerate(zip(h, n_sub)):
        s = (np.arange(nk) + 0.5) / nk                      # step midpoints in [0, 1]
        if u_mid is None:
            uk = u[k] + s[:, None] * (u[k + 1] - u[k])
        else:                                                 # Lagrange quadratic
            l0, lm, l1 = 2 * (s - 0.5) * (s - 1), -4 * s * (s - 1), 2 * s * (s - 0.5)
            uk = l0[:, None] * u[k] + lm[:, None] * u_mid[k] + l1[:, None] * u[k + 1]
        ctrl.append(uk)
        step = hk / nk
        start = sum(len(c) for c in ctrl[:-1])
        if chunks and abs(chunks[-1][2] - step) <= 1e-12 * step:
            chunks[-1] = (chunks[-1][0], start + nk, chunks[-1][2])
        else:
            chunks.append((start, start + nk, step))
        steps.append(np.full(nk, step))
    steps = np.concatenate(steps)
    node_sample = np.concatenate([[0], np.cumsum(n_sub)])
    t = np.concatenate([[0.0], np.cumsum(steps)])
    t[node_sample] = solution.t          # exact node times (no round-off drift)
    return ControlSchedule(steps=steps, ctrl=np.clip(np.concatenate(ctrl), 0.0, 1.0), t=t,
                           node_sample=node_sample, chunks=chunks)


# ----------------------------------------------------------------------------- model

def _masked(params: dict, reference: dict, paths) -> dict:
    """Copy of ``params`` with the entries at ``paths`` taken from ``reference``."""
    out = copy.deepcopy(params)
    for path in paths:
        src, dst = reference, out
        for key in path[:-1]:
            src, dst = src.get(key, {}), dst.setdefault(key, {})
        if path[-1] in src:
            dst[path[-1]] = copy.deepcopy(src[path[-1]])
        else:
            dst.pop(path[-1], None)
    return out


def check_replay_model(solution: Solution, model: mujoco.MjModel, contact: str = "plugin",
                       allow_mismatch: bool = False) -> list[str]:
    """Compare the model's parameters with the solution's; return the differences.

    Raises SolutionError when they differ (unless ``allow_mismatch``, which
    warns instead).  ``contact="native"`` accepts the native-contact
    differences (NATIVE_CONTACT_DIFFERENCES).
    """
    params = model_parameters(model)
    if contact == "native":
        params = _masked(params, solution.model_params, NATIVE_CONTACT_DIFFERENCES)
    diffs = compare_params(solution.model_params, params, rtol=1e-9,
                           names=("solution", "model"))
    if diffs and not allow_mismatch:
        solution.check_model(params)          # raises SolutionError listing them
    if diffs:
        warnings.warn(f"replaying a solution on a different model ({len(diffs)} parameter "
                      f"difference(s), e.g. {diffs[0]}); allow_mismatch=True", stacklevel=3)
    return diffs


# ----------------------------------------------------------------------------- replay

@dataclass
class Replay:
    """An open-loop replay: every step of the simulation (M samples).

    Arrays: ``t`` (M,) s; ``qpos`` (M, 5) [root_x, root_z (m), trunk, hip,
    shoulder (rad)]; ``qvel`` (M, 5); ``act`` (M, 6); ``ctrl`` (M, 6) the
    excitation held from sample i to i+1 (the last row repeats the previous);
    ``grf_foot``, ``grf_tip`` (M, 2) [Fx, Fy] N on the body; ``heights`` (M, 2)
    [foot, crutch tip] m above the ground.  ``node_sample`` (cycles_done, N)
    index of the samples at the solution's node times of each complete cycle.
    ``fall_time`` (s) and ``fall_reason`` are None if the replay did not fall
    (see :class:`FallCriteria`); the replay stops at a fall when
    ``stop_on_fall``.  ``model_differences`` lists accepted parameter
    differences (``allow_mismatch``).
    """
    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray
    grf_foot: np.ndarray
    grf_tip: np.ndarray
    heights: np.ndarray
    node_sample: np.ndarray
    cycle_time: float
    cycles: int
    dt: float
    integrator: str
    contact: str
    fall_time: float | None = None
    fall_reason: str | None = None
    model_differences: list[str] = field(default_factory=list)
    wall_time: float = 0.0           # s, simulation + contact outputs
    cycle_node_sample: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    steps_per_cycle: int = 0

    @property
    def x(self) -> np.ndarray:
        """(M, 16) states [qpos, qvel, act], the layout of Solution.x."""
        return np.hstack([self.qpos, self.qvel, self.act])

    @property
    def fell(self) -> bool:
        """True if the replay met a fall criterion (``fall_time`` is set)."""
        return self.fall_time is not None

    @property
    def cycles_done(self) -> int:
        """Number of complete cycles replayed (before a fall, if any)."""
        return int(self.node_sample.shape[0])

    def nodes_reached(self, cycle: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(node numbers, sample indices) of the nodes of ``cycle`` that the
        replay reached (all N unless it stopped at a fall)."""
        samples = cycle * self.steps_per_cycle + self.cycle_node_sample
        ok = samples < self.t.shape[0]
        return np.flatnonzero(ok), samples[ok]

    def at_nodes(self, cycle: int = 0) -> np.ndarray:
        """(N, 16) replayed states at the solution's node times of ``cycle``."""
        if cycle >= self.cycles_done:
            raise ValueError(f"the replay has {self.cycles_done} complete cycle(s) "
                             f"(it fell at {self.fall_time} s)")
        return self.x[self.node_sample[cycle]]


def _fall_index(qpos: np.ndarray, qvel: np.ndarray, criteria: FallCriteria):
    """(first sample index that counts as fallen, reason) or (None, None)."""
    finite = np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)
    trunk = np.degrees(qpos[:, 2])
    lo, hi = criteria.trunk_deg
    checks = (("non-finite state", ~finite),
              (f"trunk outside [{lo:g}, {hi:g}] deg", (trunk < lo) | (trunk > hi)),
              (f"hip height below {criteria.min_hip_height:g} m",
               qpos[:, 1] < criteria.min_hip_height))
    first, reason = None, None
    for name, bad in checks:
        if bad.any():
            i = int(np.argmax(bad))
            if first is None or i < first:
                first, reason = i, name
    return first, reason


def _warnings_count(d: mujoco.MjData) -> int:
    return sum(int(d.warning[int(w)].number) for w in _BAD_WARNINGS)


def _prepare_model(solution, model, contact, integrator, allow_mismatch):
    if contact not in CONTACT_MODES:
        raise ValueError(f"contact must be one of {CONTACT_MODES}, got {contact!r}")
    second_order = integrator == SECOND_ORDER
    if integrator not in INTEGRATORS and not second_order:
        raise ValueError(f"integrator must be one of {sorted([*INTEGRATORS, SECOND_ORDER])}, "
                         f"got {integrator!r}")
    if model is None:
        model = load_model(solution.body, contact=contact, second_order=second_order)
    elif second_order and not has_step(model):
        raise ValueError("integrator 'BDF2' needs a model with the BDF2 step: pass "
                         "load_model(..., second_order=True) or no model")
    elif not second_order and has_step(model):
        raise ValueError(f"integrator {integrator!r} needs a model without the BDF2 step "
                         f"(load_model's default): pass load_model(..., second_order=False) "
                         f"or no model")
    diffs = check_replay_model(solution, model, contact, allow_mismatch)
    m = copy.deepcopy(model)     # the caller's model keeps its timestep and integrator
    m.opt.integrator = INTEGRATORS["Euler" if second_order else integrator]
    return m, diffs


def _initial_state(m, d, x0: np.ndarray, u0: np.ndarray, step: float) -> np.ndarray:
    """MuJoCo's full state starting a run of steps of ``step`` s from the
    gait state ``x0`` (its velocity moved half a step back for the Euler
    family: :func:`crutchenv.model.leapfrog_start`)."""
    mujoco.mj_resetData(m, d)
    set_state(d, x0)
    d.ctrl[:len(u0)] = u0          # the excitations; the friction helpers' ctrl follow
    m.opt.timestep = step
    mujoco.mj_forward(m, d)
    leapfrog_start(m, d)
    state = np.empty(mujoco.mj_stateSize(m, _SPEC))
    mujoco.mj_getState(m, d, state, _SPEC)
    return state


def _simulate(m, x0, sched: ControlSchedule, cycles: int, fall: FallCriteria,
              stop_on_fall: bool):
    """Roll out ``cycles`` cycles of the schedule from x0, one ``mujoco.rollout``
    per run of equal steps, checking for a fall after each.

    Returns (X (M, 16) states, U (M, 6) controls, complete cycles, index of the
    first fallen sample or None, its reason); with ``stop_on_fall`` the arrays
    end at that sample.
    """
    d = mujoco.MjData(m)
    state = _initial_state(m, d, x0, sched.ctrl[0], sched.chunks[0][2])
    states, ctrls, done = [state[None, 1:1 + NX]], [], 0
    fall_i, reason = _fall_index(states[0][:, QPOS], states[0][:, QVEL], fall)
    for c in range(cycles):
        for a, b, step in sched.chunks:
            if fall_i is not None and stop_on_fall:
                break
            m.opt.timestep = step
            out = _rollout.rollout(m, d, state[None], full_controls(m, sched.ctrl[None, a:b]))[0][0]
            first = sum(len(s) for s in states)          # sample index of out[0]
            states.append(out[:, 1:1 + NX])
            ctrls.append(sched.ctrl[a:b])
            state = out[-1].copy()
            if fall_i is None:
                x = out[:, 1:1 + NX]
                fall_i, reason = _fall_index(x[:, QPOS], x[:, QVEL], fall)
                if fall_i is None and _warnings_count(d):    # MuJoCo reset the state
                    fall_i, reason = 0, "MuJoCo bad-state warning"
                fall_i = None if fall_i is None else first + fall_i
        if fall_i is not None and stop_on_fall:
            break
        done = c + 1
    X = np.concatenate(states)
    U = np.concatenate(ctrls + [ctrls[-1][-1:] if ctrls else sched.ctrl[:1]])
    if stop_on_fall and fall_i is not None:
        X, U = X[:fall_i + 1], U[:fall_i + 1]
    return X, U, done, fall_i, reason


def replay(solution: Solution, model: mujoco.MjModel | None = None, cycles: int = 1,
           dt: float = 1e-4, integrator: str = "RK4", contact: str = "plugin",
           allow_mismatch: bool = False, stop_on_fall: bool = True,
           fall: FallCriteria = FallCriteria()) -> Replay:
    """Replay ``solution`` open loop in MuJoCo for ``cycles`` cycles.

    Args:
        solution: the gait cycle to replay.
        model: the MuJoCo model; default ``crutchenv.load_model(**options, contact=contact)``
            with the model options recorded in the solution.  It is not modified.
        cycles: number of cycles (the controls repeat with the cycle time).
        dt: largest integration step (s); each mesh interval gets an integer
            number of equal steps.
        integrator: "RK4" (default), "Euler", "implicit", "implicitfast" or "BDF2"
            (the second-order step: the model must have it, see
            ``crutchenv.load_model(second_order=True)``).
        contact: "plugin" (the optimizer's contact law) or "native" (MuJoCo's own
            contacts, a robustness check).
        allow_mismatch: replay even if the model's parameters differ from the
            solution's (warns; the differences are in ``Replay.model_differences``).
        stop_on_fall: stop at the first sample that counts as fallen (``fall``).

    Raises:
        SolutionError: the model differs from the solution's (and not
            ``allow_mismatch``), or the solution lacks what its method needs.
        ValueError: a bad argument.
    """
    if not isinstance(solution, Solution):
        raise ValueError(f"replay needs a crutchenv.solution.Solution, got "
                         f"{type(solution).__name__}")
    if int(cycles) != cycles or cycles < 1:
        raise ValueError(f"cycles must be a positive integer, got {cycles!r}")
    cycles = int(cycles)
    wall0 = _time.perf_counter()
    m, diffs = _prepare_model(solution, model, contact, integrator, allow_mismatch)
    sched = control_schedule(solution, dt)
    X, U, done, fall_i, reason = _simulate(m, solution.x[0], sched, cycles, fall,
                                           stop_on_fall)
    T, n_steps = solution.cycle_time, sched.n_steps
    t = np.concatenate([c * T + sched.t[:-1] for c in range(cycles)] + [[cycles * T]])
    t = t[:X.shape[0]]
    qpos, qvel, act = split(X)
    forces = contact_outputs(m, X, U)
    grf_foot, grf_tip = forces["grf_foot"], forces["grf_crutch_tip"]
    heights = np.column_stack([forces["height_foot"], forces["height_crutch_tip"]])
    node_sample = np.array([c * n_steps + sched.node_sample for c in range(done)],
                           dtype=int).reshape(done, solution.n_nodes)
    return Replay(t=t, qpos=qpos, qvel=qvel, act=act, ctrl=U, grf_foot=grf_foot,
                  grf_tip=grf_tip, heights=heights, node_sample=node_sample, cycle_time=T,
                  cycles=cycles, dt=float(dt), integrator=integrator, contact=contact,
                  fall_time=None if fall_i is None else float(t[min(fall_i, len(t) - 1)]),
                  fall_reason=reason, model_differences=diffs,
                  wall_time=_time.perf_counter() - wall0,
                  cycle_node_sample=sched.node_sample.copy(), steps_per_cycle=n_steps)


def step_forces(rep: Replay, model: mujoco.MjModel, samples: int | None = None) -> np.ndarray:
    """The ground forces of a replay's steps, (S - 1, 4) [foot Fx, Fy, crutch
    tip Fx, Fy] (N) over its first ``samples`` samples (default all): the
    friction each step applied (:func:`crutchenv.contacts.step_friction`, with
    ``model`` stepping as the replay did: its integrator is set to the
    replay's, on a copy; for a BDF2 replay its mean over the step,
    :func:`crutchenv.bdf2.step_friction`) and the normal force at the step's
    end sample.  At an implicit step this friction, not the one at the
    samples, is what a converged simulation's mean friction over the step
    (:func:`reference_step_forces`) is to be compared with (README "Physics
    step")."""
    n = len(rep.t) if samples is None else int(samples)
    if rep.integrator == SECOND_ORDER:
        at_states = np.column_stack([rep.grf_foot[:n, 0], rep.grf_tip[:n, 0]])
        means = bdf2_step_friction(at_states, np.diff(rep.t[:n]))
        fx = {"foot": means[:, 0], "crutch_tip": means[:, 1]}
    else:
        if has_step(model):
            raise ValueError(f"the friction of a {rep.integrator} replay's steps needs the "
                             f"model it stepped, without the BDF2 step: pass "
                             f"load_model(..., second_order=False)")
        m = copy.deepcopy(model)
        m.opt.integrator = INTEGRATORS[rep.integrator]
        x = np.hstack([rep.qpos, rep.qvel, rep.act])[:n]
        fx = step_friction(m, x, rep.ctrl[:n - 1])
    return np.column_stack([fx["foot"], rep.grf_foot[1:n, 1],
                            fx["crutch_tip"], rep.grf_tip[1:n, 1]])


def reference_step_forces(ref: Replay, t: np.ndarray) -> np.ndarray:
    """What :func:`step_forces` of a coarse run sampled at ``t`` is to be
    compared with, from a finely sampled (converged) replay ``ref``: per
    interval ``(t[k], t[k + 1]]`` the mean friction over it and the normal
    force at its end, (len(t) - 1, 4) [foot Fx, Fy, crutch tip Fx, Fy] (N)."""
    forces = np.hstack([ref.grf_foot, ref.grf_tip])
    out = np.empty((len(t) - 1, 4))
    for k in range(len(t) - 1):
        inside = (ref.t > t[k] + 1e-9) & (ref.t <= t[k + 1] + 1e-9)
        if not inside.any():
            raise ValueError(f"no sample of the reference in ({t[k]}, {t[k + 1]}] s: "
                             f"it must be sampled more finely than t")
        out[k, ::2] = forces[inside, ::2].mean(axis=0)
    for j in (1, 3):
        out[:, j] = np.interp(t[1:], ref.t, forces[:, j])
    return out


def replay_errors(rep: Replay, ref: Replay, model: mujoco.MjModel,
                  window: float) -> tuple[float, float, float, float]:
    """How far a replay lies from a converged one ``ref`` of the same gait over
    its first ``window`` s: the largest errors (mm of root_x/root_z, deg of
    the angles, and the friction and normal force as fractions of ``ref``'s
    peak |force| over the window), the forces as :func:`step_forces` against
    :func:`reference_step_forces`."""
    n = int(np.sum(rep.t <= window + 1e-12))
    t = rep.t[:n]
    ref_q = np.column_stack([np.interp(t, ref.t, ref.qpos[:, j])
                             for j in range(ref.qpos.shape[1])])
    dq = np.abs(rep.qpos[:n] - ref_q)
    ref_forces = np.hstack([ref.grf_foot, ref.grf_tip])
    peak = np.abs(ref_forces[ref.t <= window + 1e-12]).max()
    df = np.abs(step_forces(rep, model, samples=n) - reference_step_forces(ref, t)) / peak
    return (float(dq[:, :2].max() * 1e3), float(np.degrees(dq[:, 2:].max())),
            float(df[:, ::2].max()), float(df[:, 1::2].max()))


def replay_intervals(solution: Solution, model: mujoco.MjModel | None = None,
                     dt: float = 1e-4, integrator: str = "RK4", contact: str = "plugin",
                     allow_mismatch: bool = False) -> np.ndarray:
    """(N-1, 16) states reached by integrating each mesh interval alone.

    Interval k starts from the solution's node state x_k (with its controls, on
    the same step grid as :func:`replay`) and ends at t_k+1; the difference
    from x_k+1 is the transcription's local (one-interval) error, free of the
    amplification by the open-loop instability.  One batched ``mujoco.rollout``
    per run of equal steps.
    """
    m, _ = _prepare_model(solution, model, contact, integrator, allow_mismatch)
    sched = control_schedule(solution, dt)
    d = mujoco.MjData(m)
    ns = sched.node_sample
    n_sub = np.diff(ns)
    out = np.empty((solution.n_nodes - 1, NX))
    # group intervals with the same step length and count: one batch each
    keys = [(int(n), float(sched.steps[ns[k]])) for k, n in enumerate(n_sub)]
    for key in dict.fromkeys(keys):
        ks = [k for k, kk in enumerate(keys) if kk == key]
        n, step = key
        init = np.stack([_initial_state(m, d, solution.x[k], sched.ctrl[ns[k]], step)
                         for k in ks])
        ctrl = np.stack([sched.ctrl[ns[k]:ns[k] + n] for k in ks])
        # m.opt.timestep is `step`: _initial_state set it
        res, _ = _rollout.rollout(m, d, init, full_controls(m, ctrl))
        out[ks] = res[:, -1, 1:1 + NX]
    return out
