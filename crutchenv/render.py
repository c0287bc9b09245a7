"""Headless rendering of the crutch-gait model: frames, videos and backends.

MuJoCo renders offscreen through an OpenGL platform chosen by the environment
variable ``MUJOCO_GL``, which it reads once, at ``import mujoco``:

- ``egl`` (the default that ``import crutchenv`` sets when there is no display)
  works with a GPU driver or with Mesa's software rasterizer (llvmpipe); on
  Debian/Ubuntu it needs ``libegl1 libgl1-mesa-dri libgbm1``;
- ``osmesa`` (pure software, slower) needs ``libosmesa6``.

Because the variable is read at import, a process cannot switch backends: a
fallback means probing each backend in a subprocess (:func:`probe_backend`) and
telling the user which ``MUJOCO_GL`` to set.  :func:`check_backend` does that
and raises :class:`RenderError` with the packages to install.

Pictures (:func:`render_frames`): a side view (x forward to the right, z up)
from a camera that follows the hip horizontally at a fixed height, the ground
with distance marks every 0.5 m (labelled every 1 m), optional ground-reaction
force arrows at the foot and the crutch tip (default 1 m per body weight) and
an optional caption.  Videos (:func:`write_video`): h264, yuv420p, even frame
sizes, written atomically through the ffmpeg bundled with ``imageio-ffmpeg``.
:func:`render_solution_video` plays back an optimized gait cycle
(:class:`crutchenv.solution.Solution`) kinematically.

Units: SI (m, N, s); angles in rad; forces [Fx, Fz] with z up.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from . import model as _model
from .atomic import replacing
from .solution import Solution

BACKENDS = ("egl", "osmesa")
DEBIAN_PACKAGES = {"egl": "libegl1 libgl1-mesa-dri libgbm1", "osmesa": "libosmesa6"}
IMAGEIO_FFMPEG_SPEC = "imageio-ffmpeg>=0.5,<0.8"
MAX_SIZE = 4096       # px, largest frame side accepted
MIN_SIZE = 16         # px, smallest frame side accepted
GRF_SCALE = 1.0       # m of arrow per body weight
MARK_SPACING = 0.5    # m between distance marks on the ground (every 2nd labelled)
# render presets: "fast" (the default: >= 60 fps at 640x480 on 2 CPU cores without a
# GPU) and "high" (4x MSAA and shadows, about 4x slower in software)
QUALITY = {"fast": {"shadows": False, "samples": 0},
           "high": {"shadows": True, "samples": 4}}

# colours (RGBA, 0..1)
FOOT_RGBA = (0.85, 0.15, 0.15, 1.0)
TIP_RGBA = (0.55, 0.20, 0.80, 1.0)
MARK_RGBA = (0.15, 0.15, 0.15, 1.0)
HALF_MARK_RGBA = (0.45, 0.45, 0.45, 1.0)
BACKDROP_RGBA = (0.40, 0.50, 0.62, 1.0)
BACKDROP_Y = 9.0      # m behind the walkway (x axis), a sky-coloured wall


class RenderError(RuntimeError):
    """Rendering or video encoding cannot work here; the message says how to fix it."""


# ============================================================================ backends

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


# ============================================================================ frames

def _check_size(width: int, height: int) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
            raise ValueError(f"{name} must be an integer number of pixels, got {v!r}")
        if not MIN_SIZE <= v <= MAX_SIZE:
            raise ValueError(f"{name} must be between {MIN_SIZE} and {MAX_SIZE} px, got {v}")
    return int(width), int(height)


def even_size(width: int, height: int) -> tuple[int, int, str | None]:
    """Round odd frame sizes down to even ones (h264/yuv420p needs even sizes).

    Returns ``(width, height, note)``; ``note`` says what changed, or None.
    """
    w, h = width - width % 2, height - height % 2
    if (w, h) == (width, height):
        return w, h, None
    return w, h, (f"frame size {width}x{height} has an odd side; h264 with yuv420p "
                  f"(what players accept) needs even sizes: using {w}x{h}")


def _model_scale(model: mujoco.MjModel) -> float:
    """Body size relative to the 1.80 m reference (hip height at qpos0 / 0.94 m)."""
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    z = float(model.body_pos[b, 2]) if b >= 0 else 0.94
    return z / 0.94 if z > 0 else 1.0


def follow_camera(model: mujoco.MjModel, hip_x: float,
                  cam: mujoco.MjvCamera | None = None) -> mujoco.MjvCamera:
    """The default side-view camera: looks along +y at the hip's x, fixed height.

    Frames about 3.5 m of ground (scaled with body size), slightly from above
    (elevation -6 deg) so that the distance marks on the ground are visible.
    """
    s = _model_scale(model)
    cam = cam or mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (hip_x, 0.0, 0.80 * s)
    cam.distance = 3.3 * s
    cam.azimuth = 90.0
    cam.elevation = -6.0
    return cam


def _add_geom(scene: mujoco.MjvScene, gtype, size, pos, rgba, mat=None,
              emission: float = 0.0) -> mujoco.MjvGeom | None:
    """Append a decor geom to the scene (None if the scene is full)."""
    if scene.ngeom >= scene.maxgeom:
        return None
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, gtype, np.asarray(size, float), np.asarray(pos, float),
                        np.eye(3).ravel() if mat is None else np.asarray(mat, float).ravel(),
                        np.asarray(rgba, np.float32))
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    g.emission = emission
    g.specular = 0.0
    scene.ngeom += 1
    return g


def _add_arrow(scene: mujoco.MjvScene, start, end, width: float, rgba) -> None:
    g = _add_geom(scene, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), rgba)
    if g is not None:
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, width,
                             np.asarray(start, float), np.asarray(end, float))


def _add_ground_decor(scene: mujoco.MjvScene, center_x: float, half_span: float,
                      s: float) -> list[float]:
    """Distance marks across the walkway and a backdrop; returns the mark x (m)."""
    _add_geom(scene, mujoco.mjtGeom.mjGEOM_BOX, (60.0 * s, 0.01, 8.0 * s),
              (center_x, BACKDROP_Y * s, 6.0 * s), BACKDROP_RGBA)
    k0 = math.floor((center_x - half_span) / MARK_SPACING)
    k1 = math.ceil((center_x + half_span) / MARK_SPACING)
    marks = []
    for k in range(k0, k1 + 1):
        x = k * MARK_SPACING
        whole = abs(x - round(x)) < 1e-9
        _add_geom(scene, mujoco.mjtGeom.mjGEOM_BOX,
                  (0.008 if whole else 0.004, 0.5 * s, 0.001),
                  (x, 0.0, 0.001), MARK_RGBA if whole else HALF_MARK_RGBA)
        if whole:
            marks.append(x)
    return marks


def _clip_at_backdrop(scene: mujoco.MjvScene, s: float) -> None:
    """Move the far clipping plane just behind the backdrop (side view only).

    Nothing beyond it is visible, and the infinite floor plane's far part is
    most of a software rasterizer's work: this saves about a quarter of it.
    """
    for cam in scene.camera:
        far = BACKDROP_Y * s - float(cam.pos[1]) + 2.0 * s
        if cam.frustum_near < far < cam.frustum_far:
            cam.frustum_far = far


def _project(scene: mujoco.MjvScene, points: np.ndarray, width: int,
             height: int) -> np.ndarray:
    """Pixel coordinates (u right, v down) of world points (n, 3); NaN behind."""
    cam = scene.camera[0]
    fwd, up = np.asarray(cam.forward, float), np.asarray(cam.up, float)
    right = np.cross(fwd, up)
    rel = np.atleast_2d(points) - np.asarray(cam.pos, float)
    zc = rel @ fwd
    near, top, bottom = cam.frustum_near, cam.frustum_top, cam.frustum_bottom
    half_h = 0.5 * (top - bottom)
    half_w = cam.frustum_width if cam.frustum_width > 0 else half_h * width / height
    with np.errstate(divide="ignore", invalid="ignore"):
        xn = (rel @ right) * near / zc
        yn = (rel @ up) * near / zc
    u = width * (0.5 + (xn - cam.frustum_center) / (2 * half_w))
    v = height * (top - yn) / (top - bottom)
    uv = np.column_stack([u, v])
    uv[zc <= 0] = np.nan
    return uv


_FONTS: dict = {}
_SPRITES: dict = {}


def _font(size: int):
    """A PIL font of about ``size`` px (scalable default font, else the bitmap one)."""
    if size not in _FONTS:
        from PIL import ImageFont
        try:
            _FONTS[size] = ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1: bitmap font only
            _FONTS[size] = ImageFont.load_default()
    return _FONTS[size]


def _line_height(size: int) -> int:
    font = _font(size)
    try:
        ascent, descent = font.getmetrics()
        return int(ascent + descent)
    except AttributeError:
        return int(font.getbbox("Ag")[3]) + 1


def _sprite(text: str, size: int) -> np.ndarray:
    """Coverage (h, w) float32 in 0..1 of one line of text (cached: text is
    drawn with PIL once, then blended with numpy on every frame)."""
    key = (text, size)
    sprite = _SPRITES.get(key)
    if sprite is None:
        from PIL import Image, ImageDraw
        font = _font(size)
        probe = ImageDraw.Draw(Image.new("L", (1, 1)))
        width = max(1, math.ceil(probe.textlength(text, font=font)) + 2)
        img = Image.new("L", (width, _line_height(size)))
        ImageDraw.Draw(img).text((0, 0), text, fill=255, font=font)
        sprite = np.asarray(img, np.float32) / 255.0
        if len(_SPRITES) > 2000:
            _SPRITES.clear()
        _SPRITES[key] = sprite
    return sprite


def _blend(img: np.ndarray, alpha, x: int, y: int, rgb) -> None:
    """Blend colour ``rgb`` into ``img`` at (x, y) with coverage ``alpha`` (h, w)
    or a scalar over a (h, w) box given as ``alpha = (h, w, a)``; clipped."""
    if isinstance(alpha, tuple):
        h, w, a = alpha
    else:
        h, w = alpha.shape
        a = None
    H, W = img.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, W), min(y + h, H)
    if x0 >= x1 or y0 >= y1:
        return
    region = img[y0:y1, x0:x1].astype(np.float32)
    cov = a if a is not None else alpha[y0 - y:y1 - y, x0 - x:x1 - x, None]
    img[y0:y1, x0:x1] = (region + cov * (np.asarray(rgb, np.float32) - region)).astype(np.uint8)


def _draw_text(img: np.ndarray, caption: str | None, labels: Sequence[tuple[float, float, str]],
               legend: Sequence[tuple[str, tuple | None]] = ()) -> np.ndarray:
    """Draw the caption (top left, on a translucent box), ground labels and a
    legend (bottom left) into ``img`` (modified in place and returned)."""
    h, w = img.shape[:2]
    size = max(9, round(h / 30))
    line_h = _line_height(size)
    black = (0, 0, 0)
    for u, v, text in labels:
        if np.isfinite(u) and np.isfinite(v) and 0 <= u < w and 0 <= v < h:
            sp = _sprite(text, size)
            _blend(img, sp, int(u - sp.shape[1] / 2), int(v + 2), (20, 20, 20))
    if caption:
        lines = [_sprite(t, size) for t in caption.split("\n")]
        pad = max(2, size // 4)
        box_w = max(sp.shape[1] for sp in lines) + 2 * pad
        box_h = len(lines) * (line_h + 2) + 2 * pad
        _blend(img, (box_h, box_w, 0.75), 0, 0, (255, 255, 255))
        for k, sp in enumerate(lines):
            _blend(img, sp, pad, pad + k * (line_h + 2), black)
    if legend:
        y, x = h - line_h - 4, 4
        for text, rgba in legend:
            if rgba is not None:
                colour = tuple(int(255 * c) for c in rgba[:3])
                _blend(img, (5, size, 1.0), x, y + line_h // 2 - 2, colour)
                x += size + 3
            sp = _sprite(text, size)
            _blend(img, sp, x, y, black)
            x += sp.shape[1] + 8
    return img


def _grf_arrays(grf, n_frames: int) -> dict[str, np.ndarray]:
    """Normalize ``grf`` to {site: (F, 2) [Fx, Fz] in N}."""
    if grf is None:
        return {}
    if isinstance(grf, Mapping):
        out = {}
        for key, val in grf.items():
            site = key[4:] if key.startswith("grf_") else key
            if site not in _model.SITES:
                raise ValueError(f"grf: unknown contact site {key!r}; use {_model.SITES}")
            out[site] = np.asarray(val, float).reshape(n_frames, 2)
        return out
    arr = np.asarray(grf, float)
    if arr.shape != (n_frames, len(_model.SITES), 2):
        raise ValueError(f"grf must be a {{site: (F, 2)}} mapping or an array of shape "
                         f"(F, {len(_model.SITES)}, 2) = (frames, {_model.SITES}, [Fx, Fz]); "
                         f"got shape {arr.shape}")
    return {site: arr[:, k] for k, site in enumerate(_model.SITES)}


def _captions(caption, n_frames: int) -> list[str | None]:
    if caption is None or isinstance(caption, str):
        return [caption] * n_frames
    if callable(caption):
        return [caption(k) for k in range(n_frames)]
    caps = list(caption)
    if len(caps) != n_frames:
        raise ValueError(f"caption: got {len(caps)} captions for {n_frames} frames")
    return caps


def _camera_for(model, camera):
    """(camera argument for update_scene, follow?)."""
    if camera is None:
        return follow_camera(model, 0.0), True
    if isinstance(camera, (str, int, np.integer)):
        if isinstance(camera, str) and mujoco.mj_name2id(
                model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"the model has no camera {camera!r}")
        return camera, False
    if isinstance(camera, mujoco.MjvCamera):
        return camera, False
    raise ValueError(f"camera must be None (follow the hip), a camera name/index or a "
                     f"mujoco.MjvCamera, got {type(camera).__name__}")


def iter_frames(model: mujoco.MjModel, qpos_frames, width: int = 640, height: int = 480,
                camera=None, grf=None, caption=None, *, marks: bool = True,
                shadows: bool = False, samples: int | None = 0,
                grf_scale: float = GRF_SCALE) -> Iterator[np.ndarray]:
    """Yield one (H, W, 3) uint8 image per pose; arguments as :func:`render_frames`.

    A generator, so frames can be encoded while the next ones render.
    """
    width, height = _check_size(width, height)
    qpos_frames = np.asarray(qpos_frames, float)
    if qpos_frames.ndim != 2 or qpos_frames.shape[1] != model.nq:
        raise ValueError(f"qpos_frames must have shape (F, {model.nq}), got {qpos_frames.shape}")
    if not np.isfinite(qpos_frames).all():
        raise ValueError("qpos_frames contains NaN or inf")
    n = qpos_frames.shape[0]
    forces = _grf_arrays(grf, n)
    caps = _captions(caption, n)
    cam, follow = _camera_for(model, camera)
    s = _model_scale(model)
    weight = mujoco.mj_getTotalmass(model) * float(np.linalg.norm(model.opt.gravity))
    site_ids = {k: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, k) for k in forces}
    colours = {"foot": FOOT_RGBA, "crutch_tip": TIP_RGBA}
    legend = [("GRF foot", FOOT_RGBA), ("GRF crutch", TIP_RGBA),
              (f"(1 m = {1 / grf_scale:g} body weight)", None)] if forces else []
    data = mujoco.MjData(model)
    renderer = _make_renderer(model, width, height, samples)
    try:
        for k in range(n):
            data.qpos[:] = qpos_frames[k]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            mujoco.mj_camlight(model, data)
            if follow:
                follow_camera(model, float(data.qpos[0]), cam)
            renderer.update_scene(data, camera=cam)
            scene = renderer.scene
            scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
            if follow and marks:
                _clip_at_backdrop(scene, s)
            labels = []
            if marks:
                center = float(scene.camera[0].pos[0])
                xs = _add_ground_decor(scene, center, 4.0 * s, s)
                pts = np.array([[x, -0.5 * s, 0.0] for x in xs]).reshape(-1, 3)
                uv = _project(scene, pts, width, height)
                labels = [(u, v, f"{x:g} m") for (u, v), x in zip(uv, xs)]
            for site, f in forces.items():
                vec = np.array([f[k, 0], 0.0, f[k, 1]]) / weight * grf_scale
                length = float(np.linalg.norm(vec))
                if length < 0.02 * grf_scale:
                    continue
                vec *= min(1.0, 3.0 * grf_scale / length)  # clip absurd spikes at 3 BW
                start = data.site_xpos[site_ids[site]] + (0.0, -0.15 * s, 0.0)
                _add_arrow(scene, start, start + vec, 0.018 * s, colours.get(site, FOOT_RGBA))
            img = renderer.render()
            if caps[k] or labels or legend:
                img = _draw_text(img, caps[k], labels, legend)
            yield img
    finally:
        renderer.close()


def render_frames(model: mujoco.MjModel, qpos_frames, width: int = 640, height: int = 480,
                  camera=None, grf=None, caption=None, **kwargs) -> np.ndarray:
    """Render poses of the crutch-gait model to images.

    Args:
        model: the compiled model (``crutchenv.load_model``).
        qpos_frames: (F, nq) poses, qpos = [root_x, root_z (m), trunk, hip,
            shoulder (rad)].
        width, height: frame size in px (16..4096; even sizes for h264 video).
        camera: None (default) for a side view that follows the hip
            horizontally at a fixed height; a model camera name/index (e.g.
            ``"side"``); or a ``mujoco.MjvCamera`` used as given.
        grf: optional ground reaction forces drawn as arrows from the foot
            and crutch tip: a mapping ``{"foot": (F, 2), "crutch_tip": (F, 2)}``
            of [Fx, Fz] in N (keys may carry the ``grf_`` prefix of
            :func:`crutchenv.plugin_outputs`), or an array (F, 2, 2) in
            :data:`crutchenv.SITES` order.  Scaled ``grf_scale`` m (1) per
            body weight, clipped at 3 body weights.
        caption: None, one string for all frames, a sequence of F strings or a
            function ``frame index -> str``; drawn top left (multi-line ok).
        marks: draw the distance marks (every 0.5 m, labelled every 1 m) and a
            sky backdrop (default True).
        shadows: cast shadows (default False).
        samples: multisample anti-aliasing samples (default 0; None keeps the
            model's ``offsamples``, 4).  On a software GL (llvmpipe) 4x MSAA
            and shadows each cost about 2x; :data:`QUALITY` has presets.

    Returns:
        (F, height, width, 3) uint8 array.

    Raises:
        RenderError: no OpenGL backend works (the message says what to install).
        ValueError: bad arguments.
    """
    frames = list(iter_frames(model, qpos_frames, width, height, camera, grf, caption,
                              **kwargs))
    if not frames:
        return np.zeros((0, height, width, 3), np.uint8)
    return np.stack(frames)


# ============================================================================ video

def find_ffmpeg() -> str:
    """Path of the ffmpeg to encode with: imageio-ffmpeg's, else one on PATH.

    Raises RenderError naming what to install if there is none.
    """
    fix = (f"install the bundled one with `pip install '{IMAGEIO_FFMPEG_SPEC}'` "
           "(or a system ffmpeg: `sudo apt-get install ffmpeg`)")
    try:
        import imageio_ffmpeg
    except ImportError:
        exe = shutil.which("ffmpeg")
        if exe:
            return exe
        raise RenderError(f"ffmpeg is needed to write videos and none was found: {fix}") \
            from None
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as exc:
        raise RenderError(f"imageio-ffmpeg found no ffmpeg ({exc}): {fix}") from exc
    if not (exe and (os.path.isfile(exe) or shutil.which(exe))):
        raise RenderError(f"the ffmpeg that imageio-ffmpeg names ({exe!r}) does not exist "
                          f"(is IMAGEIO_FFMPEG_EXE set to a wrong path?): {fix}")
    return exe


def _peek(frames) -> tuple[np.ndarray, Iterator[np.ndarray]]:
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise ValueError("write_video: no frames to write") from None

    def chain():
        yield first
        yield from it
    return np.asarray(first), chain()


def write_video(path, frames: Iterable[np.ndarray], fps: float, *, codec: str = "h264",
                crf: float | None = 20, preset: str | None = "veryfast") -> Path:
    """Encode RGB frames to a video file atomically (h264, yuv420p by default).

    Args:
        path: output file; its extension picks the container (``.mp4``).
            Parent folders are created.
        frames: an (F, H, W, 3) uint8 array or an iterable of (H, W, 3) uint8
            images (e.g. :func:`iter_frames`: encoding overlaps rendering).
            H and W must be even (see :func:`even_size`).
        fps: frames per second of the video (> 0).
        codec: ffmpeg encoder name (default h264 = libx264).
        crf: constant rate factor (quality; lower is better, default 20).
        preset: x264 speed preset (default veryfast: ~2.5x faster than
            ffmpeg's medium at about the same size for these simple scenes;
            None for ffmpeg's default; ignored for other codecs).

    The video is written to a temporary file in the same folder and renamed
    into place only when ffmpeg succeeded: a failure (encoder error, an
    exception from ``frames``, Ctrl-C) never leaves a half-written video and
    keeps an existing file at ``path``.  Returns the path.

    Raises:
        ValueError: no frames, odd or inconsistent sizes, bad fps/path.
        RenderError: ffmpeg is missing or failed (the message has its output).
    """
    import mediapy
    path = Path(path)
    if not path.suffix:
        raise ValueError(f"{path}: give the video file an extension, e.g. .mp4")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    first, frames = _peek(frames)
    if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
        raise ValueError(f"frames must be (H, W, 3) uint8 RGB images, got shape "
                         f"{first.shape} dtype {first.dtype}")
    h, w = first.shape[:2]
    if h % 2 or w % 2:
        w2, h2, _ = even_size(w, h)
        raise ValueError(f"frame size {w}x{h} has an odd side: h264 with yuv420p needs even "
                         f"sizes; render at {w2}x{h2} instead")
    mediapy.set_ffmpeg(find_ffmpeg())
    extra = ["-preset", preset] if preset and codec in ("h264", "libx264") else []
    with replacing(path) as tmp:
        _encode(mediapy, tmp, frames, (h, w), fps, codec, crf, extra)
    return path


def _encode(mediapy, tmp: Path, frames, shape, fps, codec, crf, extra) -> None:
    """Feed frames to ffmpeg; RenderError with ffmpeg's message on failure."""
    writer = mediapy.VideoWriter(tmp, shape, codec=codec, fps=float(fps), crf=crf,
                                 encoded_format="yuv420p", ffmpeg_args=extra)
    try:
        writer.__enter__()
    except RuntimeError as exc:
        raise RenderError(f"ffmpeg could not start encoding {tmp.suffix} with codec "
                          f"{codec!r}: {exc}") from exc
    try:
        for k, frame in enumerate(frames):
            frame = np.asarray(frame)
            if frame.shape != (*shape, 3) or frame.dtype != np.uint8:
                raise ValueError(f"frame {k} has shape {frame.shape} dtype {frame.dtype}; "
                                 f"expected {(*shape, 3)} uint8 like the first frame")
            writer.add_image(frame)
    except (BrokenPipeError, RuntimeError) as exc:
        try:
            writer.close()
        except RuntimeError as closed:
            exc = closed
        raise RenderError(f"ffmpeg failed while encoding (codec {codec!r}): {exc}") from exc
    except BaseException:
        try:
            writer.close()
        except Exception:
            pass
        raise
    try:
        writer.close()
    except RuntimeError as exc:
        raise RenderError(f"ffmpeg failed to encode the video (codec {codec!r}): {exc}") \
            from exc


# ============================================================================ solutions

@dataclass
class Playback:
    """Per-frame data of a kinematic playback of a solution (F frames).

    ``time`` is solution time (s) since the start of the first cycle;
    ``cycle`` the cycle index; ``phase`` the phase name; ``qpos``/``qvel``/
    ``act`` the interpolated states (root_x shifted by the stride per cycle);
    ``grf`` {site: (F, 2) [Fx, Fz] N} from the contact plugin at those states.
    """

    time: np.ndarray
    cycle: np.ndarray
    phase: list[str]
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    grf: dict[str, np.ndarray] = field(default_factory=dict)
    fps: float = 30.0
    slowmo: float = 1.0

    def __len__(self) -> int:
        return int(self.time.shape[0])


def _interp_columns(t: np.ndarray, values: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of ``values`` (N, k) at times ``tq``."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    w = ((tq - t[i]) / (t[i + 1] - t[i]))[:, None]
    return (1 - w) * values[i] + w * values[i + 1]


def solution_frames(solution: Solution, model: mujoco.MjModel, fps: float,
                    cycles: float = 1, slowmo: float = 1.0) -> Playback:
    """Poses to render a solution at ``fps`` video frames per second.

    Kinematic playback: states are interpolated linearly between the nodes at
    the frame times ``k / (fps * slowmo)`` (solution time; ``slowmo`` > 1 is
    slow motion), for ``cycles`` gait cycles (may be fractional).  The gait
    is periodic in everything but root_x, which is shifted by the stride
    each cycle.  Ground reaction forces come from the contact plugin after
    ``mj_forward`` at each interpolated state (qpos, qvel, act).
    """
    for name, v in (("fps", fps), ("cycles", cycles), ("slowmo", slowmo)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    T = solution.cycle_time
    n = max(1, int(round(cycles * T * slowmo * fps)))
    tq = np.arange(n) / (fps * slowmo)
    cyc = np.floor(tq / T + 1e-12).astype(int)
    local = np.clip(tq - cyc * T, 0.0, T)
    x = _interp_columns(solution.t, solution.x, local)
    nq, nv = 5, 5
    qpos = x[:, :nq].copy()
    qpos[:, 0] += cyc * solution.stride_length
    qvel, act = x[:, nq:nq + nv], x[:, nq + nv:]
    phase_idx = np.atleast_1d(solution.phase_of_time(local))
    phases = [solution.phase_names[int(k)] for k in phase_idx]
    grf = _playback_grf(model, qpos, qvel, act)
    return Playback(time=tq, cycle=cyc, phase=phases, qpos=qpos, qvel=qvel, act=act,
                    grf=grf, fps=float(fps), slowmo=float(slowmo))


def _playback_grf(model, qpos, qvel, act) -> dict[str, np.ndarray]:
    """Contact-plugin forces {site: (F, 2)} at each state (N)."""
    data = mujoco.MjData(model)
    out = {site: np.zeros((qpos.shape[0], 2)) for site in _model.SITES}
    for k in range(qpos.shape[0]):
        data.qpos[:] = qpos[k]
        data.qvel[:] = qvel[k]
        if model.na == act.shape[1]:
            data.act[:] = act[k]
        mujoco.mj_forward(model, data)
        res = _model.plugin_outputs(model, data)
        for site in _model.SITES:
            out[site][k] = res[f"grf_{site}"]
    return out




def model_for(solution: Solution) -> mujoco.MjModel:
    """``load_model`` with the model options stored in ``solution.options``.

    Uses the keys sci, hip_strength, mass, height, crutch_length (missing
    ones keep their defaults).  Warns if the compiled model's parameters
    differ from the ones the solution was solved with.
    """
    model = _model.load_model_for(solution)
    if solution.model_params:
        try:
            solution.check_model(_model.model_parameters(model))
        except ValueError as exc:
            warnings.warn(f"rendering on a model that differs from the solution's: {exc}",
                          stacklevel=2)
    return model


def _pretty(name: str) -> str:
    return name.replace("_", " ")


def solution_caption(solution: Solution, playback: Playback) -> list[str]:
    """Per-frame caption: case header, then time, cycle percent and phase."""
    opts = solution.options
    head = []
    if opts.get("sci"):
        head.append(f"{opts['sci']} SCI")
    head.append(f"{solution.speed:.2f} m/s")
    head.append(f"stride {solution.stride_length:.2f} m")
    if playback.slowmo != 1:
        head.append(f"slow motion x{playback.slowmo:g}")
    header = "  |  ".join(head)
    T = solution.cycle_time
    caps = []
    for t, c, ph in zip(playback.time, playback.cycle, playback.phase):
        pct = 100.0 * (t - c * T) / T
        caps.append(f"{header}\nt = {t:5.2f} s   cycle {c + 1}  {pct:3.0f}%   {_pretty(ph)}")
    return caps


def render_solution_video(solution, path, model: mujoco.MjModel | None = None,
                          cycles: float = 2, fps: float = 30, width: int = 640,
                          height: int = 480, slowmo: float = 1.0, grf: bool = True,
                          caption: bool = True, **render_kwargs) -> Path:
    """Render a headless video of a solution's gait (kinematic playback).

    Args:
        solution: a :class:`~crutchenv.solution.Solution` or the path of a
            solution file.
        path: output video (``.mp4``), written atomically.
        model: the model to render on; default ``load_model`` with the
            model options of ``solution.options`` (:func:`model_for`).
        cycles: number of gait cycles (default 2; fractions allowed).
        fps: video frame rate.  width, height: frame size in px; odd sizes
            are rounded down to even ones with a warning.
        slowmo: slow-motion factor (2 = half speed).
        grf: draw ground-reaction-force arrows.  caption: draw the caption.
        render_kwargs: passed to :func:`iter_frames` (camera, shadows, ...).

    Returns the path written.  Raises RenderError if no rendering backend or
    no ffmpeg works (the message says what to install).
    """
    if not isinstance(solution, Solution):
        solution = Solution.load(solution)
    width, height, note = even_size(*_check_size(width, height))
    if note:
        warnings.warn(note, stacklevel=2)
    model = model if model is not None else model_for(solution)
    play = solution_frames(solution, model, fps, cycles, slowmo)
    frames = iter_frames(model, play.qpos, width, height,
                         grf=play.grf if grf else None,
                         caption=solution_caption(solution, play) if caption else None,
                         **render_kwargs)
    return write_video(path, frames, fps)
