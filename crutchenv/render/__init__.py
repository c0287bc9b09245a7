"""Headless rendering of the crutch-gait model: frames, videos and backends.

Cut along its jobs, each module below the next:

- :mod:`.backend` -- the OpenGL backend (``MUJOCO_GL``: egl, osmesa), probing
  it and :class:`RenderError`, whose message names the fix;
- :mod:`.scene` -- the picture of a pose: camera, ground marks, force arrows,
  caption (:func:`render_frames`, :func:`iter_frames`);
- :mod:`.encoding` -- frames to an h264 video through ffmpeg, written
  atomically (:func:`write_video`);
- :mod:`.playback` -- the poses of a solution at each video frame
  (:func:`solution_frames`) and :func:`render_solution_video`.

This module only gathers their public names: ``from crutchenv import render``
then ``render.render_solution_video(...)``.

Units: SI (m, N, s); angles in rad; forces [Fx, Fz] with z up.
"""

from .backend import (BACKENDS, DEBIAN_PACKAGES, RenderError, backend_error_message,
                      check_backend, current_backend, probe_backend)
from .encoding import IMAGEIO_FFMPEG_SPEC, even_size, find_ffmpeg, write_video
from .playback import (Playback, model_for, render_solution_video, solution_caption,
                       solution_frames)
from .scene import (BACKDROP_RGBA, BACKDROP_Y, FOOT_RGBA, GRF_SCALE, HALF_MARK_RGBA,
                    MARK_RGBA, MARK_SPACING, MAX_SIZE, MIN_SIZE, QUALITY, TIP_RGBA,
                    follow_camera, iter_frames, render_frames)

__all__ = ["BACKDROP_RGBA", "BACKDROP_Y", "BACKENDS", "DEBIAN_PACKAGES", "FOOT_RGBA",
           "GRF_SCALE", "HALF_MARK_RGBA", "IMAGEIO_FFMPEG_SPEC", "MARK_RGBA",
           "MARK_SPACING", "MAX_SIZE", "MIN_SIZE", "Playback", "QUALITY", "RenderError",
           "TIP_RGBA", "backend_error_message", "check_backend", "current_backend",
           "even_size", "find_ffmpeg", "follow_camera", "iter_frames", "model_for",
           "probe_backend", "render_frames", "render_solution_video", "solution_caption",
           "solution_frames", "write_video"]
