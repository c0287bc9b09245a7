"""The standard perturbation battery: closed-loop trials of a gait, run and scored.

Many independent closed-loop rollouts of a reference gait under the
stabilizing controller (:mod:`crutchenv.controller`) in ``CrutchGait-v0``, each
one cycle of unperturbed walking (``SETTLE_CYCLES``), the perturbation, then
``BATTERY_CYCLES`` more, scored survived or not:

- pushes on the trunk, forward and backward, of ``BATTERY_IMPULSES`` N s over
  ``PUSH_DURATION`` s, starting at the middle of each gait phase;
- steps up and down of ``BATTERY_STEPS`` m, half a stride ahead of the tips;
- hip weakness ``BATTERY_HIP_STRENGTHS`` (full-strength low-SCI gaits only);
- and the unperturbed baseline.

This layer sits *above* the environment (it builds environments); the
perturbations themselves (pushes, ground profiles, wrappers) live below it in
:mod:`crutchenv.perturb`, which the environment imports.  ``crutchgait
perturb`` is the command line over :func:`run_battery`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .env import CrutchGaitEnv
from .executor import map_tasks
from .perturb import Push, ground_step
from .state import set_state

BATTERY_IMPULSES = (5.0, 10.0, 20.0, 40.0, 80.0)   # N s, on the trunk, over PUSH_DURATION
BATTERY_STEPS = (0.02, -0.02, 0.05, -0.05)         # m, step up (+) / down (-)
BATTERY_HIP_STRENGTHS = (0.75, 0.5, 0.25)          # weakness levels (low SCI only)
PUSH_DURATION = 0.1                                # s
SETTLE_CYCLES = 1          # unperturbed cycles before the perturbation
BATTERY_CYCLES = 5         # cycles walked after the cycle of the perturbation


@dataclass(frozen=True)
class Trial:
    """One rollout of the battery.

    ``kind`` is ``"baseline"`` (unperturbed), ``"push"`` (``impulse`` N s along
    +x, negative backward, on the trunk over :data:`PUSH_DURATION` s, starting
    at gait ``phase`` 0..1 of cycle ``SETTLE_CYCLES``), ``"step"`` (the ground
    steps by ``step_height`` m, + up, half a stride ahead of the crutch tips'
    position at the strike that starts cycle ``SETTLE_CYCLES``) or
    ``"weakness"`` (the hip muscles at ``hip_strength`` of their force, for the
    whole run; the controller is designed for the full-strength body).
    ``phase_name`` names the gait phase of a push.
    """

    name: str
    kind: str
    impulse: float = 0.0
    phase: float | None = None
    phase_name: str | None = None
    step_height: float = 0.0
    hip_strength: float | None = None

    @property
    def direction(self) -> str | None:
        """``"forward"`` or ``"backward"`` for a push, else None."""
        if self.kind != "push":
            return None
        return "forward" if self.impulse > 0 else "backward"


def phase_midpoints(solution) -> list[tuple[str, float]]:
    """(phase name, gait phase 0..1 of its middle) for every phase of a gait."""
    bounds = solution.t[solution.phase_start_nodes]
    T = float(solution.cycle_time)
    return [(str(name), float(0.5 * (bounds[k] + bounds[k + 1]) / T))
            for k, name in enumerate(solution.phase_names)]


def _is_full_strength_low(solution) -> bool:
    body = solution.body
    return body.sci == "low" and all(s == 1.0 for s in body.strengths.values())


def battery_trials(solution, impulses=BATTERY_IMPULSES, step_heights=BATTERY_STEPS,
                   hip_strengths=BATTERY_HIP_STRENGTHS, quick: bool = False) -> list[Trial]:
    """The standard battery for a gait: the baseline; forward and backward
    pushes of each impulse (N s) at the middle of each gait phase; each ground
    step (m); each hip-strength level if the gait is a full-strength low-SCI one.
    ``quick``: three trials only (baseline, 10 N s forward and 80 N s backward
    in mid crutch stance), for tests and smoke runs."""
    mids = phase_midpoints(solution)
    out = [Trial("baseline", "baseline")]
    if quick:
        name, ph = mids[1] if len(mids) > 1 else mids[0]
        return out + [Trial(f"push +10 N s @ {name}", "push", 10.0, ph, name),
                      Trial(f"push -80 N s @ {name}", "push", -80.0, ph, name)]
    for name, ph in mids:
        for sign in (1.0, -1.0):
            for j in impulses:
                out.append(Trial(f"push {sign * j:+g} N s @ {name}", "push", sign * float(j),
                                 ph, name))
    for h in step_heights:
        out.append(Trial(f"step {'up' if h > 0 else 'down'} {abs(h) * 100:g} cm", "step",
                         step_height=float(h)))
    if _is_full_strength_low(solution):
        for s in hip_strengths:
            out.append(Trial(f"hip strength {s:g}", "weakness", hip_strength=float(s)))
    return out


def _tip_x_at_start(solution) -> float:
    """The crutch tips' x (m) at the gait's first node (its crutch strike)."""
    import mujoco
    from . import model as _model
    m = _model.load_model(solution.body)
    d = mujoco.MjData(m)
    set_state(d, solution.x[0])
    mujoco.mj_forward(m, d)
    return float(d.site("crutch_tip").xpos[0])


def _perturbed(solution, trial: Trial, settle: int):
    """The body (a ground step, or weaker hips) and the pushes of ``trial``,
    falling in cycle ``settle``: a push at the trial's phase; a step edge half
    a stride past where the crutch tip lands in that cycle."""
    body = solution.body
    if trial.kind == "push":
        return body, [Push(impulse=(trial.impulse, 0.0), phase=trial.phase, cycle=settle,
                           duration=PUSH_DURATION)]
    if trial.kind == "step":
        edge = _tip_x_at_start(solution) + (settle + 0.5) * float(solution.stride_length)
        return body.replace(ground=ground_step(edge, trial.step_height)), []
    if trial.kind == "weakness":
        return body.replace(hip_strength=trial.hip_strength), []
    if trial.kind != "baseline":
        raise ValueError(f"unknown trial kind {trial.kind!r}")
    return body, []


def run_trial(solution, trial: Trial, controller, physics: dict | None = None,
              cycles: int = BATTERY_CYCLES, settle: int = SETTLE_CYCLES) -> dict:
    """One closed-loop rollout; a JSON-able result.

    The episode starts exactly at the gait's crutch strike (no reset noise) and
    runs ``settle + 1 + cycles`` reference cycles (the perturbation falls in
    cycle ``settle``) unless the environment terminates (a fall).  ``survived``
    is True if it did not terminate and still walks: the hip advanced at least
    half a stride over the last cycle.  ``physics``: ``timestep``/``integrator``
    arguments of the environment (default: its own, 1 ms BDF2,
    :data:`crutchenv.env.DEFAULT_PHYSICS`).
    """
    import time as _time

    t0 = _time.perf_counter()
    physics = dict(physics or {})
    T, stride = float(solution.cycle_time), float(solution.stride_length)
    body, pushes = _perturbed(solution, trial, settle)
    env = CrutchGaitEnv(body, reference=solution, reset_noise_scale=0.0, pushes=pushes,
                        **physics)
    controller.reset()
    env.reset(seed=0)
    total = settle + 1 + cycles
    n_steps = int(math.ceil(total * T / env.dt - 1e-9))
    x_cycle_start, last_progress, x_now = 0.0, None, 0.0
    steps_per_cycle = T / env.dt
    terminated, finite = False, True
    info: dict = {}
    for i in range(n_steps):
        _, _, terminated, _, info = env.step(controller.act(env))
        x_now = info["x_position"]
        if (i + 1) >= (total - 1) * steps_per_cycle and last_progress is None:
            x_cycle_start, last_progress = x_now, 0.0
        if terminated:
            finite = bool(info.get("finite", True))
            break
    if last_progress is not None:
        last_progress = x_now - x_cycle_start
    walking = (not terminated and last_progress is not None
               and last_progress >= 0.5 * stride)
    env.close()
    return {
        "name": trial.name, "kind": trial.kind, "direction": trial.direction,
        "impulse_Ns": trial.impulse if trial.kind == "push" else None,
        "phase": trial.phase, "phase_name": trial.phase_name,
        "step_height_m": trial.step_height if trial.kind == "step" else None,
        "hip_strength": trial.hip_strength,
        "survived": bool(walking), "fell": bool(terminated), "finite": finite,
        "end_time_s": float(env.gait_time),
        "cycles_walked": float(env.gait_time / T),
        "distance_m": float(x_now),
        "last_cycle_progress_m": None if last_progress is None else float(last_progress),
        "wall_s": _time.perf_counter() - t0,
    }


def largest_push_survived(results: list[dict]) -> dict:
    """{(direction, phase_name): impulse (N s)}: the largest impulse of that
    direction and phase such that it and every smaller one in the battery were
    survived (0 if the smallest was not)."""
    out: dict = {}
    groups: dict = {}
    for r in results:
        if r["kind"] == "push":
            groups.setdefault((r["direction"], r["phase_name"]), []).append(r)
    for key, rs in groups.items():
        best = 0.0
        for r in sorted(rs, key=lambda r: abs(r["impulse_Ns"])):
            if not r["survived"]:
                break
            best = abs(r["impulse_Ns"])
        out[key] = best
    return out


_WORKER: dict = {}


def _init_worker(solutions: dict, controllers: dict, physics: dict, cycles: int) -> None:
    """Give a worker process the solutions and their controllers (once)."""
    _WORKER.update(solutions=solutions, controllers=controllers, physics=physics,
                   cycles=cycles)


def _run_one(task):
    """Run trial ``task = (label, index, trial)`` in a worker; (label, index, result)."""
    label, index, trial = task
    result = run_trial(_WORKER["solutions"][label], trial, _WORKER["controllers"][label],
                       _WORKER["physics"], cycles=_WORKER["cycles"])
    return label, index, result


def run_battery(solutions: dict, trials: dict, controllers: dict, physics: dict,
                cycles: int, workers: int, progress=None) -> dict:
    """Run every trial of every solution; {label: [result, ...]} in trial order.

    ``solutions``, ``trials`` (lists of Trial) and ``controllers`` are keyed by
    label; ``workers`` > 1 uses a process pool of the shared executor
    (:func:`crutchenv.executor.map_tasks`: spawned workers, each given the
    solutions and controllers once; a script that calls this must guard its
    top level with ``if __name__ == "__main__":``); ``progress(done, total,
    label, result)`` is called after each trial."""
    tasks = [(label, i, trial) for label in solutions for i, trial in enumerate(trials[label])]
    results = {label: [None] * len(trials[label]) for label in solutions}
    done = 0

    def record(label, i, result):
        nonlocal done
        results[label][i] = result
        done += 1
        if progress is not None:
            progress(done, len(tasks), label, result)

    map_tasks(_run_one, tasks, workers=max(1, workers), on_result=lambda _, r: record(*r),
              initializer=_init_worker, initargs=(solutions, controllers, physics, cycles))
    return results


# ----------------------------------------------------------------------------- tables


def per_phase(results: list[dict]) -> dict:
    """{phase name: {"trials", "survived", "largest_forward_Ns",
    "largest_backward_Ns"}} over the push trials, phases in gait order."""
    largest = largest_push_survived(results)
    out: dict = {}
    for r in results:
        if r["kind"] != "push":
            continue
        row = out.setdefault(r["phase_name"], {"trials": 0, "survived": 0})
        row["trials"] += 1
        row["survived"] += bool(r["survived"])
    for name, row in out.items():
        row["largest_forward_Ns"] = largest.get(("forward", name), 0.0)
        row["largest_backward_Ns"] = largest.get(("backward", name), 0.0)
    return out


def summarize(results: list[dict]) -> dict:
    """Counts, the largest pushes survived, survival per phase and the
    step/weakness outcomes."""
    largest = largest_push_survived(results)
    return {
        "per_phase": per_phase(results),
        "trials": len(results),
        "survived": sum(r["survived"] for r in results),
        "baseline_survived": next((r["survived"] for r in results if r["kind"] == "baseline"),
                                  None),
        "largest_push_survived_Ns": {f"{d} @ {p}": v for (d, p), v in sorted(largest.items())},
        "steps": {r["name"]: r["survived"] for r in results if r["kind"] == "step"},
        "weakness": {r["name"]: r["survived"] for r in results if r["kind"] == "weakness"},
    }
