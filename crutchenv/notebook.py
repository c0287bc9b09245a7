"""Gait videos inline in Jupyter: ``crutchenv.show(solution)``.

The frames are rendered headless exactly as ``crutchgait video`` renders them
(:func:`crutchenv.render.render_frames`: EGL or OSMesa, no display needed), then
handed to :func:`mediapy.show_video`, which encodes them to an h264 mp4 in memory
and displays it as an HTML ``<video>`` element in the notebook.  Outside a
notebook, ``return_html=True`` returns that HTML instead (what a test, a static
page or a report generator needs).

    import crutchenv
    crutchenv.show("crutchenv/data/low.npz", cycles=2, slowmo=2)
"""

from __future__ import annotations

import warnings
from pathlib import Path

import mujoco
import numpy as np

from .solution import Solution


def gait_frames(solution: Solution | str | Path, model: mujoco.MjModel | None = None,
                cycles: float = 1, fps: float = 30, width: int = 480, height: int = 360,
                slowmo: float = 1.0, grf: bool = True, caption: bool = True,
                **render_kwargs) -> np.ndarray:
    """The (F, height, width, 3) uint8 frames of a solution's gait (kinematic
    playback of ``cycles`` cycles at ``fps``; ``slowmo`` > 1 is slow motion),
    with ground-reaction-force arrows and a caption as in ``crutchgait video``.
    ``model``: default the model the solution was solved with."""
    from . import render
    if not isinstance(solution, Solution):
        solution = Solution.load(solution)
    model = model if model is not None else render.model_for(solution)
    play = render.solution_frames(solution, model, fps, cycles, slowmo)
    return render.render_frames(
        model, play.qpos, width, height, grf=play.grf if grf else None,
        caption=render.solution_caption(solution, play) if caption else None,
        **render_kwargs)


def show(solution: Solution | str | Path, *, cycles: float = 1, fps: float = 30,
         width: int = 480, height: int = 360, slowmo: float = 1.0, title: str | None = None,
         return_html: bool = False, model: mujoco.MjModel | None = None,
         **frame_kwargs) -> str | None:
    """Display a solution's gait as a video in the notebook (mediapy).

    Args:
        solution: a Solution or the path of a solution file.
        cycles, fps, slowmo: what to play (see :func:`gait_frames`).
        width, height: frame size, pixels; odd sizes are rounded down to even
            ones with a warning (h264 in yuv420p, what browsers play, needs them).
        title: shown above the video.
        return_html: return the HTML (a ``<video>`` with the mp4 inline, base64)
            instead of displaying it.
        model, frame_kwargs: passed to :func:`gait_frames` (``grf``, ``caption``,
            ``camera``, ``shadows``, ``samples``...).

    Returns None after displaying, or the HTML string with ``return_html``.
    Raises :class:`crutchenv.render.RenderError` when no GL backend or ffmpeg works.
    """
    import mediapy

    from .render import even_size, find_ffmpeg
    width, height, note = even_size(width, height)
    if note:
        warnings.warn(note, stacklevel=2)
    frames = gait_frames(solution, model, cycles, fps, width, height, slowmo, **frame_kwargs)
    mediapy.set_ffmpeg(find_ffmpeg())
    return mediapy.show_video(frames, fps=fps, title=title, codec="h264",
                              return_html=return_html)


__all__ = ["show", "gait_frames"]
