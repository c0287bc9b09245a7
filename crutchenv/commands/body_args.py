"""The command line's body options, shared by every command that builds a model:
``--sci``, ``--hip-strength``, ``--mass``, ``--height`` (body height, m),
``--crutch-length``; :func:`body_from_args` makes the :class:`crutchenv.Body`.
Image sizes are ``--size WxH`` (pixels) wherever a command renders, so
``--height`` always means the body."""

from __future__ import annotations

import argparse


def _strength(text: str):
    parts = [float(p) for p in text.split(",")]
    return parts[0] if len(parts) == 1 else parts


def add_body_arguments(parser: argparse.ArgumentParser) -> None:
    """The body options, as an argument group "body"."""
    g = parser.add_argument_group("body")
    g.add_argument("--sci", choices=["low", "high"], default="low",
                   help="low: injury below L3, all hip muscles; high: above L1, no hip "
                        "muscle control (default: low)")
    g.add_argument("--hip-strength", type=_strength, default=None, metavar="S[,S,S,S]",
                   help="active hip-muscle strength fraction 0..1, one for the group or four "
                        "(iliopsoas,glutei,hamstrings,rectus_femoris); with --sci low")
    g.add_argument("--mass", type=float, default=75.0, help="body mass, kg (default 75)")
    g.add_argument("--height", type=float, default=1.80, help="body height, m (default 1.80)")
    g.add_argument("--crutch-length", type=float, default=None, metavar="M",
                   help="shoulder-to-tip length, m (default 1.42 x height/1.8)")


def body_from_args(args: argparse.Namespace):
    """The :class:`crutchenv.Body` the parsed body options name (ValueError naming
    a bad one)."""
    from crutchenv.body import Body
    return Body(sci=args.sci, hip_strength=args.hip_strength, mass=args.mass,
                height=args.height, crutch_length=args.crutch_length)
