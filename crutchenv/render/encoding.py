"""Video files: frames to h264 through ffmpeg, written atomically.

:func:`write_video` encodes h264, yuv420p (what players accept), even frame
sizes (:func:`even_size`), through mediapy and the ffmpeg bundled with
``imageio-ffmpeg`` (:func:`find_ffmpeg`), to a temporary file renamed into
place only when ffmpeg succeeded.  Needs no OpenGL.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ..atomic import replacing
from .backend import RenderError

IMAGEIO_FFMPEG_SPEC = "imageio-ffmpeg>=0.5,<0.8"
H264_CONTAINERS = (".mp4", ".mkv", ".mov", ".m4v", ".avi")   # hold h264; .mp4 first


def even_size(width: int, height: int) -> tuple[int, int, str | None]:
    """Round odd frame sizes down to even ones (h264/yuv420p needs even sizes).

    Returns ``(width, height, note)``; ``note`` says what changed, or None.
    """
    w, h = width - width % 2, height - height % 2
    if (w, h) == (width, height):
        return w, h, None
    return w, h, (f"frame size {width}x{height} has an odd side; h264 with yuv420p "
                  f"(what players accept) needs even sizes: using {w}x{h}")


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
        path: output file; its extension picks the container (``.mp4``; with
            h264 one of :data:`H264_CONTAINERS`, checked before any frame is
            drawn).  Parent folders are created.
        frames: an (F, H, W, 3) uint8 array or an iterable of (H, W, 3) uint8
            images (e.g. :func:`iter_frames`: encoding overlaps rendering).
            H and W must be even (see :func:`even_size`).
        fps: frames per second of the video (> 0).
        codec: ffmpeg encoder name (default h264 = libx264).
        crf: constant rate factor (quality; lower is better, default 20).
        preset: x264 speed preset (default veryfast, chosen for speed; None
            for ffmpeg's default, medium; ignored for other codecs).

    The video is written to a temporary file in the same folder and renamed
    into place only when ffmpeg succeeded: a failure (encoder error, an
    exception from ``frames``, Ctrl-C) never leaves a half-written video and
    keeps an existing file at ``path``.  Returns the path.

    Raises:
        ValueError: no frames, odd or inconsistent sizes, bad fps/path (or a
            container that cannot hold the codec).
        RenderError: ffmpeg is missing or failed (the message has its output).
    """
    import mediapy
    path = Path(path)
    if not path.suffix:
        raise ValueError(f"{path}: give the video file an extension, e.g. .mp4")
    if codec in ("h264", "libx264") and path.suffix.lower() not in H264_CONTAINERS:
        raise ValueError(f"{path}: a {path.suffix} file cannot hold h264 video; name it "
                         f"{path.with_suffix('.mp4').name} (or use "
                         f"{', '.join(H264_CONTAINERS[1:])})")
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
