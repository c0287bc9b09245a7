"""Open the crutch-gait model in MuJoCo's interactive viewer, plugins loaded.

Needs a display (X11/Wayland).  Example:
    crutchgait view --sci high --crutch-length 1.35
"""

from __future__ import annotations


def add_arguments(parser) -> None:
    parser.add_argument("--sci", choices=["low", "high"], default="low",
                        help="SCI level (default: low)")
    parser.add_argument("--mass", type=float, default=75.0, help="body mass, kg")
    parser.add_argument("--height", type=float, default=1.80, help="body height, m")
    parser.add_argument("--crutch-length", type=float, default=None,
                        help="shoulder-to-tip length, m (default 1.42 x height/1.8)")


def run(args) -> int:
    import os
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError("no display: the interactive viewer needs X11 or Wayland. "
                           "On a headless machine use 'crutchgait video' instead.")
    import mujoco
    import mujoco.viewer

    import crutchenv
    model = crutchenv.load_model(sci=args.sci, mass=args.mass, height=args.height,
                                 crutch_length=args.crutch_length)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.viewer.launch(model, data)
    return 0
