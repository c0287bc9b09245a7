"""Tabulate the gait features of several solutions side by side.

Speed, cycle time, stride, crutch-stance fraction, double-support durations,
trunk/hip/shoulder ranges, peak and mean activations, peak contact forces and
the effort J, as a text table (stdout) and, with --json, a JSON file.

Example:
    crutchgait compare solutions/low.npz solutions/high.npz --json compare.json
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("solutions", type=Path, nargs="+", help="solution files (.npz)")
    parser.add_argument("--labels", default=None,
                        help="comma-separated column labels (default: file stems)")
    parser.add_argument("--json", type=Path, default=None, help="also write the table as JSON")


def run(args) -> int:
    from crutchenv.atomic import write_json
    from crutchenv.features import format_table, gait_features
    from crutchenv.solution import Solution

    solutions = [Solution.load(p) for p in args.solutions]
    labels = args.labels.split(",") if args.labels else [p.stem for p in args.solutions]
    if len(labels) != len(solutions):
        raise ValueError(f"--labels: {len(labels)} labels for {len(solutions)} solutions")
    features = [gait_features(s) for s in solutions]
    print(format_table(features, labels))
    if args.json:
        write_json(args.json, dict(zip(labels, features)), indent=2)
        print(f"wrote {args.json}")
    return 0
