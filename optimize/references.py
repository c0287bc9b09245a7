"""Regenerate the reference gaits shipped in ``crutchenv/data``.

    python -m optimize.references            # both
    python -m optimize.references low        # one

"low" is a cold solve from the key-pose guess at the default options.  "high"
follows the from-scratch default path (:func:`optimize.paths.solve_default`:
from the freshly written "low", down in speed to 0.3 m/s, down the
hip-strength ladder to 0; about 80 s), and if that fails is warm-started from
the current ``high.npz`` (continuation across the model change).  A case is written only if it converged.
"""

from __future__ import annotations

import sys

from crutchenv.references import NAMES, SETTINGS, reference_path

from crutchenv.solution import Solution, SolutionError

from .paths import solve_default
from .solve import Optimizer, SolveOptions


def regenerate(names=NAMES, printer=print) -> dict:
    """Solve and write the reference cases; returns {name: Solution}."""
    optimizer = Optimizer(print_every=0)
    out = {}
    for name in names:
        options = SolveOptions(**SETTINGS[name])
        if name == "low":
            solution = optimizer.solve(options)
        else:
            solution = _regenerate_high(options, optimizer, printer)
        if not solution.success:
            raise RuntimeError(f"reference {name!r} did not converge: {solution.status}")
        path = reference_path(name)
        solution.save(path)
        printer(f"wrote {path}: J={solution.objective:.4f}, cycle {solution.cycle_time:.3f} s")
        out[name] = solution
    return out



def _regenerate_high(options: SolveOptions, optimizer: Optimizer, printer) -> Solution:
    """High SCI: the from-scratch path (from the freshly written low gait); if that
    fails, a warm start from the current shipped gait (continuation across the
    model change)."""
    solution = solve_default(options, optimizer=optimizer, printer=printer,
                             references=("low",))
    path = reference_path("high")
    if solution.success or not path.exists():
        return solution
    printer(f"high: the from-scratch path ended with {solution.status}; warm start from "
            f"the current {path.name}")
    try:
        previous = Solution.load(path)
    except SolutionError:
        return solution
    return optimizer.solve(options, guess=previous)

if __name__ == "__main__":
    regenerate(sys.argv[1:] or NAMES)
