"""Predict a periodic swing-through crutch gait by optimal control (CasADi + IPOPT).

Without --guess, every case follows the default path (optimize/paths.py): a
warm start from the shipped reference gait nearest in hip strength (low or
high SCI, both at 0.5 m/s), then continuation in hip strength and speed; a
partial strength whose path stops starts once more from the other case's gait.
--cold solves from the key-pose guess instead (a feasibility stage, then the
cost; both reference cases converge so at 0.5 m/s on 40 nodes).  A reference
case asked for outside its known speed range (see --outside-range) is refused
(exit 2) unless --outside-range is given.

The cycle starts at crutch strike and has four phases (double support, crutch
stance, double support, foot stance; `--phases paper` for the publication's two).
The cost is the mean of sum(a^p) over the cycle.  Progress goes to stderr, a
summary to stdout.  Exit code 0 only for a converged solve; a failed solve never
overwrites an existing output file (it is kept as <output>.failed.npz instead).

Examples:
    crutchgait optimize --sci low --speed 0.6 -o solutions/low.npz
    crutchgait optimize --sci high -o solutions/high.npz
    crutchgait optimize --sci high --cold -o solutions/high-cold.npz
    crutchgait optimize --hip-strength 0.5 --guess solutions/low.npz -o solutions/half.npz
    crutchgait optimize --speed 0.7 --guess solutions/low.npz --method hermite-simpson
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .body_args import add_body_arguments, body_from_args

# Defaults of optimize.solve.SolveOptions and the speed ranges of optimize.paths,
# repeated so that --help imports nothing heavy (tests/test_optimize_cli.py checks
# that they agree): the planted-contact bound (m), the speed and the known speed
# ranges of the reference cases (m/s).
SLIDE_DEFAULT = 0.005
REFERENCE_SPEED = 0.5
KNOWN_RANGES = {"low": (0.1, 1.22), "high": (0.22, 0.59)}


def _slip(text: str):
    return None if text.lower() == "none" else float(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_body_arguments(parser)
    g = parser.add_argument_group("problem")
    g.add_argument("--speed", type=float, default=None, help="mean forward speed, m/s "
                   f"(default {REFERENCE_SPEED}, the speed of the shipped reference gaits)")
    g.add_argument("--p", type=int, choices=[2, 3], default=2,
                   help="cost exponent: 2 effort (default), 3 fatigue")
    g.add_argument("--nodes", type=int, default=100, help="mesh intervals over the cycle "
                   "(default 100)")
    g.add_argument("--method", choices=["trapezoidal", "hermite-simpson"],
                   default="trapezoidal", help="transcription (default trapezoidal)")
    g.add_argument("--phases", choices=["swing-through", "paper"], default="swing-through",
                   help="phase sequence: 4 phases with double support (default) or the "
                        "paper's 2 phases")
    g.add_argument("--max-slip", type=_slip, default=None, metavar="V",
                   help="bound the horizontal speed of a contact point in stance to V m/s "
                        "(not in the published problem; default none: the friction law alone resists "
                        "sliding)")
    g.add_argument("--max-slide", type=_slip, default=SLIDE_DEFAULT, metavar="D",
                   help="planted contacts: through each stance a contact point stays within "
                        f"D m of where it struck the ground (default {SLIDE_DEFAULT}); 'none' "
                        "leaves sliding to the published friction law alone")
    g.add_argument("--min-clearance", type=float, default=None, metavar="C",
                   help="swing clearance: a swinging foot or crutch tip clears the ground by "
                        "at least C m mid-swing (a parabola from lift-off to strike; default "
                        "none: height >= 0 as published, whose optima scrape mid-swing)")
    g.add_argument("--max-step", type=_slip, default=0.1, metavar="S",
                   help="longest mesh interval, s, or 'none' (default 0.1: keeps the stance "
                        "contact dynamics resolved on coarse meshes)")
    g.add_argument("--activation-ceiling", type=float, default=None, metavar="C",
                   help="control reserve: every excitation and activation at most C in "
                        "(0, 1] (default none), so a tracking controller keeps authority")
    g.add_argument("--max-cycle-time", type=float, default=None, metavar="T",
                   help="cadence bound: the gait cycle lasts at most T s (default none). "
                        "The effort optimum at a low speed is a slow cycle whose long "
                        "single supports let a push grow; a shorter one costs effort and "
                        "survives more of the perturbation battery")
    s = parser.add_argument_group("solver")
    s.add_argument("--guess", type=Path, default=None, metavar="NPZ",
                   help="warm-start from a saved solution (any speed, mesh or method)")
    s.add_argument("--cold", action="store_true",
                   help="solve from the key-pose guess (feasibility stage, then the cost) "
                        "instead of the default path")
    s.add_argument("--starts", type=int, default=None, metavar="K",
                   help="multistart: solve K variants of the key-pose guess (and the shipped "
                        "gaits) in parallel and keep the best; the table of starts goes to "
                        "<output>.starts.csv, the starts to <output>.starts/ (resumable)")
    s.add_argument("--seed", type=int, default=0, help="multistart seed (default 0)")
    s.add_argument("--start-nodes", type=int, default=None, metavar="N",
                   help="multistart: mesh of the starts (default 40, or --nodes if that is "
                        "fewer); the best 3 are refined on --nodes and the best refined one "
                        "kept; N = --nodes is the all-fine search (every start on --nodes)")
    s.add_argument("--validated", action="store_true",
                   help="multistart: keep the best start that also passes validation's "
                        "open-loop checks (its mesh resolves its dynamics)")
    s.add_argument("--workers", type=int, default=None,
                   help="multistart: local worker processes (default one per core)")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="multistart: run the starts on a Dask cluster (pip install "
                        "'crutchgait[dask]')")
    s.add_argument("--outside-range", action="store_true",
                   help="try a reference case (low or high SCI, default body) even at a speed "
                        "outside the range where a gait is known (planted contacts: " + ", ".join(
                            f"{case} SCI {lo:g}-{hi:g} m/s" for case, (lo, hi) in
                            KNOWN_RANGES.items()) + "; README table)")
    s.add_argument("--tol", type=float, default=1e-6, help="IPOPT tolerance (default 1e-6)")
    s.add_argument("--max-iter", type=int, default=3000, help="IPOPT iterations per stage")
    s.add_argument("--print-every", type=int, default=25, metavar="K",
                   help="progress line every K iterations (0: quiet)")
    o = parser.add_argument_group("output")
    o.add_argument("-o", "--output", type=Path, default=None, metavar="NPZ",
                   help="solution file (default solutions/<sci>.npz)")
    o.add_argument("--csv", type=Path, default=None, help="also write the nodes as CSV")
    o.add_argument("--sto", type=Path, default=None,
                   help="also write an OpenSim .sto/.mot motion table")


def options_from_args(args):
    """SolveOptions from parsed arguments."""
    from optimize.solve import SolveOptions
    speed = {} if args.speed is None else {"speed": args.speed}
    return SolveOptions(body_from_args(args), **speed, p=args.p, nodes=args.nodes,
                        method=args.method, phases=args.phases, max_slip=args.max_slip,
                        max_slide=args.max_slide, min_clearance=args.min_clearance,
                        max_step=args.max_step,
                        activation_ceiling=args.activation_ceiling,
                        max_cycle_time=args.max_cycle_time, tol=args.tol,
                        max_iter=args.max_iter)


def _violation(diagnostics: dict) -> str:
    """The largest constraint violation and, if it is not negligible, its group."""
    text = f"{diagnostics.get('constraint_violation', float('nan')):.1e}"
    groups = diagnostics.get("violations") or {}
    worst = max(groups, key=groups.get, default=None)
    if worst is not None and groups[worst] > 1e-6:
        text += f" (worst: {worst})"
    return text


def print_summary(solution) -> None:
    """The one-screen summary of a solve."""
    d = solution.diagnostics
    rows = [
        ("status", solution.status),
        ("objective J", f"{solution.objective:.4f}"),
        ("speed", f"{solution.speed:.3f} m/s"),
        ("cycle time", f"{solution.cycle_time:.3f} s"),
        ("stride length", f"{solution.stride_length:.3f} m"),
        ("crutch-stance fraction", f"{solution.crutch_stance_fraction:.3f}"),
        ("phase durations", ", ".join(f"{n} {t:.3f} s" for n, t in
                                      zip(solution.phase_names, solution.phase_durations))),
        ("constraint violation", _violation(d)),
        ("iterations", str(solution.iterations)),
        ("solve time", f"{solution.solve_time:.1f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


def run(args) -> int:
    from crutchenv.solution import Solution
    from optimize.solve import Optimizer

    options = options_from_args(args)
    output = args.output or Path("solutions") / f"{args.sci}.npz"
    if output.suffix != ".npz":
        raise ValueError(f"--output must end in .npz, got {output}")
    if args.cold and args.guess:
        raise ValueError("--cold and --guess exclude each other: --cold starts from the "
                         "key-pose guess, --guess from a saved solution")
    if args.starts is not None and (args.cold or args.guess):
        raise ValueError("--starts runs its own starts (key-pose variants and the shipped "
                         "gaits): leave out --cold and --guess")
    if args.starts is not None and args.starts < 1:
        raise ValueError(f"--starts must be >= 1, got {args.starts}")
    guess = Solution.load(args.guess) if args.guess else None
    optimizer = Optimizer(print_every=args.print_every)
    cold = guess is None and args.cold
    start = (f"warm start from {args.guess}" if guess else "key-pose guess" if cold
             else f"multistart, {args.starts} starts, seed {args.seed}" if args.starts
             else "default continuation path (optimize/paths.py)")
    print(f"crutchgait optimize: sci={options.body.sci} speed={options.speed} m/s "
          f"nodes={options.nodes} {options.method}, {start}", flush=True)
    if args.starts:
        solution = _multistart(options, output, args)
        if solution is None:
            print(f"crutchgait optimize: none of the starts converged; {output} was not "
                  f"written (the table of starts is in {_table(output)})")
            return 1
    elif guess is None and not cold:
        from optimize.paths import solve_default
        solution = solve_default(options, optimizer=optimizer,
                                 check=not args.outside_range)
    else:
        solution = optimizer.solve(options, guess=guess)
    print_summary(solution)
    if not solution.success:
        note = solution.diagnostics.get("range_note")
        if note:
            print(f"crutchgait optimize: {note}")
        failed = output.with_name(output.stem + ".failed.npz")
        solution.save(failed)
        closer = ("" if abs(options.speed - REFERENCE_SPEED) < 1e-9
                  else f"a speed closer to {REFERENCE_SPEED} m/s, ")
        print(f"crutchgait optimize: the solve did not converge ({solution.status}); "
              f"{output} was not written, the last iterate is in {failed}. Try a warm start "
              f"from a neighbouring solution (--guess), {closer}or more --max-iter.")
        return 1
    solution.save(output)
    print(f"wrote {output}")
    if args.csv:
        print(f"wrote {solution.to_csv(args.csv)}")
    if args.sto:
        print(f"wrote {solution.to_sto(args.sto)}")
    return 0


def _table(output: Path) -> Path:
    return output.with_name(output.stem + ".starts.csv")


def _multistart(options, output: Path, args):
    """The best of ``args.starts`` starts (None if none converged)."""
    import sys

    from optimize.multistart import multistart
    result = multistart(options, starts=args.starts, seed=args.seed,
                        start_nodes=args.start_nodes,
                        folder=output.with_name(output.stem + ".starts"),
                        table=_table(output), workers=args.workers,
                        scheduler=args.scheduler, validated=args.validated,
                        printer=lambda m: print(m, file=sys.stderr, flush=True))
    if result.best is not None:
        ms = result.best.diagnostics["multistart"]
        mesh = (f"on {ms['start_nodes']} nodes, {ms['refined']} refined on {ms['nodes']}"
                if ms["start_nodes"] != ms["nodes"] else f"on {ms['nodes']} nodes")
        print(f"multistart: best of {ms['converged']} converged starts (of {ms['starts']}, "
              f"{mesh}): start {ms['best_start']}, J {ms['J']:.4f} (starts: J "
              f"{ms['J_min']:.4f}-{ms['J_max']:.4f}, median {ms['J_median']:.4f}); "
              f"table {result.table}")
    return result.best
