"""The picture of one pose: camera, scene decor, force arrows and text overlay.

:func:`render_frames` / :func:`iter_frames` draw a side view (x forward to the
right, z up) from a camera that follows the hip horizontally at a fixed height
(:func:`follow_camera`), the ground with distance marks every 0.5 m (labelled
every 1 m) before a sky backdrop, optional ground-reaction force arrows at the
foot and the crutch tip (default 1 m per body weight) and an optional caption
and legend (drawn with PIL, blended with numpy).  :data:`QUALITY` has the
render presets.

Units: SI (m, N, s); angles in rad; forces [Fx, Fz] with z up.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence

import mujoco
import numpy as np

from .. import model as _model
from .backend import _make_renderer

MAX_SIZE = 4096       # px, largest frame side accepted
MIN_SIZE = 16         # px, smallest frame side accepted
GRF_SCALE = 1.0       # m of arrow per body weight
MARK_SPACING = 0.5    # m between distance marks on the ground (every 2nd labelled)
# render presets: "fast" (the default: no anti-aliasing, no shadows) and "high" (4x MSAA
# and shadows, slower on a software GL); frame rates of both: the README and
# benchmarks/bench_render.py
QUALITY = {"fast": {"shadows": False, "samples": 0},
           "high": {"shadows": True, "samples": 4}}

# colours (RGBA, 0..1)
FOOT_RGBA = (0.85, 0.15, 0.15, 1.0)
TIP_RGBA = (0.55, 0.20, 0.80, 1.0)
MARK_RGBA = (0.15, 0.15, 0.15, 1.0)
HALF_MARK_RGBA = (0.45, 0.45, 0.45, 1.0)
BACKDROP_RGBA = (0.40, 0.50, 0.62, 1.0)
BACKDROP_Y = 9.0      # m behind the walkway (x axis), a sky-coloured wall


def _check_size(width: int, height: int) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
            raise ValueError(f"{name} must be an integer number of pixels, got {v!r}")
        if not MIN_SIZE <= v <= MAX_SIZE:
            raise ValueError(f"{name} must be between {MIN_SIZE} and {MAX_SIZE} px, got {v}")
    return int(width), int(height)


def _model_scale(model: mujoco.MjModel) -> float:
    """Body size relative to the 1.80 m reference body: the hip height at qpos0
    over the reference's 0.94 m (docs/model.md, sec. 2.1 and 2.3)."""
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

    Nothing beyond it is visible, and a software rasterizer then does not
    draw the far part of the infinite floor plane.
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


def _distance_marks(scene, s: float, width: int, height: int) -> list:
    """The distance marks and backdrop around the camera, added to the scene
    (:func:`_add_ground_decor`); returns the marks' labels as (u, v, text) in
    image pixels."""
    center = float(scene.camera[0].pos[0])
    xs = _add_ground_decor(scene, center, 4.0 * s, s)
    pts = np.array([[x, -0.5 * s, 0.0] for x in xs]).reshape(-1, 3)
    uv = _project(scene, pts, width, height)
    return [(u, v, f"{x:g} m") for (u, v), x in zip(uv, xs)]


def _add_force_arrow(scene, site_pos, force, weight: float, grf_scale: float, s: float,
                     rgba) -> None:
    """An arrow of the ground force ``force`` ([Fx, Fz], N) from beside the
    contact site, ``grf_scale`` m per body weight ``weight`` (N): none below
    2% of a body weight, clipped at 3 body weights."""
    vec = np.array([force[0], 0.0, force[1]]) / weight * grf_scale
    length = float(np.linalg.norm(vec))
    if length < 0.02 * grf_scale:
        return
    vec *= min(1.0, 3.0 * grf_scale / length)  # clip absurd spikes at 3 BW
    start = site_pos + (0.0, -0.15 * s, 0.0)
    _add_arrow(scene, start, start + vec, 0.018 * s, rgba)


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
            labels = _distance_marks(scene, s, width, height) if marks else []
            for site, f in forces.items():
                _add_force_arrow(scene, data.site_xpos[site_ids[site]], f[k], weight, grf_scale,
                                 s, colours.get(site, FOOT_RGBA))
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
            model's ``offsamples``, 4).  On a software GL (llvmpipe) MSAA and
            shadows each cost frame rate (benchmarks/bench_render.py measures
            it); :data:`QUALITY` has presets.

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
