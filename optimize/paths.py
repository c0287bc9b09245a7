"""Default solution paths: how a case is reached without user help.

Both reference cases are shipped as converged gaits (``crutchenv/data/low.npz``,
``high.npz``: the best of a multistart each, with their primal-dual points).
Everything else is reached by *continuation*: a chain of warm-started solves,
each changing one thing a little from a converged neighbour
(:class:`Continuation`: secant predictor, adaptive steps, a step shrunk on
failure or on a jump of J to a costlier branch):

1. start from the shipped reference nearest in hip strength (low SCI for a
   strength >= 0.5, else high SCI), then in speed (``low`` at the reference
   speed or ``low_fast`` at 1.0 m/s), then in contact bounds, then in cadence
   and clearance bounds (``low_brisk``), then in mesh (without any shipped gait
   of the requested phase sequence, a cold solve of that case at the reference
   speed), and re-solve it with the requested body, mesh, method, cost and
   bounds;
2. walk the hip strength to the requested one (``STRENGTH_STEPS``), at the
   reference speed;
3. walk the speed to the requested one (``SPEED_STEPS``);
4. if a partial strength's path stopped, start again from the best shipped
   gait of the other case and walk the strength the other way (e.g. strength
   0.25 with a 1.2 s cycle bound: the high-SCI gait's re-solve under that
   bound is infeasible, while ``low_brisk`` walks down to 0.25).

Work is capped in IPOPT iterations per step (``STEP_MAX_ITER``), never in wall
time, so a path gives the same gait on a busy machine.  The path taken is in
``solution.diagnostics["path"]``, every shrunk or flagged step in
``diagnostics["path_events"]``.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from crutchenv.body import Body
from crutchenv.references import NAMES, SETTINGS, reference_path
from crutchenv.solution import Solution

from .solve import Optimizer, SolveOptions, Start

# Continuation steps (see Continuation): the first step, the largest, the smallest.
SPEED_STEPS = (0.05, 0.1, 0.05 / 8)          # m/s
STRENGTH_STEPS = (0.1, 0.25, 1 / 160)        # hip-strength fraction
STEP_MAX_ITER = 500     # IPOPT iterations allowed per step (work is capped in iterations)
EASY_ITERATIONS = 40    # a step that took at most this many grows the next one ...
GROW = 1.5              # ... by this factor
JUMP_REL = 0.03         # J may differ from the secant prediction by this fraction of J ...
FIRST_JUMP_REL = 0.25   # ... or, with no secant yet (first step), from the last J by this

# Speeds (m/s) the speed map walked from the shipped gaits (100 nodes, trapezoidal,
# effort cost, 75 kg, 1.80 m, 1.42 m crutches, the default planted contacts; low
# SCI down to the mapped window's 0.1 m/s); see the README table.
KNOWN_RANGES = {"low": (0.1, 1.22), "high": (0.22, 0.59)}


class OutsideRangeError(ValueError):
    """A reference case was asked for at a speed where no gait is known."""


def check_range(options: SolveOptions) -> None:
    """Refuse low SCI (full strength) or high SCI outside its known speed range.

    Partial strengths, other bodies and other contact bounds are not checked
    (their range is not mapped).  Raises OutsideRangeError with the range and the
    reason.
    """
    strength = target_strength(options)
    default_body = options.body.replace(sci="low", hip_strength=None) == Body()
    default_contacts = (options.max_slide, options.max_slip) == (SolveOptions.max_slide, None)
    if strength not in (0.0, 1.0) or not default_body or not default_contacts:
        return
    lo, hi = KNOWN_RANGES["low" if strength == 1.0 else "high"]
    if not lo - 1e-9 <= options.speed <= hi + 1e-9:
        raise OutsideRangeError(range_note(options, strength) + " Pass check_range=False "
                                "(CLI: --outside-range) to try anyway.")


def target_strength(options: SolveOptions) -> float | None:
    """The single hip strength of a case (None if it differs per muscle)."""
    if options.body.sci == "high":
        return 0.0
    s = options.body.hip_strength
    if s is None:
        return 1.0
    arr = np.atleast_1d(np.asarray(s, dtype=float))
    return float(arr[0]) if np.all(arr == arr[0]) else None


def with_strength(options: SolveOptions, strength: float | None) -> SolveOptions:
    """`options` with one hip strength for all muscles (0 is high SCI, 1 low SCI);
    None keeps the options' own strengths."""
    if strength is None:
        return options
    if strength == 0.0:
        return options.replace(sci="high", hip_strength=None)
    return options.replace(sci="low", hip_strength=None if strength == 1.0 else strength)


class Continuation:
    """Follow a branch of optima while one parameter changes (a path).

    Each step is a *predictor* and a *corrector*: the predictor extrapolates the
    primal-dual point along the secant through the last two converged points (the
    first step starts from the last point itself), the corrector is a warm-started
    IPOPT solve capped at ``STEP_MAX_ITER`` iterations.  A step that converged in
    at most ``EASY_ITERATIONS`` lets the next one grow by ``GROW``; a step that
    fails, or whose J departs from the secant's prediction by more than the step
    explains (``JUMP_REL`` of J plus half the predicted change; ``FIRST_JUMP_REL``
    of J on a first step), is retried at half the size: a jump in J is where a
    continuation lands on another branch.  At the smallest step a jump is
    accepted and logged (the branch may fold there); a failure ends the walk.
    ``log`` has a line per step, ``events`` a record per shrunk or flagged step.
    """

    def __init__(self, optimizer: Optimizer, printer):
        self.optimizer = optimizer
        self.printer = printer
        self.log: list[str] = []
        self.events: list[dict] = []

    def say(self, msg: str) -> None:
        self.log.append(msg)
        self.printer(msg)

    def step(self, options: SolveOptions, guess: Solution, label: str,
             start: Start | None = None) -> Solution:
        """One corrector solve of `options` from `guess` (or the predicted `start`)."""
        limited = options.replace(max_iter=min(options.max_iter, STEP_MAX_ITER))
        trial = self.optimizer.solve(limited, guess=guess, start=start)
        trial.options = options.to_dict()   # the limit does not change the problem
        self.say(f"path: {label}: {trial.status} ({trial.iterations} it, J "
                 f"{trial.objective:.4f}, {trial.solve_time:.1f} s)")
        return trial

    def walk(self, solution: Solution, make: Callable[[float], SolveOptions],
             start: float, target: float, label: str,
             steps: tuple[float, float, float],
             visit: Callable[[float, Solution], None] | None = None) -> Solution:
        """Continue `solution` (at parameter `start`) to `target`.

        `make(value)` gives the options at a parameter value; `steps` is (first,
        largest, smallest) step size; `visit(value, solution)` is called at every
        converged point.  Returns the solution at `target`, or the failed trial
        where the walk could not go on.
        """
        first, largest, smallest = steps
        points = [(start, solution)]

        def accept(value, trial):
            points.append((value, trial))
            if visit is not None:
                visit(value, trial)

        size = min(first, abs(target - start))
        while not math.isclose(points[-1][0], target, abs_tol=1e-12):
            current = points[-1][0]
            value = current + math.copysign(min(size, abs(target - current)), target - current)
            options = make(value)
            trial = self.step(options, points[-1][1], f"{label} {value:.4f}",
                              start=self._predict(points, value))
            why = (f"failed ({trial.status})" if not trial.success
                   else self._jump(points, value, trial.objective, label))
            if why is None:
                accept(value, trial)
                if trial.iterations <= EASY_ITERATIONS:
                    size = min(size * GROW, largest)
                continue
            if size / 2 >= smallest - 1e-12:
                self._event(label, value, why, "shrunk")
                size /= 2
                continue
            if not trial.success:
                self._event(label, value, why, "stopped at the smallest step")
                return trial
            self._event(label, value, why, "accepted at the smallest step: the branch "
                        "may fold or end here; J is an upper bound past this point")
            accept(value, trial)
        return points[-1][1]

    def _event(self, label: str, value: float, why: str, action: str) -> None:
        self.events.append({"parameter": label, "value": round(value, 6), "why": why,
                            "action": action})
        self.say(f"path: {label} {value:.4f}: {why}; step {action}")

    @staticmethod
    def _predict(points, value: float) -> Start | None:
        """Secant extrapolation of the last two converged primal-dual points (a
        walk changes one parameter, never the mesh: the next problem has the
        layout the last point was solved on; Optimizer.solve checks the size)."""
        if len(points) < 2:
            return None
        (s0, a), (s1, b) = points[-2], points[-1]
        keys = ("nlp_w", "nlp_lam_x", "nlp_lam_g")
        layouts = [p.diagnostics.get("nlp_layout") for p in (a, b)]
        if not all(k in p.extra for p in (a, b) for k in keys) or layouts[0] != layouts[1]:
            return None
        r = (value - s1) / (s1 - s0)
        w, lx, lg = (b.extra[k] + r * (b.extra[k] - a.extra[k]) for k in keys)
        return Start(w, lx, lg, "secant predictor")

    @staticmethod
    def _prediction(points, value: float) -> tuple[float, float]:
        """J expected at `value` (secant through the last two points) and the
        difference the step explains."""
        s1, J1 = points[-1][0], points[-1][1].objective
        if len(points) < 2:
            return J1, FIRST_JUMP_REL * abs(J1)
        s0, J0 = points[-2][0], points[-2][1].objective
        change = (J1 - J0) / (s1 - s0) * (value - s1)
        return J1 + change, JUMP_REL * abs(J1) + 0.5 * abs(change)

    def _jump(self, points, value: float, J: float, label: str) -> str | None:
        """Why J looks like a jump to a costlier branch (None if it does not).
        A J well below the prediction (a cheaper branch) is accepted and logged."""
        predicted, allowed = self._prediction(points, value)
        if predicted - J > allowed:
            self._event(label, value, f"J {J:.4f} below the {predicted:.4f} predicted",
                        "accepted: a cheaper branch")
        if J - predicted <= allowed:
            return None
        return (f"J {J:.4f} above the {predicted:.4f} predicted (more than the step "
                f"explains, {allowed:.4f})")


def _reference(name: str) -> Solution | None:
    path = reference_path(name)
    return Solution.load(path) if path.exists() else None


def solve_default(options: SolveOptions, optimizer: Optimizer | None = None,
                  printer: Callable[[str], None] | None = None,
                  references: tuple[str, ...] = NAMES,
                  check: bool = True, start: Solution | None = None) -> Solution:
    """Solve `options` along the default path; returns the final Solution.

    `references` names the shipped reference gaits the path may start from
    (``crutchenv.references.NAMES``; among them the nearest in strength):
    ``("low",)`` makes every strength
    walk down from the low-SCI gait (the continuation 1 -> 0).  With `check`, a reference case outside its known
    speed range is refused at once (:func:`check_range`) instead of failing
    after minutes of solves.  `start` replaces the shipped reference by another
    converged solution of the same phase sequence (e.g. one solved just before).
    ``solution.solve_time`` is the time of the whole path.

    ``solution.success`` is False if a step could not be completed;
    ``diagnostics["path"]`` lists the steps and, on failure,
    ``diagnostics["range_note"]`` says where the model is known to admit gaits.
    """
    if check:
        check_range(options)
    t_start = time.perf_counter()
    optimizer = optimizer or Optimizer()
    path = Continuation(optimizer, printer or optimizer.printer)
    strength = target_strength(options)
    solution, solved, name = _start(options, strength, references, start, optimizer, path)
    solution = _follow(options, strength, solution, solved, path)
    other = _fallback(options, strength, references, name) if not solution.success else None
    if other is not None:
        why = f"the path from {name} stopped ({solution.status})"
        path.events.append({"parameter": "start", "value": name, "why": why,
                            "action": f"restarted from {other}"})
        path.say(f"path: {why}; start again from the shipped reference {other} "
                 f"({_reference(other).options['speed']} m/s)")
        solution = _follow(options, strength, _reference(other), False, path)
    solution.diagnostics["path"] = path.log
    solution.diagnostics["path_events"] = path.events
    solution.diagnostics["last_step_time"] = solution.solve_time
    solution.solve_time = time.perf_counter() - t_start
    if not solution.success:
        solution.diagnostics["range_note"] = range_note(options, strength)
    return solution


def _follow(options: SolveOptions, strength: float | None, solution: Solution,
            solved: bool, path: Continuation) -> Solution:
    """From a start `solution` to `options`: re-solve it with the requested
    settings, walk the hip strength, then the speed, then a final re-solve
    (steps 1-3 of the module docstring); the failed trial where a step fails.
    `solved`: the start was solved for this path (a cold solve), not read from
    a file, which is always re-solved at least once."""
    start_strength = target_strength(SolveOptions.from_dict(solution.options))
    base = with_strength(options.replace(speed=solution.options["speed"]), start_strength)
    steps_before = len(path.log)
    if solution.success and solution.options != base.to_dict():
        solution = path.step(base, solution, "re-solve with the requested settings")
    if solution.success and None not in (strength, start_strength) and strength != start_strength:
        v = solution.options["speed"]
        solution = path.walk(solution, lambda s: with_strength(options.replace(speed=v), s),
                             start_strength, strength, "hip strength", STRENGTH_STEPS)
    if solution.success:
        solution = path.walk(solution, lambda v: options.replace(speed=v),
                             solution.options["speed"], options.speed, "speed", SPEED_STEPS)
    unsolved = not solved and len(path.log) == steps_before   # a file, nothing solved yet
    if solution.success and (solution.options != options.to_dict() or unsolved):
        # (a shipped reference asked for as it is is re-solved, not just returned)
        solution = path.step(options, solution, "re-solve" if unsolved else "final")
    return solution


def _distance(name: str, nearest: str, options: SolveOptions) -> tuple:
    """Sort key of the shipped references for a start: the nearest case first,
    then the nearest in speed, then the one with the requested contact bounds,
    then the one with the requested cadence and clearance bounds, then the one
    on the requested mesh (a re-solve of it starts at its optimum)."""
    ref = SolveOptions.from_dict(SETTINGS[name], strict=True)
    case = "high" if ref.body.sci == "high" else "low"
    return (case != nearest, round(abs(ref.speed - options.speed), 6),
            (ref.max_slip, ref.max_slide) != (options.max_slip, options.max_slide),
            (ref.max_cycle_time, ref.min_clearance)
            != (options.max_cycle_time, options.min_clearance),
            ref.nodes != options.nodes)


def _nearest_case(strength: float | None) -> str:
    return "high" if strength is not None and strength < 0.5 else "low"


def _case(name: str) -> str:
    return "high" if SETTINGS[name].get("sci") == "high" else "low"


def _candidates(options: SolveOptions, strength: float | None, references) -> list[str]:
    """The allowed shipped references of the requested phase sequence, best
    start first (:func:`_distance`)."""
    nearest = _nearest_case(strength)
    return [name for name in sorted(references, key=lambda n: _distance(n, nearest, options))
            if (ref := _reference(name)) is not None
            and ref.options.get("phases") == options.phases]


def _start(options: SolveOptions, strength: float | None, references, start,
           optimizer: Optimizer, path: Continuation) -> tuple[Solution, bool, str | None]:
    """The first solution of a path: `start`; else the allowed shipped reference
    nearest in strength; else a cold solve of the nearest reference case.  Also
    whether it was solved here (the cold solve) and the reference's name."""
    if start is not None:
        path.say(f"path: start from the given solution ({start.options['speed']} m/s)")
        return start, False, None
    candidates = _candidates(options, strength, references)
    if candidates:
        name = candidates[0]
        first = _reference(name)
        path.say(f"path: start from the shipped reference {name} "
                 f"({first.options['speed']} m/s)")
        return first, False, name
    nearest = _nearest_case(strength)
    ref = SolveOptions.from_dict(SETTINGS[nearest], strict=True)
    cold = with_strength(options.replace(speed=ref.speed), 0.0 if nearest == "high" else 1.0)
    path.say(f"path: cold solve of {nearest} SCI at {ref.speed} m/s from the key-pose guess")
    solution = optimizer.solve(cold)
    path.say(f"path: cold solve: {solution.status} ({solution.iterations} it, "
             f"{solution.solve_time:.1f} s)")
    return solution, True, None


def _fallback(options: SolveOptions, strength: float | None, references,
              first: str | None) -> str | None:
    """Where the path to a partial hip strength (0 < s < 1) starts again when it
    stopped: the best shipped reference of the other case than `first` (such a
    strength is reached from either end, and where a bound keeps the one case's
    gaits from the requested settings the other's may reach them), or None (a
    reference case, per-muscle strengths, a given or cold start, or no
    reference of the other case allowed)."""
    if first is None or strength is None or not 0.0 < strength < 1.0:
        return None
    others = [n for n in _candidates(options, strength, references)
              if _case(n) != _case(first)]
    return others[0] if others else None


def range_note(options: SolveOptions, strength: float | None) -> str:
    """Where the model is known to admit gaits, for failure messages: the mapped
    range of a reference case (full or no hip strength), else that the case's
    range is not mapped; either way whether the request's bounds or body are the
    map's (the map used the default body and bounds)."""
    mapped = {key: f"{lo}-{hi} m/s" for key, (lo, hi) in KNOWN_RANGES.items()}
    if strength not in (0.0, 1.0):
        which = "these hip strengths" if strength is None else f"hip strength {strength:g}"
        note = (f"the speed range of {which} is not mapped (the speed map walked low SCI at "
                f"{mapped['low']} and high SCI at {mapped['high']}; `python -m "
                f"optimize.speed_range --hip-strength S` maps one).")
    else:
        key = "low" if strength == 1.0 else "high"
        lo, hi = KNOWN_RANGES[key]
        where = "inside" if lo <= options.speed <= hi else "outside"
        why = ("beyond it the continuation from the shipped gait stops locally infeasible"
               if key == "low" else
               "without hip muscles the shoulders are the only active actuators and their "
               "torque capacity binds: the flexors are at full activation at every mapped "
               "speed, J doubles from 0.5 to 0.6 m/s and the planted branch folds at 0.60 m/s "
               "(a multistart at 0.6 m/s found no gait; skating gaits, --max-slide none, "
               "reach 0.66 m/s)")
        note = (f"speed {options.speed} m/s is {where} the range the speed map walked for "
                f"{'low SCI' if key == 'low' else 'high SCI'} ({lo}-{hi} m/s); {why}.")
    differs = [name for name, value, default in (
        ("body", options.body.replace(sci="low", hip_strength=None), Body()),
        ("contact bounds", (options.max_slide, options.max_slip),
         (SolveOptions.max_slide, None)),
        ("cycle bound", options.max_cycle_time, None),
        ("clearance", options.min_clearance, None),
        ("activation ceiling", options.activation_ceiling, None)) if value != default]
    if differs:
        note += (f" The map used the default body and bounds; this request's "
                 f"{', '.join(differs)} differ, which may change it.")
    return note + " See the README's table 'Reference cases and the feasible speed range'."
