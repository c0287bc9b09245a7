"""Open the crutch-gait model in MuJoCo's interactive viewer, plugins loaded.

Needs a display (X11/Wayland).  Example:
    crutchgait view --sci high --crutch-length 1.35
"""

from __future__ import annotations

from .body_args import add_body_arguments, body_from_args


def add_arguments(parser) -> None:
    add_body_arguments(parser)


def run(args) -> int:
    import os
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError("no display: the interactive viewer needs X11 or Wayland. "
                           "On a headless machine use 'crutchgait video' instead.")
    import mujoco
    import mujoco.viewer

    import crutchenv
    model = crutchenv.load_model(body_from_args(args))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.viewer.launch(model, data)
    return 0
