"""Write a solution's kinematics and activations as CSV or an OpenSim motion table,
or the model and gait as an OpenSim 4.x set of files.

The format follows the file name: .csv (all states and excitations, SI units,
angles in rad) or .sto/.mot (OpenSim: time, coordinates with angles in degrees,
activations).  ``--opensim DIR`` writes ``<stem>.osim`` (the model), ``<stem>.mot``
(the motion), ``<stem>_grf.mot`` + ``<stem>_grf.xml`` (the ground reaction forces as
external loads) and ``<stem>_id_setup.xml`` (an inverse-dynamics run on them); see
``crutchenv.opensim_export``.

Examples:
    crutchgait export solutions/low.npz low.sto low.csv
    crutchgait export solutions/low.npz --opensim opensim/
    (cd opensim && opensim-cmd run-tool low_id_setup.xml)   # desktop OpenSim; or in Python:
    #   opensim.InverseDynamicsTool("low_id_setup.xml").run()
"""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("solution", type=Path, help="solution file (.npz)")
    parser.add_argument("outputs", type=Path, nargs="*", help="files to write (.csv, .sto, .mot)")
    parser.add_argument("--opensim", type=Path, metavar="DIR",
                        help="write the OpenSim model, motion, external loads and an "
                             "inverse-dynamics setup into DIR")
    parser.add_argument("--opensim-grf", choices=("interval", "nodes"), default="interval",
                        help="contact forces in the loads file: 'interval' (default) the "
                             "mean over each node's two mesh intervals, which OpenSim's "
                             "inverse dynamics needs on a trapezoidal solution; 'nodes' the "
                             "contact law at each node as it is")
    parser.add_argument("--no-muscles", action="store_true",
                        help="leave the hip muscles out of the .osim (their "
                             "FunctionBasedPath needs OpenSim >= 4.5)")


def run(args) -> int:
    from crutchenv.solution import Solution
    if not args.outputs and args.opensim is None:
        raise ValueError("nothing to write: give output files (.csv, .sto, .mot) and/or "
                         "--opensim DIR")
    solution = Solution.load(args.solution)
    for out in args.outputs:
        if out.suffix == ".csv":
            solution.to_csv(out)
        elif out.suffix in (".sto", ".mot"):
            solution.to_sto(out)
        else:
            raise ValueError(f"{out}: unknown format; use .csv, .sto or .mot")
        print(f"wrote {out}")
    if args.opensim is not None:
        from crutchenv.opensim_export import export_opensim
        files = export_opensim(solution, args.opensim, muscles=not args.no_muscles,
                               grf=args.opensim_grf)
        for path in (files.model, files.motion, files.grf, files.external_loads,
                     files.id_setup):
            print(f"wrote {path}")
    return 0
