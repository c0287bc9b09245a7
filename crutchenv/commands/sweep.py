"""Run a resumable grid of predictive gait solves from a TOML spec.

The spec fixes SolveOptions values at the top level and lists values to sweep
in its [axes] table; the grid is their product (examples/sweep.toml explains
every key).  A minimal spec:

    output = "sweep-out"        # folder, relative to the current directory
    nodes = 40
    [axes]
    hip_strength = [1.0, 0.5]
    speed = [0.9, 1.0]

Cases run in continuation chains along the chain axis (default hip_strength),
in the listed order: the first case of a chain follows the default path from
the shipped reference gait, each later one is warm-started from the nearest
converged case before it.  Chains run in parallel on a local process pool (one
worker per core, --workers N) or on a Dask cluster (--scheduler ADDRESS).

The output folder gets one <case>.npz per converged case, named from its axis
values (hip_strength=0.5_speed=0.9.npz), <case>.failed.npz with the last
iterate of a case that did not converge, and index.csv (one row per case:
parameters, IPOPT status, objective, cycle time, stride, crutch-stance
fraction, peak activations, validation figures, solve time, warm-start
source).  Files are written atomically as cases finish; run the same command
again to resume an interrupted sweep (converged cases are skipped, failed ones
too unless --retry-failed).  Progress goes to stderr.  Exit code 0 when every
case has a result (failed cases included), 1 if some are unfinished.

Examples:
    crutchgait sweep examples/sweep.toml
    crutchgait sweep examples/sweep.toml --workers 2 --output /tmp/sweep
    crutchgait sweep examples/sweep.toml --retry-failed
    crutchgait sweep examples/sweep.toml --scheduler tcp://127.0.0.1:8786
    crutchgait sweep examples/sweep.toml --dry-run
    crutchgait sweep-report sweep-out/index.csv
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("spec", type=Path, help="sweep spec (TOML)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="output folder (overrides the spec's 'output')")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="local worker processes (default: one per core; 1 runs in "
                             "this process)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the chains on this Dask distributed scheduler (e.g. "
                             "tcp://host:8786; needs the 'dask' extra and the output folder "
                             "only on this machine)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="re-solve cases recorded as failed")
    parser.add_argument("--dry-run", action="store_true",
                        help="list the cases, their chains and what a run would do; solve "
                             "nothing")


def run(args) -> int:
    from optimize.sweep import run_sweep
    from optimize.sweep_spec import load_spec
    from optimize.sweep_store import validation_available

    spec = load_spec(args.spec, output=args.output)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.dry_run:
        return _dry_run(spec)
    if spec.validate and not validation_available():
        print("sweep: optimize.validate is not available: the validation columns stay empty")
    result = run_sweep(spec, workers=args.workers, scheduler=args.scheduler,
                       retry_failed=args.retry_failed)
    print(f"{result.total} cases: {result.converged} converged, {result.failed} failed, "
          f"{result.lost} unfinished; index {result.index}")
    return 0 if result.complete else 1


def _dry_run(spec) -> int:
    """Print the chains and each case's state in the output folder."""
    from optimize.sweep_store import case_states

    actions = case_states(spec)
    print(f"output: {spec.output.resolve()}")
    print(f"fixed: {spec.fixed}")
    print(f"axes: {spec.axes}; chain axis: {spec.chain_axis}; start: {spec.start}")
    for k, chain in enumerate(spec.chains()):
        print(f"chain {k}:")
        for case in chain:
            print(f"  {case.name:<40} {actions.get(case.name, 'solve')}")
    return 0
