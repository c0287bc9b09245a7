"""The ``crutchgait`` command: one entry point, one module per subcommand.

Each subcommand lives in ``crutchenv/commands/<name>.py`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int`` (the exit code).  Command
modules import their heavy dependencies (CasADi, rendering) inside ``run``, so
``crutchgait --help`` stays fast.

Exit codes: 0 success; 1 the work ran but failed (a solve did not converge, a
validation did not pass); 2 bad input or a missing dependency (the message says
what to do).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (name, module, one-line help), in the order --help lists them.
COMMANDS = [
    ("demo", "demo", "solve, validate and render both reference cases (the main job)"),
    ("optimize", "optimize_cmd", "predict a periodic swing-through gait (CasADi + IPOPT)"),
    ("validate", "validate", "replay a solution in MuJoCo and report how well it agrees"),
    ("compare", "compare", "tabulate gait features of several solutions side by side"),
    ("video", "video", "render a headless mp4 of a solution"),
    ("figure", "figure", "stick-figure strobe and joint-angle/activation plots (PNG)"),
    ("perturb", "perturb", "push/terrain/weakness battery with a stabilizing controller"),
    ("sweep", "sweep", "run a resumable grid of predictive solves from a TOML spec"),
    ("sweep-report", "sweep_report", "figures of a sweep's index table"),
    ("export", "export", "write a solution's kinematics as CSV or OpenSim .sto/.mot"),
    ("doctor", "doctor", "check compiler, plugins, rendering, ffmpeg and IPOPT"),
    ("view", "view", "open the model in MuJoCo's interactive viewer (needs a display)"),
]


def _load(module: str):
    return importlib.import_module(f"crutchenv.commands.{module}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crutchgait",
        description="Predictive simulation of the swing-through crutch gait after spinal "
                    "cord injury: CasADi optimal control, MuJoCo replay with C plugins, "
                    "Gymnasium experiments and headless videos.",
        epilog="Run 'crutchgait COMMAND --help' for the options of a command. "
               "Start with 'crutchgait demo'.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        try:
            mod = _load(module)
        except ModuleNotFoundError as exc:
            if exc.name != f"crutchenv.commands.{module}":
                raise
            continue  # not built yet
        p = sub.add_parser(name, help=help_text, description=(mod.__doc__ or help_text),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("crutchgait: interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, RuntimeError, OSError) as exc:
        print(f"crutchgait {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
