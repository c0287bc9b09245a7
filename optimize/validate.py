"""Cross-world validation of an optimized gait: CasADi model vs MuJoCo replay.

:func:`validate` answers "does MuJoCo reproduce what the optimizer predicted?"
with a report (a JSON-able dict) of:

- ``dynamics_residual``: the largest relative difference between the CasADi
  state derivative ``xdot(x, u)`` and MuJoCo's ``[qvel, qacc, act_dot]`` after
  ``mj_forward`` at the solution's nodes (and Hermite-Simpson midpoints); per
  component it is ``max|mujoco - casadi| / max|casadi|`` over the nodes.  Round
  off (~1e-11) when the two worlds run one model.
- the open-loop replay (:func:`crutchenv.replay.replay`) over the first cycle,
  compared with the solution at the node times: per-coordinate RMS and max
  deviation (``rms_mm``/``max_mm`` over root_x, root_z in mm; ``rms_deg``/
  ``max_deg`` over trunk, hip, shoulder in deg), activations, ground reaction
  forces (replay vs the CasADi forces at the solution's nodes, N), the phase
  events seen in the replay (contact heights crossing 0) and the crutch-stance
  fraction;
- ``model_integration``: the same comparison for the optimizer's own physics,
  the CasADi ``xdot`` integrated with RK4 on the replay's step grid and
  controls from x(0), and its largest difference from the MuJoCo replay;
- ``local``: each mesh interval integrated alone from its start node (the
  transcription's one-interval error, free of the open-loop instability);
- ``periodicity`` of the solution (x(T) - x(0), all states but root_x);
- ``time_to_fall_s`` of the open-loop replay over ``cycles`` cycles;
- with ``closed_loop_cycles``: the closed-loop walk (:func:`closed_loop`, from
  :mod:`crutchenv.closed_loop`): the gait walked under its tracking
  controller at the environment's default physics, ``report["closed_loop"]``,
  its headline figures (``closed_loop_cycles``, ``closed_loop_rms_mm``,
  ``closed_loop_max_mm``, ``closed_loop_max_deg``, ``feedback_share``) also
  at the top level.

``versions`` names what produced the report (:func:`validation_versions`:
the packages, Python and a hash of the plugins' C sources).

``open_loop_passed`` is the open-loop consistency checks below,
``closed_loop_passed`` the closed-loop walk (None when not run), ``passed``
both; :func:`verdict` says in one line which check a gait passed, and
``advice`` (:func:`advice`) what to try where a check failed.

Why the one-cycle drift is not checked by default.  Slow swing-through gaits
are strongly open-loop unstable: the shipped 100-node low-SCI gait (0.5 m/s,
crutchenv/data/low.npz) has per-interval errors of 0.6 mm / 0.14 deg, and MuJoCo
and the CasADi RK4 integration agree to 5e-3 mm over its 3 s replay, yet the
replay deviates up to 164 mm / 35 deg over its first cycle and falls at 3.0 s
(its linearized cycle map grows errors about 1500-fold; README, "Replaying and
validating"); on the former gaits 200 trapezoidal or 100 Hermite-Simpson nodes
drifted as much.  The one-cycle deviation measures the gait's instability
more than the agreement of the two worlds, so the default pass criteria are
the agreement checks (:data:`DEFAULT_TOLERANCES`): dynamics residual, MuJoCo
vs CasADi integration, one-interval errors and a converged solution; give
``max_mm``/``max_deg`` (``--tol-mm``/``--tol-deg``) to check the drift too.

:func:`refine` re-solves the case on several meshes and reports how the replay
errors fall with the mesh (observed order of convergence); ``contact="native"``
adds a replay with MuJoCo's own contacts (a robustness comparison: the dynamics
residual is computed on the plugin model only).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import casadi as ca
import numpy as np

from crutchenv.closed_loop import closed_loop, closed_loop_verdict
from crutchenv.contacts import ContactReader
from crutchenv.features import SKATING_M, solution_sliding
from crutchenv.model import load_model
from crutchenv.replay import FallCriteria, Replay, control_schedule, replay, replay_intervals
from crutchenv import plugins
from crutchenv.solution import (ANGLE_COORDS, COORD_NAMES, CONTROL_NAMES, STATE_NAMES,
                                Solution, package_versions)
from crutchenv.state import ACT, QPOS, QVEL, set_state

from .dynamics import model_functions

# Default pass criteria.  None = reported, not checked.
DEFAULT_TOLERANCES = {
    "dynamics_residual": 1e-8,     # relative, CasADi xdot vs MuJoCo at the nodes
    "model_integration_mm": 1.0,   # MuJoCo replay vs CasADi RK4, first cycle
    "model_integration_deg": 0.1,
    "local_mm": 1.0,               # one-interval error (mesh accuracy)
    "local_deg": 0.5,
    "max_mm": None,                # one-cycle open-loop drift (see module docstring)
    "max_deg": None,
    "converged": True,             # the solution's solver status
}
TRANSLATIONS = [c for c in COORD_NAMES if c not in ANGLE_COORDS]   # root_x, root_z
_SCALE_Q = np.array([1000.0 if c in TRANSLATIONS else 180 / math.pi for c in COORD_NAMES])
_BLOCK = 1000   # RK4 steps per CasADi mapaccum call
_EVENTS = {("tip", False, True): "crutch_strike", ("tip", True, False): "crutch_lift_off",
           ("foot", False, True): "foot_strike", ("foot", True, False): "foot_lift_off"}


# ----------------------------------------------------------------------------- pieces

def _finite(v):
    """float(v), or None for NaN/inf/None (JSON-safe)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def dynamics_residual(solution: Solution, model, functions=None) -> dict:
    """CasADi ``xdot`` vs MuJoCo ``mj_forward`` at the solution's nodes.

    States x = [qpos, qvel, act] and controls u are those of the nodes and, for
    Hermite-Simpson, of the interval midpoints.  Returns ``dynamics_residual``
    (max over the 16 components of max|mujoco - casadi| / max|casadi| over the
    points; the absolute difference for a component that is 0 everywhere), the
    same per block (qvel, qacc, act_dot) and ``grf_model_residual_N`` (the
    contact plugin's forces vs the CasADi ground reaction forces, N).
    """
    import mujoco
    f = functions or model_functions(model)
    xs, us = [solution.x], [solution.u]
    if "x_mid" in solution.extra and "u_mid" in solution.extra:
        xs.append(solution.extra["x_mid"])
        us.append(solution.extra["u_mid"])
    X, U = np.vstack(xs), np.clip(np.vstack(us), 0, 1)
    n = X.shape[0]
    ref = np.asarray(f.xdot.map(n)(X.T, U.T)).T
    grf_ca = _mapped_grf(f, X)
    d = mujoco.MjData(model)
    reader = ContactReader(model)
    mj, grf_mj, h = np.empty_like(ref), np.empty((n, 2, 2)), np.empty(2)
    for k in range(n):
        set_state(d, X[k])
        d.ctrl[:U.shape[1]] = U[k]          # the excitations; the friction helpers follow
        mujoco.mj_forward(model, d)
        mj[k] = np.concatenate([d.qvel, d.qacc, d.act_dot])
        reader.read(model, d, grf_mj[k], h)
    err, scale = np.abs(mj - ref).max(axis=0), np.abs(ref).max(axis=0)
    rel = np.where(scale > 0, err / np.where(scale > 0, scale, 1.0), err)
    return {
        "dynamics_residual": float(rel.max()),
        "dynamics_residual_per_block": {"qvel": float(rel[QPOS].max()),
                                        "qacc": float(rel[QVEL].max()),
                                        "act_dot": float(rel[ACT].max())},
        "dynamics_points": n,
        "grf_model_residual_N": float(np.abs(grf_mj - grf_ca).max()),
    }


def _mapped_grf(functions, X: np.ndarray) -> np.ndarray:
    """CasADi ground reaction forces at states X (n, 16): (n, 2 sites [foot, tip],
    2 [Fx, Fy]) in N.  The mapped 2 x 2 output comes back as 2 x 2n."""
    n = X.shape[0]
    g = np.asarray(functions.ground_reaction_forces.map(n)(X[:, QPOS].T, X[:, QVEL].T))
    return g.reshape(2, n, 2).transpose(1, 0, 2)


def integrate_model(solution: Solution, functions, dt: float = 1e-4,
                    t_end: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The optimizer's own physics: CasADi ``xdot`` integrated with classical RK4
    from x(0) on the replay's step grid, with the replay's per-step controls
    (:func:`crutchenv.replay.control_schedule`), over one cycle or until
    ``t_end`` (s).  Returns (t (S+1,), x (S+1, 16))."""
    sched = control_schedule(solution, dt)
    S = sched.n_steps if t_end is None else int(np.searchsorted(sched.t, t_end, "right"))
    S = max(1, min(S, sched.n_steps))
    x, u, h = ca.SX.sym("x", 16), ca.SX.sym("u", 6), ca.SX.sym("h")
    F = functions.xdot
    k1 = F(x, u)
    k2 = F(x + h / 2 * k1, u)
    k3 = F(x + h / 2 * k2, u)
    k4 = F(x + h * k3, u)
    step = ca.Function("rk4", [x, u, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    # mapaccum's build time grows faster than linearly with its length: integrate
    # in blocks of _BLOCK steps (a zero step at the end pads the last block)
    roll = step.mapaccum("rk4_roll", _BLOCK)
    pad = -S % _BLOCK
    ctrl = np.vstack([sched.ctrl[:S], np.zeros((pad, 6))]).T
    steps = np.concatenate([sched.steps[:S], np.zeros(pad)])[None, :]
    out, xk = [], solution.x[0]
    for b in range(0, S + pad, _BLOCK):
        block = np.asarray(roll(xk, ctrl[:, b:b + _BLOCK], steps[:, b:b + _BLOCK]))
        out.append(block.T)
        xk = block[:, -1]
    out = np.vstack(out)[:S]
    return sched.t[:S + 1], np.vstack([solution.x[0], out])


def _deviation(xr: np.ndarray, xs: np.ndarray) -> dict:
    """Per-coordinate RMS/max of xr - xs ((K, 16) each): mm and deg."""
    if xr.shape[0] == 0:
        empty = {c: None for c in COORD_NAMES}
        return {"rms": empty, "max": dict(empty), "rms_mm": None, "max_mm": None,
                "rms_deg": None, "max_deg": None}
    e = (xr[:, QPOS] - xs[:, QPOS]) * _SCALE_Q
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    mx = np.abs(e).max(axis=0)
    tr = [COORD_NAMES.index(c) for c in TRANSLATIONS]
    an = [COORD_NAMES.index(c) for c in ANGLE_COORDS]
    return {"rms": {c: _finite(v) for c, v in zip(COORD_NAMES, rms)},
            "max": {c: _finite(v) for c, v in zip(COORD_NAMES, mx)},
            "rms_mm": _finite(rms[tr].max()), "max_mm": _finite(mx[tr].max()),
            "rms_deg": _finite(rms[an].max()), "max_deg": _finite(mx[an].max())}


def _activation_deviation(ar: np.ndarray, as_: np.ndarray) -> dict:
    if ar.shape[0] == 0:
        return {"rms": None, "max": None, "max_per_actuator": {}}
    e = ar - as_
    return {"rms": _finite(np.sqrt(np.mean(e ** 2))), "max": _finite(np.abs(e).max()),
            "max_per_actuator": {n: _finite(v) for n, v in zip(CONTROL_NAMES,
                                                               np.abs(e).max(axis=0))}}


def _grf_deviation(rep: Replay, samples: np.ndarray, grf_ref: np.ndarray) -> dict:
    """Replay GRF at node samples vs reference (K, 2 sites, 2): |dF| in N."""
    out = {}
    for s, name in enumerate(("foot", "tip")):
        rf = (rep.grf_foot if s == 0 else rep.grf_tip)[samples]
        if rf.shape[0] == 0:
            out[f"grf_{name}_rms_N"] = out[f"grf_{name}_max_N"] = None
            continue
        err = np.linalg.norm(rf - grf_ref[:rf.shape[0], s], axis=1)
        out[f"grf_{name}_rms_N"] = _finite(np.sqrt(np.mean(err ** 2)))
        out[f"grf_{name}_max_N"] = _finite(err.max())
        out[f"grf_{name}_peak_solution_N"] = _finite(np.abs(grf_ref[:, s, 1]).max())
    return out


def solution_events(solution: Solution) -> dict[str, float]:
    """Contact events of the solution's phase sequence: {name: time in (0, T]}."""
    out = {}
    P = solution.n_phases
    starts = solution.t[solution.phase_start_nodes]
    for k in range(P):
        prev, cur = solution.phase_contacts[k - 1], solution.phase_contacts[k]
        te = starts[k] if k > 0 else solution.cycle_time
        for i, point in enumerate(("tip", "foot")):
            if prev[i] != cur[i]:
                out[_EVENTS[(point, prev[i], cur[i])]] = float(te)
    return out


def replay_events(rep: Replay, solution: Solution) -> dict[str, float]:
    """First event of each kind after t = 0 in the replay: heights crossing 0.

    A point is on the ground when its height is <= 0; at t = 0 the contacts
    are those of the solution's first phase.  Crossing times are interpolated
    linearly between samples (s).
    """
    out: dict[str, float] = {}
    for col, point in ((1, "tip"), (0, "foot")):
        y = rep.heights[:, col]
        on = y <= 0
        on[0] = solution.phase_contacts[0][0 if point == "tip" else 1]
        change = np.flatnonzero(on[1:] != on[:-1]) + 1
        for i in change:
            name = _EVENTS[(point, bool(on[i - 1]), bool(on[i]))]
            if name in out:
                continue
            y0, y1 = y[i - 1], y[i]
            w = 0.0 if y1 == y0 or i == 1 else y0 / (y0 - y1)
            out[name] = float(rep.t[i - 1] + min(max(w, 0.0), 1.0) * (rep.t[i] - rep.t[i - 1]))
    return out


def phase_timing(rep: Replay, solution: Solution) -> dict:
    """Solution vs replay contact events and crutch-stance fractions.

    The replay's crutch-stance fraction is its first crutch lift-off time over
    its first crutch strike after that (the replay's own cycle); None if the
    replay fell or ended before.
    """
    sol, rep_ev = solution_events(solution), replay_events(rep, solution)
    events = {name: {"solution_s": t, "replay_s": rep_ev.get(name),
                     "difference_s": None if name not in rep_ev else rep_ev[name] - t}
              for name, t in sol.items()}
    lift, strike = rep_ev.get("crutch_lift_off"), rep_ev.get("crutch_strike")
    frac = (lift / strike) if (lift is not None and strike is not None and strike > lift) \
        else None
    return {"events": events,
            "crutch_stance_fraction_solution": float(solution.crutch_stance_fraction),
            "crutch_stance_fraction_replay": frac,
            "cycle_time_solution_s": solution.cycle_time,
            "cycle_time_replay_s": strike if frac is not None else None}


def periodicity(solution: Solution) -> dict:
    """x(T) - x(0) of every state but root_x (SI units: m, rad, m/s, rad/s, -)."""
    diff = solution.x[-1] - solution.x[0]
    per = {n: float(v) for n, v in zip(STATE_NAMES[1:], diff[1:])}
    return {"periodicity_residual": float(np.abs(diff[1:]).max()),
            "periodicity_per_state": per}


def local_errors(solution: Solution, model, dt: float = 1e-4) -> dict:
    """One-interval errors: each interval replayed alone from its start node.

    Max over intervals of |x_end - x_k+1| per coordinate (mm, deg), velocities
    (mm/s, deg/s) and activations, the RMS over intervals and coordinates
    (mm, deg), and the interval where the largest position or angle error
    occurs.
    """
    xe = replay_intervals(solution, model, dt=dt)
    e = np.abs(xe - solution.x[1:])
    q = e[:, QPOS] * _SCALE_Q
    v = e[:, QVEL] * _SCALE_Q
    tr = [COORD_NAMES.index(c) for c in TRANSLATIONS]
    an = [COORD_NAMES.index(c) for c in ANGLE_COORDS]
    worst = int(np.argmax(np.maximum(q[:, tr].max(axis=1), q[:, an].max(axis=1))))
    return {"local_max_mm": float(q[:, tr].max()), "local_max_deg": float(q[:, an].max()),
            "local_rms_mm": float(np.sqrt(np.mean(q[:, tr] ** 2))),
            "local_rms_deg": float(np.sqrt(np.mean(q[:, an] ** 2))),
            "local_max_mm_s": float(v[:, tr].max()), "local_max_deg_s": float(v[:, an].max()),
            "local_max_activation": float(e[:, ACT].max()),
            "local_max_per_coordinate": {c: float(x) for c, x in zip(COORD_NAMES, q.max(0))},
            "local_worst_interval": worst,
            "local_worst_phase": solution.phase_names[int(solution.phase_of_time(
                solution.t[worst]))]}


def replay_report(solution: Solution, rep: Replay, grf_ref: np.ndarray) -> dict:
    """Deviation of a replay from the solution over its first cycle."""
    nodes, samples = rep.nodes_reached(0)
    xs, xr = solution.x[nodes], rep.x[samples]
    dev = _deviation(xr, xs)
    out = {"rms_mm": dev["rms_mm"], "rms_deg": dev["rms_deg"], "max_mm": dev["max_mm"],
           "max_deg": dev["max_deg"], "rms_per_coordinate": dev["rms"],
           "max_per_coordinate": dev["max"],
           "nodes_compared": int(nodes.size), "fell_in_first_cycle": bool(
               rep.fell and rep.fall_time <= solution.cycle_time),
           "activation": _activation_deviation(xr[:, ACT], xs[:, ACT])}
    out.update(_grf_deviation(rep, samples, grf_ref[nodes]))
    out.update(phase_timing(rep, solution))
    out.update({"time_to_fall_s": rep.fall_time, "fall_reason": rep.fall_reason,
                "cycles_replayed": rep.cycles, "cycles_completed": rep.cycles_done,
                "contact": rep.contact, "replay_wall_s": rep.wall_time,
                "model_differences": list(rep.model_differences)})
    return out


def _grf_reference(solution: Solution, functions) -> np.ndarray:
    """CasADi ground reaction forces at the nodes: (N, 2 sites [foot, tip], 2 [Fx, Fy])."""
    return _mapped_grf(functions, solution.x)


def _checks(report: dict, tol: dict) -> dict:
    """{name: {value, tolerance, passed}} of every criterion with a tolerance."""
    mi, loc = report["model_integration"] or {}, report["local"] or {}
    values = {
        "dynamics_residual": report["dynamics_residual"],
        "model_integration_mm": mi.get("difference_max_mm"),
        "model_integration_deg": mi.get("difference_max_deg"),
        "local_mm": loc.get("local_max_mm"), "local_deg": loc.get("local_max_deg"),
        "max_mm": report["max_mm"], "max_deg": report["max_deg"],
    }
    out = {}
    for name, value in values.items():
        limit = tol.get(name)
        if limit is None:
            continue
        out[name] = {"value": value, "tolerance": limit,
                     "passed": value is not None and value <= limit}
    if tol.get("converged"):
        out["converged"] = {"value": report["solution"]["success"], "tolerance": True,
                            "passed": bool(report["solution"]["success"])}
    return out


# ----------------------------------------------------------------------------- validate

def validate(solution: Solution, model=None, cycles: int = 5, dt: float = 1e-4,
             tolerances: dict | None = None, contact: str = "plugin",
             allow_mismatch: bool = False, fall: FallCriteria = FallCriteria(),
             local: bool = True, integrate: bool = True,
             closed_loop_cycles: int | None = None, gain_scale: float = 1.0,
             retime: bool = True, physics: dict | None = None) -> dict:
    """Validate ``solution`` against its MuJoCo replay; return the report dict.

    Args:
        solution: the gait cycle.
        model: the plugin-contact MuJoCo model (default: load_model with the
            solution's model options).  Its parameters must equal the
            solution's (SolutionError otherwise, unless ``allow_mismatch``).
        cycles: cycles replayed open loop for ``time_to_fall_s`` (deviations are
            over the first cycle).
        dt: largest integration step (s).
        tolerances: pass criteria overriding :data:`DEFAULT_TOLERANCES` (None
            values are not checked).
        contact: "plugin", or "native" to add (``report["native"]``) the same
            replay with MuJoCo's own contacts, side by side.
        local: compute the one-interval errors (``report["local"]``).
        integrate: integrate the CasADi model with RK4 too (``model_integration``).
        closed_loop_cycles: also walk the gait closed loop for that many
            cycles (:func:`closed_loop`); None (default): open loop only.
        gain_scale: the controller's feedback gain factor for the closed-loop
            walk (0 = feedforward only).
        retime: the controller's re-timing clock in the closed-loop walk
            (default on).
        physics: the environment's ``timestep``/``integrator`` for the
            closed-loop walk (default its own, 1 ms implicitfast;
            ``crutchenv.env.SECOND_ORDER_PHYSICS``: the BDF2 step).

    Returns:
        dict with the keys described in the module docstring, ``checks``,
        ``open_loop_passed``, ``closed_loop_passed`` and ``passed``;
        :func:`format_report` prints it.
    """
    if contact not in ("plugin", "native"):
        raise ValueError(f"contact must be 'plugin' or 'native', got {contact!r}")
    tol = _tolerances(tolerances, local, integrate)
    wall0 = time.perf_counter()
    model = model if model is not None else load_model(solution.body, second_order=False)
    rep = replay(solution, model, cycles=cycles, dt=dt, allow_mismatch=allow_mismatch,
                 fall=fall)
    functions = model_functions(model)
    report = {"solution": {"source": solution.source, "nodes": solution.n_nodes,
                           "method": solution.options.get("method", "trapezoidal"),
                           "success": bool(solution.success), "status": solution.status,
                           **{k: solution.options.get(k) for k in ("sci", "speed")},
                           "cycle_time_s": solution.cycle_time},
              "dt": dt, "integrator": "RK4", "cycles": cycles}
    report.update(dynamics_residual(solution, model, functions))
    grf_ref = _grf_reference(solution, functions)
    report.update(replay_report(solution, rep, grf_ref))
    report.update(periodicity(solution))
    report["model_integration"] = (_model_integration(solution, rep, functions, dt)
                                   if integrate else None)
    report["local"] = local_errors(solution, model, dt) if local else None
    if contact == "native":
        report["native"] = _native(solution, rep, grf_ref, cycles, dt, fall)
    report["sliding"] = solution_sliding(solution, model)
    report["tolerances"] = tol
    report["checks"] = _checks(report, tol)
    report["open_loop_passed"] = all(c["passed"] for c in report["checks"].values())
    report["closed_loop"] = None
    report["closed_loop_passed"] = None
    if closed_loop_cycles is not None:
        _add_closed_loop(report, closed_loop(solution, cycles=closed_loop_cycles,
                                             gain_scale=gain_scale, retime=retime,
                                             physics=physics))
    report["passed"] = bool(report["open_loop_passed"]
                            and report["closed_loop_passed"] is not False)
    report["verdict"] = verdict(report)
    report["advice"] = advice(report, solution.options)
    report["versions"] = validation_versions()
    report["wall_time_s"] = time.perf_counter() - wall0
    return report


def validation_versions() -> dict[str, str]:
    """What a report's figures depend on besides the gait: the installed
    packages (:func:`crutchenv.solution.package_versions`), Python, and the
    plugins' C sources (``plugins``, their hash: the physics of the replay and
    of the closed-loop walk).  A report whose ``versions`` differ was made by
    other software."""
    return dict(package_versions(), plugins=plugins.source_hash())


def _tolerances(tolerances: dict | None, local: bool, integrate: bool) -> dict:
    """:data:`DEFAULT_TOLERANCES` with the caller's overrides (unknown names are
    an error); the checks of a part not computed (``local``, ``integrate``
    False) are None, i.e. not checked."""
    tol = dict(DEFAULT_TOLERANCES)
    if tolerances:
        unknown = set(tolerances) - set(tol)
        if unknown:
            raise ValueError(f"unknown tolerances {sorted(unknown)}; known: {sorted(tol)}")
        tol.update(tolerances)
    if not local:
        tol["local_mm"] = tol["local_deg"] = None
    if not integrate:
        tol["model_integration_mm"] = tol["model_integration_deg"] = None
    return tol


def _add_closed_loop(report: dict, cl: dict) -> None:
    """File a :func:`closed_loop` result in the report, its headline figures
    also at the top level."""
    report["closed_loop"] = cl
    report["closed_loop_passed"] = cl["passed"]
    for key in ("closed_loop_cycles", "closed_loop_rms_mm", "closed_loop_max_mm",
                "closed_loop_rms_deg", "closed_loop_max_deg", "feedback_share"):
        report[key] = cl[key]


def _model_integration(solution, rep, functions, dt) -> dict:
    """CasADi RK4 integration vs the solution and vs the MuJoCo replay (first
    cycle, up to the replay's end)."""
    t_end = min(solution.cycle_time, rep.t[-1])
    t, xc = integrate_model(solution, functions, dt, t_end)
    nodes, samples = rep.nodes_reached(0)
    samples_c = samples[samples < xc.shape[0]]
    nodes_c = nodes[:samples_c.size]
    dev = _deviation(xc[samples_c], solution.x[nodes_c])
    k = min(xc.shape[0], rep.t.shape[0])
    diff = _deviation(xc[:k], rep.x[:k])
    return {"rms_mm": dev["rms_mm"], "rms_deg": dev["rms_deg"], "max_mm": dev["max_mm"],
            "max_deg": dev["max_deg"], "difference_max_mm": diff["max_mm"],
            "difference_max_deg": diff["max_deg"], "samples_compared": int(k)}


def _native(solution, rep_plugin, grf_ref, cycles, dt, fall) -> dict:
    """The replay with MuJoCo's native contacts, and its difference from the
    plugin replay over the first cycle."""
    native_model = load_model(solution.body, contact="native")
    rep = replay(solution, native_model, cycles=cycles, dt=dt, contact="native", fall=fall)
    out = replay_report(solution, rep, grf_ref)
    n1, s1 = rep.nodes_reached(0)
    n2, s2 = rep_plugin.nodes_reached(0)
    k = min(n1.size, n2.size)
    d = _deviation(rep.x[s1[:k]], rep_plugin.x[s2[:k]])
    out["vs_plugin_max_mm"], out["vs_plugin_max_deg"] = d["max_mm"], d["max_deg"]
    return out


# ----------------------------------------------------------------------------- printing

OPEN_LOOP_CHECKS = "open-loop consistency (dynamics residual, per-interval error)"


def verdict(report: dict) -> str:
    """One line saying which check a validated gait passed: the open-loop
    consistency checks, the closed-loop walk, both or neither, e.g. ``PASSED:
    open-loop consistency (...); closed loop: walks 5 of 5 cycles`` or
    ``FAILED: closed loop: FALLS at cycle 1.36 of 5; open-loop consistency
    (...) passed``.  A gait that falls never reads PASSED without the fall on
    the same line."""
    open_ok = report.get("open_loop_passed", report.get("passed"))
    cl = report.get("closed_loop")
    closed = closed_loop_verdict(cl)
    if cl is None:
        if open_ok:
            return f"PASSED: {OPEN_LOOP_CHECKS}; {closed}"
        failed = [n for n, c in report.get("checks", {}).items() if not c["passed"]]
        return f"FAILED: {OPEN_LOOP_CHECKS} ({', '.join(failed)} failed); {closed}"
    if open_ok and cl["passed"]:
        return f"PASSED: {OPEN_LOOP_CHECKS}; {closed}"
    if open_ok:
        return f"FAILED: {closed}; {OPEN_LOOP_CHECKS} passed"
    failed = [n for n, c in report.get("checks", {}).items() if not c["passed"]]
    if cl["passed"]:
        return f"FAILED: {OPEN_LOOP_CHECKS} ({', '.join(failed)} failed); {closed} (passed)"
    return f"FAILED: {OPEN_LOOP_CHECKS} ({', '.join(failed)} failed); {closed}"


def advice(report: dict, options: dict) -> list[str]:
    """What to try where a check failed, one sentence each (empty when none
    applies): a finer mesh where the per-interval error is above tolerance, a
    controller without (or with) re-timing, a brisk cadence or a finer mesh
    where the controller (at gain scale 1) could not walk the gait.  The second
    quotes the measured map of optimized gaits (:mod:`crutchenv.walking_map`,
    the README's "Gaits beyond the shipped ones"); `options` are the
    solution's solve options."""
    out = []
    nodes = int(options.get("nodes") or report["solution"]["nodes"] - 1)   # mesh intervals
    failed = {n for n, c in report.get("checks", {}).items() if not c["passed"]}
    if failed & {"local_mm", "local_deg"}:
        out.append(f"The {nodes}-node mesh does not resolve the motion within the per-interval "
                   f"tolerance: re-solve the case with --nodes {2 * nodes} (--refine measures "
                   f"the error against the mesh).")
    cl = report.get("closed_loop")
    if cl is not None and not cl["passed"] and cl["gain_scale"] == 1:
        out.append(_walking_advice(cl.get("retime", True), options, nodes))
    return out


def _walking_advice(retime: bool, options: dict, nodes: int) -> str:
    """What walked in the measured map of optimized gaits
    (:mod:`crutchenv.walking_map`) where the controller did not walk this one."""
    from crutchenv import walking_map
    m = walking_map.summary(walking_map.load())
    n = m["cycles"]

    def of(k: int, total: int) -> str:
        return f"{'each' if k == total else k} of the {total}"

    head = (f"The controller did not walk this gait. In the README's map of {m['gaits']} "
            f"optimized gaits (\"Gaits beyond the shipped ones\"), ")
    if not retime:
        return head + (f"{of(m['fell_without_walk_with'], m['fell_without_retime'])} that fell "
                       f"without re-timing walked {n} of {n} cycles with it (drop --no-retime).")
    tries = [f"{of(m['fell_walk_without_retime'], m['fell'])} that fell walked {n} of {n} cycles "
             f"without re-timing (--no-retime; {m['fell_without_walk_with']} of the other "
             f"{m['gaits'] - m['fell']} fell without it)"]
    if options.get("sci") != "high":
        if not options.get("max_cycle_time"):
            walked, total = m["low_brisk"]
            tries.append(f"{of(walked, total)} low-SCI gaits solved with a brisk cadence "
                         f"(--max-cycle-time 1.2 --min-clearance 0.02) walked {n} of {n}")
        if nodes < 200:
            walked, total = m["low_200 nodes"]
            tries.append(f"{of(walked, total)} low-SCI gaits solved on a 200-node mesh "
                         f"(--nodes 200) walked {n} of {n}")
    return head + "; ".join(tries) + "."


def _fmt(v, spec="{:.3g}") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return spec.format(v)


def format_report(report: dict) -> str:
    """A printable table of a :func:`validate` report."""
    cols = [("plugin replay", report)]
    if report.get("model_integration"):
        cols.append(("CasADi RK4", report["model_integration"]))
    if report.get("native"):
        cols.append(("native replay", report["native"]))
    sections = (_header_lines(report), _comparison_lines(report, cols),
                _event_lines(report, cols), _note_lines(report), _check_lines(report))
    lines = [line for section in sections for line in section]
    lines += _closed_loop_lines(report.get("closed_loop"))
    lines += [f"advice: {line}" for line in report.get("advice", [])]
    lines.append(verdict(report))
    return "\n".join(lines)


def _header_lines(report: dict) -> list[str]:
    """The solution, the replay's settings and the model residuals."""
    sol = report["solution"]
    blocks = report["dynamics_residual_per_block"]
    return [f"validation of {sol.get('source') or 'solution'}: {sol['nodes']} nodes, "
            f"{sol['method']}, sci={sol.get('sci')}, speed={sol.get('speed')} m/s, "
            f"cycle {sol['cycle_time_s']:.3f} s, solver {sol['status']}",
            f"replay: MuJoCo RK4, dt <= {report['dt']:g} s, {report['cycles']} cycle(s)", "",
            f"dynamics residual (CasADi xdot vs MuJoCo, relative)  "
            f"{report['dynamics_residual']:.2e}  (qvel {blocks['qvel']:.1e}, qacc "
            f"{blocks['qacc']:.1e}, act_dot {blocks['act_dot']:.1e}; GRF "
            f"{report['grf_model_residual_N']:.1e} N)",
            f"periodicity residual of the solution (SI)            "
            f"{report['periodicity_residual']:.2e}", ""]


_WIDTH = 16      # characters of a column of the comparison table


def _comparison_lines(report: dict, cols: list) -> list[str]:
    """The first cycle's deviations from the solution, a column per replay."""
    lines = [f"{'first cycle vs solution':<34}" + "".join(f"{n:>{_WIDTH}}" for n, _ in cols)]

    def row(label, get):
        vals = []
        for _, c in cols:
            try:
                v = get(c)
            except (KeyError, TypeError):
                v = None
            vals.append(v if isinstance(v, str) else _fmt(v))
        lines.append(f"  {label:<32}" + "".join(f"{v:>{_WIDTH}}" for v in vals))

    for key, label in (("rms_mm", "RMS root_x/root_z (mm)"), ("max_mm", "max root_x/root_z (mm)"),
                       ("rms_deg", "RMS angles (deg)"), ("max_deg", "max angles (deg)")):
        row(label, lambda c, key=key: c[key])
    for coord in COORD_NAMES:
        unit = "mm" if coord in TRANSLATIONS else "deg"
        row(f"max {coord} ({unit})", lambda c, coord=coord: c["max_per_coordinate"][coord])
    row("activation max |da|", lambda c: c["activation"]["max"])
    for site in ("foot", "tip"):
        row(f"GRF {site} RMS / max (N)", lambda c, s=site: f"{_fmt(c[f'grf_{s}_rms_N'])} / "
                                                          f"{_fmt(c[f'grf_{s}_max_N'])}")
    row("crutch-stance fraction", lambda c: c["crutch_stance_fraction_replay"])
    row("time to fall (s)", lambda c: c["time_to_fall_s"] if c["time_to_fall_s"] is not None
        else f"none in {c['cycles_replayed']}")
    lines.append(f"  {'crutch-stance fraction, solution':<32}"
                 f"{_fmt(report['crutch_stance_fraction_solution']):>{_WIDTH}}")
    lines.append("")
    return lines


def _event_lines(report: dict, cols: list) -> list[str]:
    """The contact events' times in the solution and in each replay that has them."""
    rep_cols = [(n, c) for n, c in cols if "events" in c]
    lines = [f"{'contact event':<22}{'solution (s)':>14}" + "".join(
        f"{n + ' (s)':>18}" for n, _ in rep_cols)]
    for name, ev in report["events"].items():
        lines.append(f"  {name:<20}{ev['solution_s']:>14.3f}" + "".join(
            f"{_fmt(c['events'][name]['replay_s'], '{:.3f}'):>18}" for _, c in rep_cols))
    return lines


def _note_lines(report: dict) -> list[str]:
    """The replays against each other, the one-interval errors and the warnings."""
    lines = []
    if report.get("model_integration"):
        mi = report["model_integration"]
        lines.append("")
        lines.append(f"MuJoCo replay vs CasADi RK4 (same steps and controls): max "
                     f"{_fmt(mi['difference_max_mm'], '{:.2e}')} mm, "
                     f"{_fmt(mi['difference_max_deg'], '{:.2e}')} deg")
    if report.get("native"):
        nv = report["native"]
        lines.append(f"native vs plugin replay (first cycle): max {_fmt(nv['vs_plugin_max_mm'])} "
                     f"mm, {_fmt(nv['vs_plugin_max_deg'])} deg")
    if report.get("local"):
        lo = report["local"]
        lines.append(f"one-interval error (each interval from its node): max "
                     f"{lo['local_max_mm']:.3g} mm, {lo['local_max_deg']:.3g} deg, "
                     f"{lo['local_max_mm_s']:.3g} mm/s, {lo['local_max_deg_s']:.3g} deg/s, "
                     f"activation {lo['local_max_activation']:.3g} (worst: interval "
                     f"{lo['local_worst_interval']}, {lo['local_worst_phase']})")
    for site in report.get("sliding", {}).get("skating", []):
        slide = report["sliding"]["loaded_slide_m"][site]
        lines.append(f"WARNING: the {site} slides {100 * slide:.1f} cm per cycle while loaded "
                     f"(> {100 * SKATING_M:.0f} cm): the gait skates on the friction law's "
                     f"regularization (solve with planted contacts, --max-slide)")
    if report.get("model_differences"):
        lines.append(f"WARNING: replayed on a different model: "
                     f"{'; '.join(report['model_differences'][:5])}")
    return lines


def _check_lines(report: dict) -> list[str]:
    """The pass criteria: value, tolerance, ok or FAIL."""
    lines = ["", "checks:"]
    for name, c in report["checks"].items():
        lines.append(f"  {name:<24}{_fmt(c['value'], '{:.3g}'):>12}  <= "
                     f"{c['tolerance']!s:<10} {'ok' if c['passed'] else 'FAIL'}")
    return lines


def _closed_loop_lines(cl: dict | None) -> list[str]:
    """The closed-loop walk's figures (none without one)."""
    if cl is None:
        return []
    return ["",
            f"closed loop ({cl['closed_loop_cycles_asked']} cycles under the "
            f"tracking controller, gain scale {cl['gain_scale']:g}, "
            f"{'' if cl.get('retime', True) or not cl['gain_scale'] else 're-timing off, '}"
            f"{_physics_label(cl['physics'])}):",
            f"  cycles walked                   {cl['closed_loop_cycles']:.2f}"
            f" of {cl['closed_loop_cycles_asked']}",
            f"  RMS / max root_x, root_z (mm)   {_fmt(cl['closed_loop_rms_mm'])} / "
            f"{_fmt(cl['closed_loop_max_mm'])}  (root_x vs the stride-shifted "
            f"reference)",
            f"  RMS / max angles (deg)          {_fmt(cl['closed_loop_rms_deg'])} / "
            f"{_fmt(cl['closed_loop_max_deg'])}",
            f"  feedback share (RMS fb / ff)    {_fmt(cl['feedback_share'])}",
            f"  saturated by feedback           "
            f"{100 * cl['closed_loop_saturated_fraction']:.1f}% of excitation samples"]


def _physics_label(physics: dict) -> str:
    ts, integ = physics.get("timestep"), physics.get("integrator")
    ts = f"{1000 * ts:g} ms" if isinstance(ts, (int, float)) else str(ts)
    return f"{ts} {integ}" 


# ----------------------------------------------------------------------------- refine

def _slope(nodes, errors) -> float | None:
    """Observed order of convergence: -d log(error) / d log(nodes), least squares
    over the finite positive errors; None with fewer than 2."""
    pts = [(n, e) for n, e in zip(nodes, errors) if e is not None and e > 0 and math.isfinite(e)]
    if len(pts) < 2:
        return None
    ln, le = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(-np.polyfit(ln, le, 1)[0])


def refine(solution: Solution, nodes=(50, 100, 200),
           methods=("trapezoidal", "hermite-simpson"), dt: float = 1e-4,
           optimizer=None, printer: Callable[[str], None] | None = print) -> dict:
    """Re-solve the case on several meshes and report how the replay error falls.

    Each (nodes, method) is solved warm-started from ``solution`` with
    ``optimize.solve.Optimizer``, replayed for one cycle (deviations up to a
    fall, as in :func:`validate`), and its one-interval errors measured.
    ``order`` gives per method and metric the observed order of convergence
    (minus the log-log slope of the error against the node count; the
    one-cycle drift only over replays that did not fall in the cycle).
    The longest-interval bound (``max_step``) is lifted for these solves: it
    binds on coarse meshes and would make each mesh solve a different problem.
    Returns {"rows": [...], "order": {...}}.

    Cost: each re-solve takes seconds to a minute (measured warm from the
    100-node low-SCI gait on a loaded 2-core machine: 3-10 s at 50-100
    nodes, ~7 s trapezoidal and ~50 s Hermite-Simpson at 200, ~45 s
    trapezoidal at 400), hence the modest default list.
    """
    from .solve import Optimizer, SolveOptions
    optimizer = optimizer or Optimizer(print_every=0, printer=lambda s: None)
    base = SolveOptions.from_dict(solution.options).replace(max_step=None)
    rows = []
    for method in methods:
        for n in nodes:
            t0 = time.perf_counter()
            sol = optimizer.solve(base.replace(nodes=int(n), method=method), guess=solution)
            solve_s = time.perf_counter() - t0
            row = {"nodes": int(n), "method": method, "success": bool(sol.success),
                   "status": sol.status, "iterations": sol.iterations, "solve_s": solve_s,
                   "objective": sol.objective, "cycle_time_s": sol.cycle_time,
                   "crutch_stance_fraction": sol.crutch_stance_fraction}
            model = load_model(sol.body, second_order=False)
            rep = replay(sol, model, cycles=1, dt=dt)
            nodes_ok, samples = rep.nodes_reached(0)
            dev = _deviation(rep.x[samples], sol.x[nodes_ok])
            row.update({"max_mm": dev["max_mm"], "max_deg": dev["max_deg"],
                        "rms_mm": dev["rms_mm"], "rms_deg": dev["rms_deg"],
                        "fell": bool(rep.fell), "time_to_fall_s": rep.fall_time})
            loc = local_errors(sol, model, dt)
            row.update({k: loc[k] for k in ("local_max_mm", "local_max_deg",
                                            "local_max_mm_s", "local_max_activation")})
            rows.append(row)
            if printer:
                printer(f"  {method:<16} {n:>4} nodes: {sol.status}, {solve_s:.1f} s; "
                        f"one cycle max {_fmt(row['max_mm'])} mm {_fmt(row['max_deg'])} deg"
                        f"{' (falls)' if row['fell'] else ''}; one interval "
                        f"{row['local_max_mm']:.3g} mm {row['local_max_deg']:.3g} deg")
    order = {}
    for method in methods:
        rs = [r for r in rows if r["method"] == method and r["success"]]
        stay = [r for r in rs if not r["fell"]]
        order[method] = {
            "max_mm": _slope([r["nodes"] for r in stay], [r["max_mm"] for r in stay]),
            "max_deg": _slope([r["nodes"] for r in stay], [r["max_deg"] for r in stay]),
            "local_max_mm": _slope([r["nodes"] for r in rs], [r["local_max_mm"] for r in rs]),
            "local_max_deg": _slope([r["nodes"] for r in rs], [r["local_max_deg"] for r in rs]),
        }
    return {"rows": rows, "order": order}


def format_refine(result: dict) -> str:
    """A printable table of a :func:`refine` result."""
    head = (f"{'method':<16}{'nodes':>6}{'status':>8}{'solve s':>9}{'cycle mm':>10}"
            f"{'cycle deg':>10}{'falls':>7}{'intv mm':>9}{'intv deg':>9}{'intv act':>9}")
    lines = ["mesh refinement (one-cycle open-loop replay and one-interval errors)", head]
    for r in result["rows"]:
        lines.append(f"{r['method']:<16}{r['nodes']:>6}{'ok' if r['success'] else 'FAIL':>8}"
                     f"{r['solve_s']:>9.1f}{_fmt(r['max_mm']):>10}{_fmt(r['max_deg']):>10}"
                     f"{_fmt(r['fell']):>7}{r['local_max_mm']:>9.3g}{r['local_max_deg']:>9.3g}"
                     f"{r['local_max_activation']:>9.3g}")
    lines.append("observed order of convergence (-slope of log error vs log nodes):")
    for method, o in result["order"].items():
        lines.append(f"  {method:<16} one cycle: {_fmt(o['max_mm'])} (mm), "
                     f"{_fmt(o['max_deg'])} (deg); one interval: {_fmt(o['local_max_mm'])} "
                     f"(mm), {_fmt(o['local_max_deg'])} (deg)")
    return "\n".join(lines)
