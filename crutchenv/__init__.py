"""crutchenv: the MuJoCo world of crutchgait.

Importing it is light: it imports mujoco (headless by default) and numpy, but
builds and loads no plugin and imports no gymnasium.  The C plugin library is
built (first time) and loaded by the first :func:`load_model`; to compile a
crutch-gait MJCF by hand, or to step a model unpickled or read from an MJB file
in a fresh process (MuJoCo crashes on a model whose plugins are not loaded),
call :func:`crutchenv.plugins.load` first.
``CrutchGait-v0`` is registered with Gymnasium by a string entry point (see
:mod:`crutchenv.registration`).  Main entry points:

- :class:`Body` -- who walks on what: SCI level or hip strengths, mass, height,
  crutch length, ground, contact (the one spelling of a model's body).
- :func:`load_model` -- the compiled MuJoCo model of a Body.
- :func:`model_parameters` -- every parameter of a compiled model.
- :func:`show` -- a solution's gait as a video inline in Jupyter (``crutchenv.notebook``).
- :func:`plugin_error` -- None if the plugins build and load, else why not.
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
from .body import Body  # noqa: E402
from .model import (ACTUATORS, JOINTS, MUSCLES, SITES, load_model, load_spec,  # noqa: E402
                    model_parameters, mjcf_path, plugin_outputs, plugin_state_layout)
from .registration import register_when_imported as _register_when_imported  # noqa: E402


def plugin_error() -> str | None:
    """Build (if needed) and load the plugin library; None if that works, else
    the error with its fix (no compiler, ...).  ``crutchgait doctor`` reports
    it; :func:`load_model` raises the same PluginError."""
    return plugins.load_error()


def __getattr__(name: str):
    # PLUGIN_ERROR was a module constant set by loading the plugins at import;
    # the plugins now load on first use, so it is computed when asked for.
    if name == "PLUGIN_ERROR":
        return plugin_error()
    # crutchenv.show without importing the renderer and mediapy at `import crutchenv`
    if name in ("show", "gait_frames"):
        from . import notebook
        return getattr(notebook, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ACTUATORS", "Body", "JOINTS", "MUSCLES", "SITES", "load_model", "load_spec",
           "model_parameters", "mjcf_path", "plugin_error", "plugin_outputs",
           "plugin_state_layout", "plugins"]
__version__ = "0.1.0"


_register_when_imported()
