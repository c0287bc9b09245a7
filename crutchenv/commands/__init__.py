"""Subcommands of the ``crutchgait`` CLI: one module each, with
``add_arguments(parser)`` and ``run(args) -> int``.  Keep imports at the top of
these modules light (argparse, pathlib); import mujoco/casadi inside ``run``."""
