"""The OpenGL backend MuJoCo renders offscreen through, and its errors.

MuJoCo renders offscreen through an OpenGL platform chosen by the environment
variable ``MUJOCO_GL``, which it reads once, at ``import mujoco``:

- ``egl`` (the default that ``import crutchenv`` sets when there is no display)
  works with a GPU driver or with Mesa's software rasterizer (llvmpipe); on
  Debian/Ubuntu it needs ``libegl1 libgl1-mesa-dri libgbm1``;
- ``osmesa`` (pure software, slower) needs ``libosmesa6``.

Because the variable is read at import, a process cannot switch backends: a
fallback means probing each backend in a subprocess (:func:`probe_backend`) and
telling the user which ``MUJOCO_GL`` to set.  :func:`check_backend` does that
and raises :class:`RenderError` with the packages to install;
:func:`_make_renderer` makes the offscreen context the scene is drawn in.
"""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco

BACKENDS = ("egl", "osmesa")
DEBIAN_PACKAGES = {"egl": "libegl1 libgl1-mesa-dri libgbm1", "osmesa": "libosmesa6"}


class RenderError(RuntimeError):
    """Rendering or video encoding cannot work here; the message says how to fix it."""


_PROBE_CODE = r"""
import sys
import mujoco
xml = ('<mujoco><visual><global offwidth="32" offheight="32"/></visual><worldbody>'
       '<light pos="0 0 3"/><geom type="box" size="1 1 1" rgba="1 1 1 1"/>'
       '</worldbody></mujoco>')
m = mujoco.MjModel.from_xml_string(xml)
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 32, 32)
cam = mujoco.MjvCamera()
cam.lookat[:] = 0, 0, 0
cam.distance = 6
r.update_scene(d, camera=cam)
img = r.render()
info = ''
try:
    from OpenGL import GL
    info = GL.glGetString(GL.GL_RENDERER).decode(errors='replace')
except Exception:
    pass
r.close()
if img.max() == 0:
    sys.exit('rendered an all-black image')
print('CRUTCHGAIT_PROBE_OK', info)
"""


def _diagnose(backend: str, text: str) -> str:
    """A one-paragraph explanation and fix for a failed render with ``backend``.

    ``text`` is the error output (traceback) of the failed attempt.
    """
    last = next((ln.strip() for ln in reversed(text.strip().splitlines()) if ln.strip()), "")
    egl_pkgs, osm_pkgs = DEBIAN_PACKAGES["egl"], DEBIAN_PACKAGES["osmesa"]
    if "invalid value for environment variable MUJOCO_GL" in text:
        return (f"MUJOCO_GL={backend!r} is not a rendering backend mujoco knows; "
                "unset it (crutchgait then uses egl when there is no display) or set "
                "MUJOCO_GL=egl or MUJOCO_GL=osmesa")
    if backend == "egl":
        if "eglQueryString" in text or "libEGL" in text:
            return (f"the EGL library (libEGL/glvnd) is missing: install it, e.g. "
                    f"`sudo apt-get install {egl_pkgs}` (Debian/Ubuntu), or use "
                    f"MUJOCO_GL=osmesa with `{osm_pkgs}`")
        if "EGL" in text:
            return (f"no EGL display could be initialized (Mesa's EGL/DRI/gbm drivers or a "
                    f"GPU driver are missing): `sudo apt-get install {egl_pkgs}` "
                    f"(Debian/Ubuntu), or use MUJOCO_GL=osmesa with `{osm_pkgs}`. Error: {last}")
    if backend == "osmesa":
        if "glGetError" in text or "OSMesa" in text or "osmesa" in text.lower():
            return (f"the OSMesa library is missing: `sudo apt-get install {osm_pkgs}` "
                    f"(Debian/Ubuntu), or use MUJOCO_GL=egl with `{egl_pkgs}`")
    if "OpenGL platform library has not been loaded" in text or backend in ("", "glfw"):
        return ("no OpenGL context could be made (MUJOCO_GL is unset or glfw and there is "
                "no usable display): set MUJOCO_GL=egl (needs "
                f"`{egl_pkgs}`) or MUJOCO_GL=osmesa (needs `{osm_pkgs}`)")
    if "all-black" in text:
        return (f"MUJOCO_GL={backend} renders only black images: the GL driver is broken; "
                "try the other backend (egl/osmesa)")
    return f"rendering with MUJOCO_GL={backend} failed: {last}"


def probe_backend(name: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Try to render one small image with ``MUJOCO_GL=name`` in a subprocess.

    Returns ``(ok, message)``: on success the message names the GL renderer
    (e.g. ``llvmpipe``); on failure it explains what is missing and which
    Debian packages to install.  Never raises for a broken backend.
    """
    env = dict(os.environ, MUJOCO_GL=name)
    if name in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = name
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE_CODE], env=env,
                             capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, (f"MUJOCO_GL={name}: the probe hung for {timeout:.0f} s (a GL driver "
                       "that blocks); try the other backend")
    out = res.stdout + "\n" + res.stderr
    if res.returncode == 0 and "CRUTCHGAIT_PROBE_OK" in res.stdout:
        info = res.stdout.split("CRUTCHGAIT_PROBE_OK", 1)[1].strip()
        return True, f"MUJOCO_GL={name} renders" + (f" ({info})" if info else "")
    return False, f"MUJOCO_GL={name} fails: {_diagnose(name, out)}"


def current_backend() -> str:
    """The ``MUJOCO_GL`` value this process uses ('' if unset)."""
    return os.environ.get("MUJOCO_GL", "").strip()


def _tiny_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(
        '<mujoco><visual><global offwidth="16" offheight="16"/></visual>'
        '<worldbody><geom size="0.1"/></worldbody></mujoco>')


def _import_error() -> str | None:
    """The error of ``import mujoco`` under the requested MUJOCO_GL, if it failed.

    crutchenv then imports mujoco with rendering disabled (so that simulation
    and optimization still work) and records the error.
    """
    import crutchenv
    return getattr(crutchenv, "GL_IMPORT_ERROR", None)


def backend_error_message(error: BaseException | str | None = None) -> str:
    """Explain why this process cannot render and what to do (probes alternatives)."""
    backend = current_backend()
    text = _import_error() or (error if isinstance(error, str) else
                               f"{type(error).__name__}: {error}" if error else "")
    lines = [f"cannot render with MUJOCO_GL={backend or '(unset)'}: "
             f"{_diagnose(backend, text)}."]
    working = []
    for name in BACKENDS:
        if name == backend:
            continue
        ok, msg = probe_backend(name)
        if ok:
            working.append(name)
        lines.append(f"  {msg}.")
    if working:
        lines.append(f"Fix: rerun with MUJOCO_GL={working[0]} set in the environment "
                     f"(MUJOCO_GL is read when mujoco is imported).")
    else:
        lines.append("No backend works here: install "
                     f"`{DEBIAN_PACKAGES['egl']}` (for MUJOCO_GL=egl) or "
                     f"`{DEBIAN_PACKAGES['osmesa']}` (for MUJOCO_GL=osmesa); "
                     "`crutchgait doctor` checks again.")
    return "\n".join(lines)


def check_backend() -> None:
    """Raise :class:`RenderError` (with a fix) unless this process can render.

    Makes one 16x16 offscreen context in-process; on failure it probes the
    other backends in subprocesses to say which ``MUJOCO_GL`` to use.
    """
    _make_renderer(_tiny_model(), 16, 16).close()


def _make_renderer(model: mujoco.MjModel, width: int, height: int,
                   samples: int | None = None) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` of ``width`` x ``height`` px; RenderError with a fix.

    ``samples`` (MSAA samples; None keeps the model's ``offsamples``) and an
    offscreen buffer large enough for the frame are set only while the GL
    context is made; the model is left as it was.
    """
    vis = model.vis
    saved = (vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples)
    vis.global_.offwidth = max(saved[0], width)
    vis.global_.offheight = max(saved[1], height)
    if samples is not None:
        vis.quality.offsamples = int(samples)
    try:
        if _import_error():
            raise RenderError(backend_error_message())
        try:
            return mujoco.Renderer(model, height=height, width=width)
        except RenderError:
            raise
        except Exception as exc:  # ImportError, FatalError, AttributeError, ...
            raise RenderError(backend_error_message(exc)) from exc
    finally:
        vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples = saved
