"""Default solution paths: how a case is reached without user help (MODEL.md sec. 9).

Both reference cases converge cold from the key-pose guess at the default
0.6 m/s (about 20 s each at 100 nodes), and
their converged gaits are shipped (``crutchenv/data/low.npz``, ``high.npz``).
Everything else is reached by *continuation*: a chain of warm-started solves,
each changing one thing a little from a converged neighbour:

1. start from the shipped reference nearest in hip strength (``low`` for a
   strength >= 0.5, else ``high``; ``low_noslip`` if a ``max_slip`` is asked
   for; without one, a cold solve of that case at 0.6 m/s) and re-solve it with
   the requested body, mesh, method and cost;
2. walk the hip strength to the requested one along ``STRENGTH_LADDER``
   (down from ``low``, up from ``high``), at the reference speed;
3. walk the speed to the requested one in steps of at most ``SPEED_STEP``.

A step that fails is retried with half the step, up to ``MAX_HALVINGS`` times.
The path taken is recorded in ``solution.diagnostics["path"]``.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from crutchenv.references import NAMES, SETTINGS, reference_path
from crutchenv.solution import Solution

from .solve import Optimizer, SolveOptions

SPEED_STEP = 0.05       # m/s
STRENGTH_LADDER = (1.0, 0.75, 0.5, 0.35, 0.25, 0.15, 0.1, 0.06, 0.03, 0.01, 0.0)
MAX_HALVINGS = 2
STEP_MAX_ITER = 1500    # IPOPT iterations allowed per continuation step
STEP_MAX_WALL_TIME = 120.0  # s per continuation step (a stalled step is halved instead)

# Speeds (m/s) at which the default path converged (100 nodes, trapezoidal,
# effort cost, 75 kg, 1.80 m, 1.42 m crutches); see the README table.
KNOWN_RANGES = {"low": (0.3, 1.08), "high": (0.25, 0.66)}


class OutsideRangeError(ValueError):
    """A reference case was asked for at a speed where no gait is known."""


def check_range(options: SolveOptions) -> None:
    """Refuse low SCI (full strength) or high SCI outside its known speed range.

    Partial strengths and other bodies are not checked (their range is not
    mapped).  Raises OutsideRangeError with the range and the reason.
    """
    strength = target_strength(options)
    default_body = (options.mass, options.height, options.crutch_length) == (75.0, 1.8, None)
    if strength not in (0.0, 1.0) or not default_body:
        return
    lo, hi = KNOWN_RANGES["low" if strength == 1.0 else "high"]
    if not lo - 1e-9 <= options.speed <= hi + 1e-9:
        raise OutsideRangeError(range_note(options, strength) + " Pass check_range=False "
                                "(CLI: --outside-range) to try anyway.")


def target_strength(options: SolveOptions) -> float | None:
    """The single hip strength of a case (None if it differs per muscle)."""
    if options.sci == "high":
        return 0.0
    s = options.hip_strength
    if s is None:
        return 1.0
    arr = np.atleast_1d(np.asarray(s, dtype=float))
    return float(arr[0]) if np.all(arr == arr[0]) else None


def _with_strength(options: SolveOptions, strength: float | None) -> SolveOptions:
    """`options` with one hip strength for all muscles (0 is high SCI, 1 low SCI);
    None keeps the options' own strengths."""
    if strength is None:
        return options
    if strength == 0.0:
        return options.replace(sci="high", hip_strength=None)
    return options.replace(sci="low", hip_strength=None if strength == 1.0 else strength)


class Continuation:
    """A chain of warm-started solves (a path): the optimizer and the log of its steps."""

    def __init__(self, optimizer: Optimizer, printer):
        self.optimizer = optimizer
        self.printer = printer
        self.log: list[str] = []

    def say(self, msg: str) -> None:
        self.log.append(msg)
        self.printer(msg)

    def step(self, options: SolveOptions, guess: Solution, label: str) -> Solution:
        limited = options.replace(max_iter=min(options.max_iter, STEP_MAX_ITER),
                                  max_wall_time=options.max_wall_time or STEP_MAX_WALL_TIME)
        trial = self.optimizer.solve(limited, guess=guess)
        trial.options = options.to_dict()   # the limits do not change the problem
        self.say(f"path: {label}: {trial.status} ({trial.iterations} it, "
                 f"{trial.solve_time:.1f} s)")
        return trial

    def walk(self, solution: Solution, make: Callable[[float], SolveOptions],
             values: list[float], label: str) -> Solution:
        """Continue through `values` (each a step), halving a failed step."""
        current = values[0]
        for target in values[1:]:
            while not math.isclose(current, target, abs_tol=1e-12):
                size, done = target - current, False
                for _ in range(MAX_HALVINGS + 1):
                    trial = self.step(make(current + size), solution,
                                      f"{label} {current + size:.3f}")
                    if trial.success:
                        solution, current, done = trial, current + size, True
                        break
                    size /= 2
                if not done:
                    return trial
        return solution


def _speeds(start: float, stop: float) -> list[float]:
    n = max(1, math.ceil(abs(stop - start) / SPEED_STEP - 1e-9))
    return list(np.linspace(start, stop, n + 1))


def _ladder(start: float, stop: float) -> list[float]:
    """Strengths from start to stop along the ladder (either direction)."""
    lo, hi = min(start, stop), max(start, stop)
    rungs = [s for s in STRENGTH_LADDER if lo < s < hi]
    seq = sorted(rungs, reverse=start > stop)
    return [start, *seq, stop]


def _reference(name: str) -> Solution | None:
    path = reference_path(name)
    return Solution.load(path) if path.exists() else None


def solve_default(options: SolveOptions, optimizer: Optimizer | None = None,
                  printer: Callable[[str], None] | None = None,
                  references: tuple[str, ...] = NAMES,
                  check: bool = True, start: Solution | None = None) -> Solution:
    """Solve `options` along the default path; returns the final Solution.

    `references` names the shipped reference gaits the path may start from
    (``crutchenv.references.NAMES``; among them the nearest in strength, then
    the one with the requested ``max_slip``): ``("low",)`` makes every strength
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
    solution = _start(options, strength, references, start, optimizer, path)
    start_strength = target_strength(SolveOptions.from_dict(solution.options))
    base = _with_strength(options.replace(speed=solution.options["speed"]), start_strength)
    if solution.success and solution.options != base.to_dict():
        solution = path.step(base, solution, "re-solve with the requested settings")
    if solution.success and None not in (strength, start_strength) and strength != start_strength:
        v = solution.options["speed"]
        solution = path.walk(solution, lambda s: _with_strength(options.replace(speed=v), s),
                             _ladder(start_strength, strength), "hip strength")
    if solution.success:
        solution = path.walk(solution, lambda v: options.replace(speed=v),
                             _speeds(solution.options["speed"], options.speed), "speed")
    unsolved = len(path.log) == 1      # only the start line: a file, nothing solved yet
    if solution.success and (solution.options != options.to_dict() or unsolved):
        # (a shipped reference asked for as it is is re-solved, not just returned)
        solution = path.step(options, solution, "re-solve" if unsolved else "final")
    solution.diagnostics["path"] = path.log
    solution.diagnostics["last_step_time"] = solution.solve_time
    solution.solve_time = time.perf_counter() - t_start
    if not solution.success:
        solution.diagnostics["range_note"] = range_note(options, strength)
    return solution


def _distance(name: str, nearest: str, options: SolveOptions) -> tuple[bool, bool]:
    """Sort key of the shipped references for a start: the nearest case first,
    then the one with the requested slip bound (e.g. ``low_noslip`` for max_slip)."""
    ref = SolveOptions(**SETTINGS[name])
    case = "high" if ref.sci == "high" else "low"
    return (case != nearest, ref.max_slip != options.max_slip)


def _start(options: SolveOptions, strength: float | None, references, start,
           optimizer: Optimizer, path: Continuation) -> Solution:
    """The first solution of a path: `start`; else the allowed shipped reference
    nearest in strength; else a cold solve of the nearest reference case."""
    if start is not None:
        path.say(f"path: start from the given solution ({start.options['speed']} m/s)")
        return start
    nearest = "high" if strength is not None and strength < 0.5 else "low"
    for name in sorted(references, key=lambda n: _distance(n, nearest, options)):
        first = _reference(name)
        if first is not None and first.options.get("phases") == options.phases:
            path.say(f"path: start from the shipped reference {name} "
                     f"({first.options['speed']} m/s)")
            return first
    ref = SolveOptions(**SETTINGS[nearest])
    cold = _with_strength(options.replace(speed=ref.speed), 0.0 if nearest == "high" else 1.0)
    path.say(f"path: cold solve of {nearest} SCI at {ref.speed} m/s from the key-pose guess")
    solution = optimizer.solve(cold)
    path.say(f"path: cold solve: {solution.status} ({solution.iterations} it, "
             f"{solution.solve_time:.1f} s)")
    return solution


def range_note(options: SolveOptions, strength: float | None) -> str:
    """Where the model is known to admit gaits, for failure messages."""
    key = "low" if strength == 1.0 else "high"
    lo, hi = KNOWN_RANGES[key]
    where = "inside" if lo <= options.speed <= hi else "outside"
    why = ("beyond it the speed continuation stops locally infeasible" if key == "low" else
           "without hip muscles the shoulders are the only active actuators and their torque "
           "capacity binds: flexors and extensors reach full activation at every speed of "
           "the range, and faster gaits leave them less time (IPOPT finds no gait above "
           "0.66 m/s; MODEL.md sec. 9 reports 0.65); below 0.25 m/s is not mapped")
    return (f"speed {options.speed} m/s is {where} the range where the default path converged "
            f"for {'low SCI' if key == 'low' else 'high SCI'} ({lo}-{hi} m/s); {why}. See the "
            f"README's table 'Reference cases and the feasible speed range'.")
