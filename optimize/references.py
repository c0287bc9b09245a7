"""Regenerate the reference gaits shipped in ``crutchenv/data``.

    python -m optimize.references            # both
    python -m optimize.references low        # one

"low" is a cold solve from the key-pose guess at the default options; "high"
follows the from-scratch default path (:func:`optimize.paths.solve_default`:
from the freshly written "low", down in speed to 0.3 m/s, down in hip strength
to 0; several minutes).  A case is written only if it converged.
"""

from __future__ import annotations

import sys

from crutchenv.references import NAMES, SETTINGS, reference_path

from .solve import Optimizer, SolveOptions


def regenerate(names=NAMES, printer=print) -> dict:
    """Solve and write the reference cases; returns {name: Solution}."""
    from .paths import solve_default
    optimizer = Optimizer(print_every=0)
    out = {}
    for name in names:
        options = SolveOptions(**SETTINGS[name])
        solution = (optimizer.solve(options) if name == "low"
                    else solve_default(options, optimizer=optimizer, printer=printer,
                                       references=("low",)))
        if not solution.success:
            raise RuntimeError(f"reference {name!r} did not converge: {solution.status}")
        path = reference_path(name)
        solution.save(path)
        printer(f"wrote {path}: J={solution.objective:.4f}, cycle {solution.cycle_time:.3f} s")
        out[name] = solution
    return out


if __name__ == "__main__":
    regenerate(sys.argv[1:] or NAMES)
