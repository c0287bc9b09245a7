"""Playback of a solution: which pose to draw at which video frame.

:func:`solution_frames` plays an optimized gait cycle
(:class:`crutchenv.solution.Solution`) back kinematically: the states
interpolated at the frame times, root_x shifted by the stride per cycle, and
the contact plugin's forces at those states (:class:`Playback`).
:func:`solution_caption` gives each frame's caption, :func:`model_for` the
model a solution was solved on, and :func:`render_solution_video` puts
playback, scene and encoding together.

Units: SI (m, N, s); angles in rad; forces [Fx, Fz] with z up.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from .. import model as _model
from ..contacts import contact_outputs
from ..solution import Solution
from ..state import cycles as cycles_of
from ..state import split
from .encoding import even_size, write_video
from .scene import _check_size, iter_frames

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


def solution_frames(solution: Solution, model: mujoco.MjModel, fps: float,
                    cycles: float = 1, slowmo: float = 1.0) -> Playback:
    """Poses to render a solution at ``fps`` video frames per second.

    Kinematic playback: states are interpolated linearly between the nodes at
    the frame times ``k / (fps * slowmo)`` (solution time; ``slowmo`` > 1 is
    slow motion), for ``cycles`` gait cycles (may be fractional).  The gait
    is periodic in everything but root_x, which is shifted by the stride
    each cycle (:meth:`Solution.state_at`).  Ground reaction forces come from
    the contact plugin at each interpolated state (:func:`crutchenv.contacts.contact_outputs`).
    """
    for name, v in (("fps", fps), ("cycles", cycles), ("slowmo", slowmo)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    T = solution.cycle_time
    n = max(1, int(round(cycles * T * slowmo * fps)))
    tq = np.arange(n) / (fps * slowmo)
    cyc, local = cycles_of(tq, T)
    x = solution.state_at(tq)
    qpos, qvel, act = split(x)
    phase_idx = np.atleast_1d(solution.phase_of_time(local))
    phases = [solution.phase_names[int(k)] for k in phase_idx]
    forces = contact_outputs(model, x, solution.control_at(tq))
    grf = {site: forces[f"grf_{site}"] for site in _model.SITES}
    return Playback(time=tq, cycle=cyc, phase=phases, qpos=qpos, qvel=qvel, act=act,
                    grf=grf, fps=float(fps), slowmo=float(slowmo))


def model_for(solution: Solution) -> mujoco.MjModel:
    """``load_model(solution.body)``, the model the solution was solved on;
    warns if the compiled model's parameters differ from the ones recorded.
    """
    model = _model.load_model(solution.body)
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
