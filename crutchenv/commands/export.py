"""Write a solution's kinematics and activations as CSV or an OpenSim motion table.

The format follows the file name: .csv (all states and excitations, SI units,
angles in rad) or .sto/.mot (OpenSim: time, coordinates with angles in degrees,
activations).

Example:
    crutchgait export solutions/low.npz low.sto low.csv
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("solution", type=Path, help="solution file (.npz)")
    parser.add_argument("outputs", type=Path, nargs="+", help="files to write (.csv, .sto, .mot)")


def run(args) -> int:
    from crutchenv.solution import Solution
    solution = Solution.load(args.solution)
    for out in args.outputs:
        if out.suffix == ".csv":
            solution.to_csv(out)
        elif out.suffix in (".sto", ".mot"):
            solution.to_sto(out)
        else:
            raise ValueError(f"{out}: unknown format; use .csv, .sto or .mot")
        print(f"wrote {out}")
    return 0
