"""Stick-figure strobe and joint-angle/activation plots (PNG) of one or more solutions.

Writes two PNG files into the output folder: a strobe of one gait cycle per
solution (poses at equal time steps along the ground, coloured by contact
phase) and plots of the coordinates (m, deg) and the six activations over the
gait cycle with the end of crutch stance marked, all solutions overlaid.

Examples:
    crutchgait figure solutions/low.npz -o figures/
    crutchgait figure solutions/low.npz solutions/high.npz -o figures/ --labels low high
    crutchgait figure a.npz --strobe a-strobe.png --plots a-plots.png --spread 0.3
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("solutions", nargs="+", type=Path, help="solution files (.npz)")
    parser.add_argument("-o", "--output", type=Path, default=Path("figures"),
                        help="output folder (default: figures/)")
    parser.add_argument("--strobe", default="strobe.png",
                        help="strobe file name, relative to the output folder (strobe.png)")
    parser.add_argument("--plots", default="plots.png",
                        help="plots file name, relative to the output folder (plots.png)")
    parser.add_argument("--labels", nargs="+", default=None,
                        help="one label per solution (default: the file names)")
    parser.add_argument("--poses", type=int, default=12,
                        help="poses per cycle in the strobe (default 12)")
    parser.add_argument("--spread", type=float, default=0.0,
                        help="extra forward offset per strobe pose, m, to separate "
                             "overlapping figures (default 0: true positions)")


def run(args) -> int:
    from crutchenv import figures
    from crutchenv.solution import Solution

    if args.labels is not None and len(args.labels) != len(args.solutions):
        raise ValueError(f"--labels: give one label per solution ({len(args.solutions)}), "
                         f"got {len(args.labels)}")
    if args.poses < 1:
        raise ValueError(f"--poses must be at least 1, got {args.poses}")
    if args.output.suffix.lower() in (".png", ".jpg", ".jpeg", ".pdf", ".svg") \
            and not args.output.is_dir():
        raise ValueError(f"-o/--output is the folder of the two figures, got a file name "
                         f"{args.output}; use -o {args.output.parent} --strobe "
                         f"{args.output.name} (and --plots NAME) to name the files")
    sols = [Solution.load(p) for p in args.solutions]
    strobe = figures.strobe(sols, args.output / args.strobe, labels=args.labels,
                            n_poses=args.poses, spread=args.spread)
    plots = figures.plots(sols, args.output / args.plots, labels=args.labels)
    print(f"wrote {strobe}\nwrote {plots}")
    return 0
