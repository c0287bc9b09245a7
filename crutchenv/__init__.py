"""crutchenv: the MuJoCo world of crutchgait.

Importing it builds (on first use) and loads the C plugin library, so any
crutch-gait MJCF can be compiled afterwards.  Main entry points:

- :func:`load_model` -- the compiled MuJoCo model for an SCI level and body.
- :func:`model_parameters` -- every parameter of a compiled model.
"""

import os

# Headless by default: mujoco reads MUJOCO_GL at import, so set it before.
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

from . import plugins  # noqa: E402
from .model import (ACTUATORS, JOINTS, MUSCLES, SITES, load_model, load_spec,
                    model_parameters, mjcf_path, plugin_outputs)

plugins.load()

__all__ = ["ACTUATORS", "JOINTS", "MUSCLES", "SITES", "load_model", "load_spec",
           "model_parameters", "mjcf_path", "plugin_outputs", "plugins"]
__version__ = "0.1.0"
