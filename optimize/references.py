"""Regenerate the reference gaits shipped in ``crutchenv/data``.

    python -m optimize.references            # both
    python -m optimize.references high       # one
    python -m optimize.references --starts 16 --seed 0

Each case (``crutchenv.references.SETTINGS``) is the best of a multistart
(:func:`optimize.multistart.multistart`): ``--starts`` variants of the
key-pose guess plus the shipped gaits (of both cases) as warm starts, every
start at the reference mesh (the all-fine search the shipped gaits and tables
were made with; ``crutchgait optimize --starts`` screens on a coarser mesh by
default); the best converged start that passes validation's open-loop
checks (its mesh resolves its dynamics: a per-interval error <= 1 mm ...).  The table of the starts is written beside the gait
(``crutchenv/data/<name>.starts.csv``); the starts themselves go to a scratch
folder (``--work``, default ``reference-starts/``) so an interrupted run
resumes.  A case is written only if some start converged, and the new gait
is re-solved from its own primal-dual point as a check (it must stay put).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from crutchenv.references import NAMES, SETTINGS, reference_path

from .multistart import multistart
from .solve import Optimizer, SolveOptions


def regenerate(names=NAMES, starts: int = 16, seed: int = 0, work: str | Path =
               "reference-starts", workers: int | None = None, printer=print) -> dict:
    """Solve and write the reference cases; returns {name: Solution}."""
    out = {}
    for name in names:
        options = SolveOptions.from_dict(SETTINGS[name], strict=True)
        path = reference_path(name)
        printer(f"{name}: multistart of {starts} starts at {options.speed} m/s")
        result = multistart(options, starts=starts, seed=seed, start_nodes=options.nodes,
                            folder=Path(work) / name,
                            table=path.with_suffix(".starts.csv"), workers=workers,
                            validated=True, printer=printer)
        if result.best is None:
            raise RuntimeError(f"reference {name!r}: no start converged (table: "
                               f"{result.table})")
        _check_resolve(result.best, options)
        result.best.save(path)
        printer(f"wrote {path}: J={result.best.objective:.4f}, cycle "
                f"{result.best.cycle_time:.3f} s")
        out[name] = result.best
    return out


def _check_resolve(solution, options) -> None:
    """A reported optimum re-solves to itself from its primal-dual point."""
    again = Optimizer(print_every=0, printer=lambda s: None).solve(options, guess=solution)
    if not (again.success and again.iterations <= 10
            and abs(again.objective - solution.objective) <= 1e-6 * solution.objective):
        raise RuntimeError(f"the best start does not re-solve to itself ({again.status}, "
                           f"{again.iterations} iterations, J {again.objective:.6f} against "
                           f"{solution.objective:.6f})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m optimize.references",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help=f"which of {NAMES} (default all)")
    parser.add_argument("--starts", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", default="reference-starts")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(NAMES))
    if unknown:
        parser.error(f"unknown reference {unknown}; choose from {NAMES}")
    regenerate(args.names or NAMES, args.starts, args.seed, args.work, args.workers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
