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

# A broken MUJOCO_GL (unknown value, missing libEGL/libOSMesa) makes `import
# mujoco` itself fail.  Import it with rendering disabled instead, so that
# simulation and optimization still work; crutchenv.render and `crutchgait
# doctor` report GL_IMPORT_ERROR with the fix.
GL_IMPORT_ERROR = None
try:
    import mujoco  # noqa: E402,F401
except (RuntimeError, AttributeError, OSError) as _exc:
    GL_IMPORT_ERROR = f"{type(_exc).__name__}: {_exc}"
    _requested = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: E402,F401
    finally:
        os.environ["MUJOCO_GL"] = _requested

from . import plugins  # noqa: E402
from .model import (ACTUATORS, JOINTS, MUSCLES, SITES, load_model, load_spec,  # noqa: E402
                    model_parameters, mjcf_path, plugin_outputs, plugin_state_layout)

# Build and load the plugin library now, so any crutch-gait MJCF compiles.  If that
# fails (no compiler...), keep the package importable (`crutchgait doctor` must run);
# load_model raises the same PluginError, with the fix, when a model is needed.
PLUGIN_ERROR = None
try:
    plugins.load()
except plugins.PluginError as _exc:
    PLUGIN_ERROR = str(_exc)

__all__ = ["ACTUATORS", "JOINTS", "MUSCLES", "SITES", "load_model", "load_spec",
           "model_parameters", "mjcf_path", "plugin_outputs", "plugin_state_layout", "plugins", "PLUGIN_ERROR"]
__version__ = "0.1.0"
from .registration import register_envs as _register_envs; _register_envs()  # noqa: E402,E702
