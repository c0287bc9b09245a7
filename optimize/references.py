"""Regenerate the reference gaits shipped in ``crutchenv/data``.

    python -m optimize.references            # all three
    python -m optimize.references high       # one

Each case is a cold solve from the key-pose guess at its settings
(``crutchenv.references.SETTINGS``: 0.6 m/s, 100 trapezoidal nodes, effort
cost; ``low_noslip`` with max_slip 0.05), 5-20 s each.  If a cold solve
fails (say, after a model change), the case is warm-started from the file it
replaces (continuation across the change).
A case is written only if it converged.
"""

from __future__ import annotations

import sys

from crutchenv.references import NAMES, SETTINGS, reference_path
from crutchenv.solution import Solution, SolutionError

from .solve import Optimizer, SolveOptions


def regenerate(names=NAMES, printer=print) -> dict:
    """Solve and write the reference cases; returns {name: Solution}."""
    optimizer = Optimizer(print_every=50, printer=printer)
    out = {}
    for name in names:
        options = SolveOptions(**SETTINGS[name])
        printer(f"{name}: cold solve from the key-pose guess at {options.speed} m/s")
        solution = optimizer.solve(options)
        path = reference_path(name)
        if not solution.success and path.exists():
            printer(f"{name}: the cold solve ended with {solution.status}; warm start from "
                    f"the current {path.name}")
            try:
                solution = optimizer.solve(options, guess=Solution.load(path))
            except SolutionError as exc:
                printer(f"{name}: cannot use {path.name}: {exc}")
        if not solution.success:
            raise RuntimeError(f"reference {name!r} did not converge: {solution.status}")
        solution.save(path)
        printer(f"wrote {path}: J={solution.objective:.4f}, cycle {solution.cycle_time:.3f} s")
        out[name] = solution
    return out


if __name__ == "__main__":
    unknown = sorted(set(sys.argv[1:]) - set(NAMES))
    if unknown:
        sys.exit(f"unknown reference {unknown}; choose from {NAMES}")
    regenerate(sys.argv[1:] or NAMES)
