"""Default solution paths: how a case is reached without user help (MODEL.md sec. 9).

A cold solve from the key-pose guess works for low SCI near the default speed.
Everything else is reached by *continuation*: a chain of warm-started solves,
each changing one thing a little from a converged neighbour.

With the shipped reference gaits (``crutchenv/data/low.npz``, ``high.npz``):

1. start from the shipped reference nearest in hip strength (``low`` for a
   strength >= 0.5, else ``high``) and re-solve it with the requested body,
   mesh, method and cost exponent;
2. walk the speed to the requested one in steps of at most ``SPEED_STEP``;
3. walk the hip strength to the requested one along ``STRENGTH_LADDER``.

From scratch (no shipped ``high``; this is how it is regenerated): from the low
reference, walk the speed down to ``SLOW_SPEED``, the strength down the ladder
to the target (slow gaits leave the shoulders time to do the hip muscles'
work), then the speed up to the requested one.  Faster, the strength
continuation stalls near 0.2 (the shoulder torques saturate).

A step that fails is retried with half the step, up to ``MAX_HALVINGS`` times.
The path taken is recorded in ``solution.diagnostics["path"]``.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from crutchenv.references import reference_path
from crutchenv.solution import Solution

from .solve import Optimizer, SolveOptions

SPEED_STEP = 0.05       # m/s
SLOW_SPEED = 0.3        # m/s: where the strength continuation to 0 converges
STRENGTH_LADDER = (1.0, 0.75, 0.5, 0.35, 0.25, 0.15, 0.1, 0.06, 0.03, 0.01, 0.0)
MAX_HALVINGS = 2
STEP_MAX_ITER = 1500    # IPOPT iterations allowed per continuation step
STEP_MAX_WALL_TIME = 120.0  # s per continuation step (a stalled step is halved instead)

# Speeds (m/s) at which the default path converged (100 nodes, trapezoidal,
# effort cost, 75 kg, 1.80 m, 1.42 m crutches); see the README table.
KNOWN_RANGES = {"low": (0.2, 1.0), "high": (0.3, 0.32)}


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


def _with_strength(options: SolveOptions, strength: float) -> SolveOptions:
    if strength == 0.0 and options.sci == "high":
        return options.replace(hip_strength=None)
    return options.replace(sci="low", hip_strength=None if strength == 1.0 else strength)


class _Path:
    """One walk: the optimizer, the log, the current solution."""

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
                  references: tuple[str, ...] = ("low", "high"),
                  check: bool = True, start: Solution | None = None) -> Solution:
    """Solve `options` along the default path; returns the final Solution.

    `references` names the shipped reference gaits the path may start from
    (``("low",)`` forces the from-scratch route for reduced strength).
    With `check`, a reference case outside its known speed range is refused at
    once (:func:`check_range`) instead of failing after minutes of solves.
    `start` replaces the shipped low-SCI reference by another converged
    full-strength solution of the same phase sequence (e.g. one at the target
    speed already).  ``solution.solve_time`` is the time of the whole path.

    ``solution.success`` is False if a step could not be completed;
    ``diagnostics["path"]`` lists the steps and, on failure,
    ``diagnostics["range_note"]`` says where the model is known to admit gaits.
    """
    if check:
        check_range(options)
    t_start = time.perf_counter()
    optimizer = optimizer or Optimizer()
    path = _Path(optimizer, printer or optimizer.printer)
    strength = target_strength(options)
    low = start if start is not None else _reference("low") if "low" in references else None
    high = _reference("high") if "high" in references else None
    use_high = high is not None and strength is not None and strength < 0.5
    first = high if use_high else low
    if first is not None and first.options.get("phases") != options.phases:
        first = None
    if first is None:
        path.say("path: cold solve of low SCI at 0.6 m/s (no matching shipped reference)")
        first = optimizer.solve(options.replace(sci="low", hip_strength=None, speed=0.6))
        start_strength = 1.0
    else:
        origin = ("the given solution" if first is start else
                  f"the shipped reference {'high' if use_high else 'low'}")
        path.say(f"path: start from {origin} ({first.options['speed']} m/s)")
        start_strength = 0.0 if use_high else 1.0
    solution = first
    base = _with_strength(options.replace(speed=solution.options["speed"]), start_strength)
    if solution.success and solution.options != base.to_dict():
        solution = path.step(base, solution, "re-solve with the requested settings")
    slow_route = strength is not None and strength < 0.4 and start_strength == 1.0
    if solution.success and slow_route:
        v0 = solution.options["speed"]
        solution = path.walk(solution, lambda v: _with_strength(options.replace(speed=v), 1.0),
                             _speeds(v0, SLOW_SPEED), "speed")
    if solution.success and strength is not None and strength != start_strength:
        v = solution.options["speed"]
        solution = path.walk(solution, lambda s: _with_strength(options.replace(speed=v), s),
                             _ladder(start_strength, strength), "hip strength")
    if solution.success:
        solution = path.walk(solution, lambda v: options.replace(speed=v),
                             _speeds(solution.options["speed"], options.speed), "speed")
    if solution.success and solution.options != options.to_dict():
        solution = path.step(options, solution, "final")
    solution.diagnostics["path"] = path.log
    solution.diagnostics["last_step_time"] = solution.solve_time
    solution.solve_time = time.perf_counter() - t_start
    if not solution.success:
        solution.diagnostics["range_note"] = range_note(options, strength)
    return solution


def range_note(options: SolveOptions, strength: float | None) -> str:
    """Where the model is known to admit gaits, for failure messages."""
    key = "low" if strength == 1.0 else "high"
    lo, hi = KNOWN_RANGES[key]
    where = "inside" if lo <= options.speed <= hi else "outside"
    why = ("faster, IPOPT stopped locally infeasible" if key == "low" else
           "without hip muscles the shoulder torque capacity limits the gait: the shoulder "
           "extensors must lift the trunk through the closed chain after foot strike, and "
           "faster gaits leave less time (MODEL.md sec. 9)")
    return (f"speed {options.speed} m/s is {where} the range where the default path converged "
            f"for {'low SCI' if key == 'low' else 'high SCI'} ({lo}-{hi} m/s); {why}. See the "
            f"README's table 'Reference cases and the feasible speed range'.")
