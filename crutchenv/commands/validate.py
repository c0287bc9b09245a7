"""Replay an optimized gait open loop in MuJoCo and report how well it agrees.

Checks that the two worlds run one model and that the mesh resolves the motion:
the dynamics residual (CasADi xdot vs MuJoCo at the nodes, relative), the
MuJoCo replay vs the optimizer's own physics (CasADi RK4 on the same steps and
controls), and the one-interval errors (each mesh interval integrated from its
start node).  It also reports the one-cycle open-loop drift (RMS/max, mm and
deg), activation and ground-reaction-force deviations, the contact events and
crutch-stance fraction seen in the replay, the solution's periodicity residual
and the time until the open-loop replay falls over.  Slow gaits are strongly
open-loop unstable, so the drift is only checked when you give --tol-mm or
--tol-deg.

--closed-loop also walks the gait under its tracking controller
(crutchenv.controller.GaitController, a periodic LQR) for --cycles cycles in
MuJoCo at the environment's default physics (1 ms BDF2) and reports the
cycles walked before a fall, the RMS/max deviation from the periodic reference
(root_x against the stride-shifted reference) and the feedback share (RMS of
the feedback part of the excitations over the feedforward part's).
--gain-scale scales the feedback gains (0: feedforward only, which falls);
--no-retime walks it without the controller's re-timing clock; --implicitfast
walks it at the MJCF's own 1 ms implicitfast step (crutchenv.env.IMPLICITFAST_PHYSICS,
the default before BDF2).
The last line says which check the gait passed: the open-loop consistency
checks, the closed-loop walk, or both; lines before it starting 'advice:' say
what to try where a check failed.

Exit code: 0 all checks passed (with --closed-loop: and it walks every cycle),
1 a check failed or it falls, 2 bad input (unreadable solution file, a model
that differs from the solution's, bad options).

Examples:
    crutchgait validate solutions/low.npz
    crutchgait validate solutions/low.npz --cycles 10 --json low_validation.json
    crutchgait validate crutchenv/data/low.npz --closed-loop --cycles 20
    crutchgait validate solutions/low.npz --contact native
    crutchgait validate solutions/low.npz --refine --nodes 50,100,200
"""

from __future__ import annotations

import math
from pathlib import Path


def _nodes(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise ValueError(f"--nodes must be integers like 50,100,200, got {text!r}") from None
    if not values or min(values) < 8:
        raise ValueError(f"--nodes must be integers >= 8, got {text!r}")
    return values


def add_arguments(parser) -> None:
    parser.add_argument("solution", type=Path, help="solution file (.npz) from crutchgait optimize")
    parser.add_argument("--cycles", type=int, default=5,
                        help="cycles replayed open loop to find the time to fall, and "
                             "walked closed loop with --closed-loop (default 5)")
    parser.add_argument("--dt", type=float, default=1e-4,
                        help="largest integration step, s (default 1e-4)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the report as JSON")
    parser.add_argument("--contact", choices=("plugin", "native"), default="plugin",
                        help="'native' adds a replay with MuJoCo's own contacts, side by side")
    parser.add_argument("--tol-mm", type=float, default=None,
                        help="check the one-cycle max drift of root_x/root_z (mm; default: "
                             "reported only)")
    parser.add_argument("--tol-deg", type=float, default=None,
                        help="check the one-cycle max drift of the angles (deg; default: "
                             "reported only)")
    parser.add_argument("--tol-residual", type=float, default=None,
                        help="dynamics residual tolerance, relative (default 1e-8)")
    parser.add_argument("--tol-local-mm", type=float, default=None,
                        help="one-interval error tolerance, mm (default 1)")
    parser.add_argument("--tol-local-deg", type=float, default=None,
                        help="one-interval error tolerance, deg (default 0.5)")
    parser.add_argument("--allow-mismatch", action="store_true",
                        help="replay even if the model's parameters differ from the solution's")
    parser.add_argument("--closed-loop", action="store_true",
                        help="also walk the gait --cycles cycles under its tracking "
                             "controller at the default physics; it must not fall")
    parser.add_argument("--gain-scale", type=float, default=1.0, metavar="G",
                        help="factor on the controller's feedback gains with --closed-loop "
                             "(default 1; 0 = feedforward only)")
    step = parser.add_mutually_exclusive_group()
    step.add_argument("--implicitfast", action="store_true",
                      help="with --closed-loop: walk at the MJCF's own 1 ms implicitfast step "
                           "(crutchenv.env.IMPLICITFAST_PHYSICS, the default before BDF2) "
                           "instead of the default 1 ms BDF2")
    step.add_argument("--second-order", action="store_true",
                      help="with --closed-loop: 1 ms BDF2, the default (kept for scripts "
                           "that name it)")
    parser.add_argument("--no-retime", action="store_true",
                        help="with --closed-loop: the controller without its re-timing clock "
                             "(the reference at the environment's clock; README 'Gaits "
                             "beyond the shipped ones' has which gaits walk either way)")
    parser.add_argument("--refine", action="store_true",
                        help="also re-solve on several meshes and report the convergence")
    parser.add_argument("--nodes", type=str, default="50,100,200",
                        help="mesh sizes for --refine (default 50,100,200)")
    parser.add_argument("--methods", type=str, default="trapezoidal,hermite-simpson",
                        help="transcriptions for --refine (default both)")


def _tolerances(args) -> dict:
    tol = {}
    for key, value in (("max_mm", args.tol_mm), ("max_deg", args.tol_deg),
                       ("dynamics_residual", args.tol_residual),
                       ("local_mm", args.tol_local_mm), ("local_deg", args.tol_local_deg)):
        if value is not None:
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"tolerances must be finite and >= 0, got {value!r}")
            tol[key] = value
    return tol


def _jsonable(obj):
    """Replace non-finite floats by None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):   # numpy scalars
        return _jsonable(obj.item())
    return obj


def run(args) -> int:
    import json

    from crutchenv.env import IMPLICITFAST_PHYSICS
    from crutchenv.solution import Solution
    from optimize.validate import format_refine, format_report, refine, validate

    if args.cycles < 1:
        raise ValueError(f"--cycles must be >= 1, got {args.cycles}")
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.01):
        raise ValueError(f"--dt must be a step in (0, 0.01] s, got {args.dt}")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = set(methods) - {"trapezoidal", "hermite-simpson"}
    if unknown:
        raise ValueError(f"--methods: unknown {sorted(unknown)}; use trapezoidal,hermite-simpson")
    nodes = _nodes(args.nodes)
    if not (math.isfinite(args.gain_scale) and args.gain_scale >= 0):
        raise ValueError(f"--gain-scale must be a finite number >= 0, got {args.gain_scale}")
    if args.gain_scale != 1.0 and not args.closed_loop:
        raise ValueError("--gain-scale applies to the closed-loop walk: add --closed-loop")
    if args.no_retime and not args.closed_loop:
        raise ValueError("--no-retime applies to the closed-loop walk: add --closed-loop")
    for flag in ("implicitfast", "second_order"):
        if getattr(args, flag) and not args.closed_loop:
            raise ValueError(f"--{flag.replace('_', '-')} applies to the closed-loop walk: "
                             f"add --closed-loop")
    solution = Solution.load(args.solution)
    report = validate(solution, cycles=args.cycles, dt=args.dt, tolerances=_tolerances(args),
                      contact=args.contact, allow_mismatch=args.allow_mismatch,
                      closed_loop_cycles=args.cycles if args.closed_loop else None,
                      gain_scale=args.gain_scale, retime=not args.no_retime,
                      physics=IMPLICITFAST_PHYSICS if args.implicitfast else None)
    print(format_report(report))
    if args.refine:
        print()
        result = refine(solution, nodes=nodes, methods=methods, dt=args.dt)
        print(format_refine(result))
        report["refine"] = result
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_jsonable(report), indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.json}")
    if args.refine or args.json:
        print(report["verdict"])      # the verdict stays the last word
    return 0 if report["passed"] else 1
