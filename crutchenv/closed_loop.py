r"""Closed-loop validation: walk a gait under its tracking controller in MuJoCo.

The open-loop replay (:mod:`crutchenv.replay`, ``crutchgait validate``) checks
that MuJoCo and the optimizer run one model and that the mesh resolves the
motion, but an optimized swing-through gait is strongly open-loop unstable, so
the replay drifts and falls within a cycle or two whatever its accuracy.
:func:`closed_loop` answers the other question -- *can the predicted gait be
walked?* -- by walking it in ``CrutchGait-v0`` (the default physics, 1 ms BDF2,
unless ``physics`` says otherwise) under the periodic LQR of
:class:`crutchenv.controller.GaitController` for ``cycles`` cycles from its
crutch strike (no reset noise) and comparing the walk with the gait's periodic
reference:

- ``closed_loop_cycles``: gait cycles walked before a fall (the
  environment's termination: trunk angle or hip height out of range, or a
  diverged state), or ``cycles`` when it walked them all;
- ``closed_loop_rms_mm`` / ``closed_loop_max_mm``: RMS / largest deviation of
  root_x and root_z (mm) from the reference at the environment's gait time,
  root_x against the stride-shifted reference (``root_x(t) - (root_x_ref(t mod
  T) + floor(t / T) * stride)``; positive = ahead), sampled after every 10 ms
  control step up to the end or the fall;
- ``closed_loop_rms_deg`` / ``closed_loop_max_deg``: the same for the trunk,
  hip and shoulder angles (deg);
- ``closed_loop_orbit_max_deg`` / ``closed_loop_orbit_max_mm``: the largest
  deviation of the angles (deg) and of root_z (mm) from the reference at the
  *controller's* clock, the environment's re-timed by the controller
  (``closed_loop_clock_offset_s``: its final, smallest and largest correction,
  s; negative = the body behind its clock): how closely the walk follows the
  gait's orbit, whatever its phase lag against the clock (the re-timing lets a
  walker that fell behind stay behind, by up to its limit);
- ``feedback_share``: RMS of the feedback part of the excitations (what the
  controller sent minus its feedforward part, the nominal excitations plus the
  LQR's ``k_ff``) over the RMS of the feedforward part, over all six
  excitations and steps: 0 when the gait walks on its own excitations, large
  when the controller has to correct a lot;
- ``passed``: it walked all ``cycles`` cycles without falling and still walks
  at the end (the hip advanced at least half a stride over the last cycle);
  ``reason`` says why not.

``gain_scale`` multiplies the feedback gains (0 = feedforward only, no
re-timing: the gait's own excitations, i.e. open loop in the environment's
physics; it falls, and ``passed`` is False with the reason).  ``retime=False``
walks it under the controller without its re-timing clock (the reference at the
environment's clock), which walks some gaits the default does not and fails
others (README "Controller", "Gaits beyond the shipped ones").

Units: m and mm, s, rad and deg as named; excitations 0..1.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .solution import Solution
from .state import QPOS

__all__ = ["closed_loop", "closed_loop_verdict", "DEFAULT_CYCLES"]

DEFAULT_CYCLES = 5
_TRANSLATIONS = (0, 1)     # root_x, root_z
_ANGLES = (2, 3, 4)        # trunk, hip, shoulder


def _controller_for(solution: Solution, dt: float, gain_scale: float, retime: bool,
                    controller, cache_dir):
    from .controller import GaitController
    if controller is None:
        return GaitController(solution, dt=dt, gain_scale=gain_scale, retime=retime,
                              cache_dir=cache_dir)
    if abs(controller.gains.dt - dt) > 1e-12:
        raise ValueError(f"the controller's period {controller.gains.dt} s differs from the "
                         f"environment's control step {dt} s")
    return controller


def closed_loop(solution, cycles: int = DEFAULT_CYCLES, gain_scale: float = 1.0,
                physics: dict | None = None, controller=None,
                cache_dir=None, retime: bool = True) -> dict:
    """Walk ``solution`` for ``cycles`` cycles under its tracking controller.

    Args:
        solution: the gait (a :class:`~crutchenv.solution.Solution` or a path).
        cycles: gait cycles to walk (>= 1).
        gain_scale: factor on the controller's feedback gains (>= 0; 0 =
            feedforward only).  Ignored if ``controller`` is given.
        physics: ``timestep``/``integrator`` arguments of the environment
            (default: the environment's, 1 ms BDF2, ``DEFAULT_PHYSICS``).
        controller: a ready :class:`~crutchenv.controller.GaitController` for
            this gait at the environment's 10 ms control period (default: one
            designed for the gait's own body).
        cache_dir: folder of the controller's on-disk gains cache, or None.
        retime: the controller's re-timing clock (default on; off, the
            reference is indexed by the environment's clock: README
            "Controller" has what each walks).  Ignored if ``controller`` is
            given.

    Returns:
        A JSON-able dict: the keys of the module docstring, plus
        ``closed_loop_cycles_asked``, ``gain_scale``, ``retime``, ``fell``,
        ``closed_loop_fall_time_s`` (gait time of the fall, s, or None),
        ``closed_loop_per_cycle`` (largest mm / deg deviation in each cycle
        walked), ``closed_loop_max_per_coordinate`` (mm for root_x, root_z;
        deg for the angles), ``last_cycle_progress_m``, ``closed_loop_saturated_fraction``
        (share of excitation samples at 0 or 1 where the feedforward part is
        not: the controller out of authority), ``physics``,
        ``controller`` (gain time s, linear one-cycle growth open / closed
        loop) and ``wall_s``.

    Raises:
        ValueError: cycles < 1, gain_scale < 0, or a controller whose period
            differs from the environment's control step.
    """
    from .env import CrutchGaitEnv

    if not isinstance(solution, Solution):
        solution = Solution.load(solution)
    if int(cycles) != cycles or cycles < 1:
        raise ValueError(f"cycles must be a whole number >= 1, got {cycles!r}")
    cycles = int(cycles)
    t_start = time.perf_counter()
    env = CrutchGaitEnv(solution.body, reference=solution, reset_noise_scale=0.0,
                        **dict(physics or {}))
    ctrl = _controller_for(solution, env.dt, gain_scale, retime, controller, cache_dir)
    T = float(solution.cycle_time)
    walk = _walk(env, ctrl, cycles, T)
    env.close()
    result = _summary(walk, cycles, T, float(solution.stride_length), env.dt, ctrl)
    g = ctrl.gains
    result.update({
        "physics": {"timestep": float(env.model.opt.timestep),
                    "integrator": _integrator_name(env.model)},
        "controller": {"compute_s": float(g.compute_time),
                       "open_loop_rho": float(g.open_loop_rho),
                       "closed_loop_rho": float(g.closed_loop_rho), "knots": len(g.t)},
        "wall_s": time.perf_counter() - t_start,
    })
    return result


@dataclass
class _Walk:
    """What a walk recorded after each control step (rows: the steps taken)."""

    dev: np.ndarray        # (n, 5) qpos minus the reference at the environment's gait time
    orbit: np.ndarray      # (n, 4) root_z and the angles minus the reference at the controller's
    offsets: np.ndarray    # (n,) the controller's clock correction (s)
    ff: np.ndarray         # (n, 6) feedforward part of the excitations
    fb: np.ndarray         # (n, 6) feedback part (sent minus feedforward)
    sat: np.ndarray        # (n, 6) at a bound where the feedforward part is not
    terminated: bool       # the environment ended the walk (a fall)
    info: dict             # the last step's info
    end_time: float        # the environment's gait time at the end (s)
    x_last_cycle_start: float | None    # root_x where the last cycle began (m)


def _walk(env, ctrl, cycles: int, T: float) -> _Walk:
    """Step ``env`` under ``ctrl`` from a noiseless reset for ``cycles`` cycles
    of ``T`` s, or until it terminates."""
    n_steps = int(math.ceil(cycles * T / env.dt - 1e-9))
    steps_per_cycle = T / env.dt
    ctrl.reset()
    env.reset(seed=0)
    dev, orbit, offsets = np.zeros((n_steps, 5)), np.zeros((n_steps, 4)), np.zeros(n_steps)
    ff, fb = np.zeros((n_steps, 6)), np.zeros((n_steps, 6))
    sat = np.zeros((n_steps, 6), dtype=bool)
    terminated, info, done = False, {}, 0
    x_last_cycle_start = None
    for i in range(n_steps):
        u = ctrl.act(env)
        u_ff = ctrl.last_feedforward
        ff[i], fb[i] = u_ff, u - u_ff
        sat[i] = ((u <= 0.0) | (u >= 1.0)) & (u != u_ff)
        _, _, terminated, _, info = env.step(u)
        done = i + 1
        dev[i] = env.data.qpos - env.reference_state(env.gait_time)[QPOS]
        offsets[i] = ctrl.clock_offset
        orbit[i] = (env.data.qpos - env.reference_state(env.gait_time + offsets[i])[QPOS])[1:]
        if x_last_cycle_start is None and done >= (cycles - 1) * steps_per_cycle:
            x_last_cycle_start = info["x_position"]
        if terminated:
            break
    return _Walk(dev[:done], orbit[:done], offsets[:done], ff[:done], fb[:done], sat[:done],
                 bool(terminated), info, float(env.gait_time), x_last_cycle_start)


def _summary(walk: _Walk, cycles: int, T: float, stride: float, dt: float,
             ctrl) -> dict:
    """The result's figures and verdict (the keys of the module docstring)."""
    mm = np.abs(walk.dev[:, _TRANSLATIONS]) * 1000.0
    deg = np.degrees(np.abs(walk.dev[:, _ANGLES]))
    fell = walk.terminated
    walked = min(float(cycles), walk.end_time / T) if fell else float(cycles)
    progress = (None if walk.x_last_cycle_start is None or fell
                else float(walk.info["x_position"] - walk.x_last_cycle_start))
    stalled = not fell and (progress is None or progress < 0.5 * stride)
    rms_ff = float(np.sqrt(np.mean(walk.ff ** 2)))
    return {
        "closed_loop_cycles": walked,
        "closed_loop_cycles_asked": cycles,
        "closed_loop_rms_mm": float(np.sqrt(np.mean(mm ** 2))),
        "closed_loop_max_mm": float(mm.max()),
        "closed_loop_rms_deg": float(np.sqrt(np.mean(deg ** 2))),
        "closed_loop_max_deg": float(deg.max()),
        "closed_loop_max_per_coordinate": {
            name: float(v) for name, v in zip(
                ("root_x_mm", "root_z_mm", "trunk_deg", "hip_deg", "shoulder_deg"),
                np.concatenate([mm.max(axis=0), deg.max(axis=0)]))},
        "closed_loop_orbit_max_mm": float(np.abs(walk.orbit[:, 0]).max() * 1000.0),
        "closed_loop_orbit_max_deg": float(np.degrees(np.abs(walk.orbit[:, 1:]).max())),
        "closed_loop_clock_offset_s": {"final": float(walk.offsets[-1]),
                                       "min": float(walk.offsets.min()),
                                       "max": float(walk.offsets.max())},
        "feedback_share": (float(np.sqrt(np.mean(walk.fb ** 2))) / rms_ff if rms_ff > 0
                           else None),
        "closed_loop_saturated_fraction": float(walk.sat.mean()),
        "closed_loop_per_cycle": _per_cycle(mm, deg, dt, T, walked),
        "fell": fell,
        "closed_loop_fall_time_s": walk.end_time if fell else None,
        "last_cycle_progress_m": progress,
        "passed": not fell and not stalled,
        "reason": _reason(walk, cycles, walked, progress, stalled, stride, ctrl),
        "gain_scale": float(ctrl.gain_scale),
        "retime": bool(ctrl.retime),
    }


def _per_cycle(mm: np.ndarray, deg: np.ndarray, dt: float, T: float,
               walked: float) -> list[dict]:
    """The largest deviation (mm, deg) in each cycle walked, from samples every ``dt`` s."""
    per_cycle = []
    cycle_of = (np.arange(len(mm)) + 1) * dt / T
    for c in range(int(math.ceil(walked - 1e-9))):
        sel = (cycle_of > c) & (cycle_of <= c + 1 + 1e-9)
        if sel.any():
            per_cycle.append({"cycle": c + 1, "max_mm": float(mm[sel].max()),
                              "max_deg": float(deg[sel].max())})
    return per_cycle


def _reason(walk: _Walk, cycles: int, walked: float, progress: float | None,
            stalled: bool, stride: float, ctrl) -> str:
    """The verdict's phrase: walks, FALLS (diverged or not) or stalls, and the
    gain scale and re-timing where they are not the controller's defaults."""
    gain_scale = ctrl.gain_scale
    if walk.terminated:
        finite = bool(walk.info.get("finite", True))
        reason = (f"FALLS at cycle {walked:.2f} of {cycles}"
                  + ("" if finite else " (the simulation diverged)"))
    elif stalled:
        reason = (f"stalls: the hip advanced {progress or 0.0:.3f} m over the last cycle, "
                  f"less than half the stride {stride:.3f} m")
    else:
        reason = f"walks {cycles} of {cycles} cycles"
    if gain_scale == 0:
        reason += " (gain scale 0: feedforward only)"
    elif gain_scale != 1:
        reason += f" (gain scale {gain_scale:g})"
    if gain_scale > 0 and not ctrl.retime:
        reason += " (re-timing off)"
    return reason


def _integrator_name(m) -> str:
    import mujoco

    from .bdf2 import SECOND_ORDER, has_step
    if has_step(m):
        return SECOND_ORDER
    return {int(mujoco.mjtIntegrator.mjINT_EULER): "Euler", int(mujoco.mjtIntegrator.mjINT_RK4):
            "RK4", int(mujoco.mjtIntegrator.mjINT_IMPLICIT): "implicit",
            int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST): "implicitfast"}.get(
                int(m.opt.integrator), str(int(m.opt.integrator)))


def closed_loop_verdict(result: dict | None) -> str:
    """One phrase for a :func:`closed_loop` result: ``closed loop: walks 5 of 5
    cycles`` / ``closed loop: FALLS at cycle 1.36 of 5`` / ``closed loop: not
    checked``."""
    if result is None:
        return "closed loop: not checked (--closed-loop)"
    return f"closed loop: {result['reason']}"
