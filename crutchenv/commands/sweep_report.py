"""Figures of a sweep's index table: the headline results across the grid.

Reads index.csv (written by 'crutchgait sweep') and plots, against the first
axis of the sweep (x) with one line per value of the second axis: the
crutch-stance fraction, the cycle time (s) and the shoulder effort (the peak
activation of the shoulder flexors or extensors, whichever is larger).  Only
converged cases make the lines; failed cases are marked with an x at the bottom
of each plot.  With more than two axes, one set of figures is written for every
combination of the others (their values in the file names).  Writes one PNG
per quantity and overview.png with the three side by side (atomically), and
prints the paths.

Examples:
    crutchgait sweep-report sweep-out/index.csv
    crutchgait sweep-report sweep-out -o figures/sweep
    crutchgait sweep-report sweep-out/index.csv --x speed --lines hip_strength
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("index", type=Path, help="the sweep's index.csv (or its folder)")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="DIR",
                        help="folder for the PNG files (default: the index's folder)")
    parser.add_argument("--x", default=None, metavar="AXIS",
                        help="axis on the horizontal axis (default: the sweep's first axis)")
    parser.add_argument("--lines", default=None, metavar="AXIS",
                        help="axis drawn as one line per value (default: the second axis)")


def run(args) -> int:
    from optimize.sweep_report import write_report
    from optimize.sweep_store import INDEX_NAME

    index = args.index / INDEX_NAME if args.index.is_dir() else args.index
    out = args.output if args.output is not None else index.parent
    paths = write_report(index, out, x=args.x, lines=args.lines)
    for p in paths:
        print(f"wrote {p}")
    return 0
