"""crutchenv.show: a gait video inline in Jupyter, through mediapy.show_video.

Real rendering (EGL/OSMesa on the CPU) and real h264 encoding; the notebook side
is a real IPython shell (the one Jupyter's kernel runs), whose display publisher
the test reads instead of a browser."""

from __future__ import annotations

import base64
import re

import mediapy
import numpy as np
import pytest

import crutchenv
from crutchenv.references import reference_path
from crutchenv.solution import Solution
from crutchenv.render import find_ffmpeg

SMALL = dict(cycles=0.1, fps=20, width=160, height=120)   # 0.1 of the gait's cycle


def decode_video(html: str, tmp_path) -> np.ndarray:
    """The frames of the base64 mp4 inside mediapy's <video> HTML."""
    match = re.search(r'src="data:video/mp4;base64,([A-Za-z0-9+/=]+)"', html)
    assert match, html[:200]
    path = tmp_path / "shown.mp4"
    path.write_bytes(base64.b64decode(match.group(1)))
    mediapy.set_ffmpeg(find_ffmpeg())
    return mediapy.read_video(path)


def test_show_returns_the_video_html(tmp_path):
    sol = reference_path("high")
    html = crutchenv.show(sol, title="high SCI", return_html=True, **SMALL)
    assert "<video" in html and "high SCI" in html
    frames = decode_video(html, tmp_path)
    expected = crutchenv.gait_frames(sol, **SMALL)
    assert frames.shape == expected.shape == (len(expected), 120, 160, 3)
    cycle = Solution.load(sol).cycle_time
    assert len(expected) == round(SMALL["cycles"] * cycle * SMALL["fps"])
    # lossy h264: the decoded frames are close to the rendered ones, not equal
    assert np.abs(frames.astype(float) - expected).mean() < 8


def test_show_displays_in_an_ipython_shell(tmp_path):
    from IPython.core.interactiveshell import InteractiveShell
    from IPython.utils.capture import capture_output
    InteractiveShell.instance()
    try:
        with capture_output() as captured:
            assert crutchenv.show(reference_path("high"), **SMALL) is None
    finally:
        InteractiveShell.clear_instance()
    assert len(captured.outputs) == 1
    html = captured.outputs[0].data["text/html"]
    assert decode_video(html, tmp_path).shape[1:] == (120, 160, 3)


def test_gait_frames_from_a_loaded_solution():
    from crutchenv.solution import Solution
    frames = crutchenv.gait_frames(Solution.load(reference_path("low")), cycles=0.05, fps=20,
                                   width=64, height=48, grf=False, caption=False)
    assert frames.dtype == np.uint8 and frames.shape[1:] == (48, 64, 3)
    assert frames.std() > 0                                     # not a blank image


def test_odd_sizes_become_even(tmp_path):
    with pytest.warns(UserWarning, match="even"):
        html = crutchenv.show(reference_path("high"), cycles=0.05, fps=20, width=161,
                              height=121, return_html=True)
    assert decode_video(html, tmp_path).shape[1:] == (120, 160, 3)
