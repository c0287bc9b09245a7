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
import signal
import sys
import threading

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


_interrupted = False


def _on_sigint(signum, frame):
    """Ctrl-C: remember it and raise KeyboardInterrupt as Python does.  CasADi
    catches a KeyboardInterrupt raised while IPOPT runs and returns the status
    NonIpopt_Exception_Thrown instead, so without the flag an interrupted solve
    would end as "did not converge" (exit 1) instead of 130."""
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt


def version_text() -> str:
    """``crutchgait --version``: this package's version and those of the parts a
    result depends on (the ones a solution file records,
    :func:`crutchenv.solution.package_versions`), for a bug report or a methods
    section."""
    from . import __version__
    from .solution import package_versions
    engines = ("mujoco", "casadi", "gymnasium", "numpy")
    v = package_versions(engines)
    parts = ", ".join(f"{name} {v[name]}" for name in engines)
    return f"crutchgait {__version__} ({parts}; Python {v['python']})"


class _PrintVersion(argparse.Action):
    """``--version`` printed on one line (argparse's own action wraps it)."""

    def __init__(self, option_strings, dest, help=None):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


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
    parser.add_argument("--version", action=_PrintVersion,
                        help="show the versions of crutchgait and its engines and exit")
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
    global _interrupted
    _interrupted = False
    main_thread = threading.current_thread() is threading.main_thread()
    old_handler = signal.signal(signal.SIGINT, _on_sigint) if main_thread else None
    try:
        code = int(args._run(args) or 0)
    except KeyboardInterrupt:
        code = 130
    except (ValueError, FileNotFoundError, RuntimeError, OSError) as exc:
        print(f"crutchgait {args.command}: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
    if code == 130 or _interrupted:
        print("crutchgait: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
