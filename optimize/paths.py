"""Default solution paths: how a case is reached without user help (MODEL.md sec. 9).

A cold solve from the key-pose guess works for low SCI near the default speed.
Everything else is reached by *continuation*: a chain of warm-started solves
from a converged neighbour, each changing one thing a little:

1. start: the shipped low-SCI reference gait (``crutchenv/data/low.npz``) if its
   phase sequence matches, else a cold solve of low SCI at 0.6 m/s;
2. re-solve it with the requested body, mesh, method and cost exponent;
3. walk the speed to the requested one in steps of at most ``SPEED_STEP``;
4. walk the hip strength down to the requested one (``sci="high"``: to 0) in
   steps of at most ``STRENGTH_STEP``.

A step that fails is retried with half the step, up to ``MAX_HALVINGS`` times.
The path taken is recorded in ``solution.diagnostics["path"]``.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from crutchenv.references import reference_path
from crutchenv.solution import Solution

from .solve import Optimizer, SolveOptions

SPEED_STEP = 0.1        # m/s
STRENGTH_STEP = 0.25    # fraction of full strength
MAX_HALVINGS = 3
BASE_SPEED = 0.6        # m/s, the speed of the shipped references

# Speeds (m/s) at which the default path was seen to converge (100 nodes,
# trapezoidal, effort cost, 75 kg, 1.80 m, 1.42 m crutches); see the README.
KNOWN_RANGES = {"low": (0.3, 1.0), "high": None}


def _strength_value(options: SolveOptions) -> float | None:
    """The single target strength of a case (None if per-muscle)."""
    if options.sci == "high":
        return 0.0
    s = options.hip_strength
    if s is None:
        return 1.0
    arr = np.atleast_1d(np.asarray(s, dtype=float))
    return float(arr[0]) if np.all(arr == arr[0]) else None


def _start(options: SolveOptions, optimizer: Optimizer, say) -> Solution:
    """A converged low-SCI solution to start the path from."""
    path = reference_path("low")
    base = options.replace(sci="low", hip_strength=None, speed=BASE_SPEED)
    if path.exists():
        ref = Solution.load(path)
        if ref.options.get("phases") == options.phases:
            say(f"path: start from the shipped reference {path.name}")
            same = all(ref.options.get(k) == v for k, v in base.to_dict().items()
                       if k in ("mass", "height", "crutch_length", "nodes", "method", "p",
                                "max_slip"))
            return ref if same else optimizer.solve(base, guess=ref)
    say("path: cold solve of low SCI at 0.6 m/s")
    return optimizer.solve(base)


def _walk(solution: Solution, make: Callable[[float], SolveOptions], start: float,
          target: float, step: float, optimizer: Optimizer, say, label: str) -> Solution:
    """Continuation in one scalar from `start` to `target`."""
    value = start
    while not math.isclose(value, target, abs_tol=1e-12):
        size = step
        for _ in range(MAX_HALVINGS + 1):
            nxt = target if abs(target - value) <= size else value + math.copysign(size, target - value)
            trial = optimizer.solve(make(nxt), guess=solution)
            say(f"path: {label} {nxt:.3f}: {trial.status}")
            if trial.success:
                solution, value = trial, nxt
                break
            size /= 2
        else:
            return trial
    return solution


def solve_default(options: SolveOptions, optimizer: Optimizer | None = None,
                  printer: Callable[[str], None] | None = None) -> Solution:
    """Solve `options` along the default path; returns the final Solution.

    Low SCI at the default speed is one cold solve; other cases walk from the
    reference gait (see the module docstring).  ``solution.success`` is False
    if a step could not be completed; ``diagnostics["path"]`` lists the steps.
    """
    optimizer = optimizer or Optimizer()
    log: list[str] = []

    def say(msg: str) -> None:
        log.append(msg)
        (printer or optimizer.printer)(msg)

    target_strength = _strength_value(options)
    if options.sci == "low" and target_strength == 1.0 and options.speed == BASE_SPEED \
            and not reference_path("low").exists():
        solution = optimizer.solve(options)
    else:
        solution = _start(options, optimizer, say)
        if solution.success:
            solution = _walk(solution, lambda v: options.replace(sci="low", hip_strength=None,
                                                                 speed=v),
                             solution.options["speed"], options.speed, SPEED_STEP,
                             optimizer, say, "speed")
        if solution.success and target_strength is None:
            solution = optimizer.solve(options, guess=solution)
        elif solution.success and target_strength < 1.0:
            solution = _walk(solution, lambda v: options.replace(sci="low", hip_strength=v),
                             1.0, target_strength, STRENGTH_STEP, optimizer, say,
                             "hip strength")
        if solution.success and solution.options != options.to_dict():
            solution = optimizer.solve(options, guess=solution)
    solution.diagnostics["path"] = log
    if not solution.success:
        key = "low" if target_strength == 1.0 else "high"
        solution.diagnostics["range_note"] = range_note(options, KNOWN_RANGES[key])
    return solution


def range_note(options: SolveOptions, known) -> str:
    """Why a case may have no gait, for failure messages."""
    if known is None:
        return ("No gait with reduced or absent hip muscle strength below 0.4 has been found "
                "with this formulation yet (README: 'Reference cases and the feasible speed "
                "range'): the hip row of the dynamics cannot be satisfied with both shoulder "
                "torques saturated.")
    lo, hi = known
    where = "inside" if lo <= options.speed <= hi else "outside"
    return (f"speed {options.speed} m/s is {where} the range where the default path "
            f"converged for low SCI ({lo}-{hi} m/s); beyond it IPOPT stopped locally "
            f"infeasible (README: 'Reference cases and the feasible speed range').")
