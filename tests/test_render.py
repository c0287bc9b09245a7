"""Headless rendering, videos and figures (crutchenv.render, crutchenv.figures).

Runs on a GPU-less machine: MuJoCo renders through EGL on Mesa's llvmpipe.
The solution is synthetic (sinusoids on a 41-node mesh) but has the shape,
bounds and phase bookkeeping of a real one.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import crutchenv
from crutchenv import figures, render
from crutchenv.solution import Solution

PHASES = ["double_support_1", "crutch_stance", "double_support_2", "foot_stance"]
CONTACTS = [(True, True), (True, False), (True, True), (False, True)]


def synthetic_solution(n: int = 41, cycle: float = 1.0, stride: float = 1.0,
                       sci: str = "low", phase: float = 0.0) -> Solution:
    """A plausible periodic gait cycle: hip moving forward 1 m/s at ~0.93 m,
    trunk leaning 10-30 deg forward, legs and arms swinging; 4 phases."""
    t = np.linspace(0.0, cycle, n)
    w = 2 * np.pi / cycle
    s, c = np.sin(w * t + phase), np.cos(w * t + phase)
    q = np.column_stack([stride * t / cycle + 0.03 * np.sin(w * t) / w,
                         0.93 + 0.02 * s, -0.35 + 0.12 * s, 0.35 * c, 0.30 * c])
    qd = np.column_stack([stride / cycle + 0.03 * np.cos(w * t), 0.02 * w * c,
                          0.12 * w * c, -0.35 * w * s, -0.30 * w * s])
    act = 0.3 + 0.25 * np.column_stack([np.sin(w * t + k) for k in range(6)])
    u = np.clip(act + 0.05, 0, 1)
    # 40 intervals: phase boundaries at nodes 4, 18, 22 (0.1, 0.45, 0.55 of the cycle)
    starts = np.array([0, 4, 18, 22, n - 1]) * (n - 1) // 40
    return Solution(
        t=t, x=np.column_stack([q, qd, act]), u=u, phase_names=PHASES,
        phase_contacts=CONTACTS, phase_durations=np.diff(t[starts]),
        phase_start_nodes=starts, objective=0.2, status="Solve_Succeeded", success=True,
        iterations=100, solve_time=1.0,
        options={"sci": sci, "speed": stride / cycle, "nodes": n}, model_params={})


@pytest.fixture(scope="module")
def solution():
    return synthetic_solution()


@pytest.fixture(scope="module")
def solution_file(tmp_path_factory, solution):
    return solution.save(tmp_path_factory.mktemp("sol") / "synthetic.npz")


def _pixel_std(img: np.ndarray) -> float:
    return float(np.asarray(img, float).std())


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 images (dB)."""
    mse = float(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255 ** 2 / mse)


def _poses_at(solution: Solution, times: np.ndarray) -> np.ndarray:
    """qpos at times within the first cycle, interpolated here with np.interp
    (independently of crutchenv.render.solution_frames)."""
    return np.column_stack([np.interp(times, solution.t, solution.x[:, j]) for j in range(5)])


# PSNR of a decoded h264 frame (crf default) against a fresh render of the same
# pose, 160x120: measured 34.6-38.6 dB without overlays, 31.5-34.2 dB with
# caption and GRF arrows; against the pose of any other frame <= 23.2 dB.
SAME_POSE_DB = 30.0
OTHER_POSE_DB = 26.0


def _check_frames_match_poses(video: np.ndarray, rendered: np.ndarray) -> None:
    """Decoded frame k matches the render of pose k and no other pose better."""
    assert video.shape == rendered.shape
    psnr = np.array([[_psnr(v, r) for r in rendered] for v in video])
    for k in range(len(video)):
        assert psnr[k, k] > SAME_POSE_DB, (k, psnr[k])
        others = np.delete(psnr[k], k)
        if others.size:
            assert others.max() < OTHER_POSE_DB, (k, psnr[k])


# ------------------------------------------------------------------ backend

def test_current_backend_renders():
    render.check_backend()  # raises RenderError with a fix if not
    ok, msg = render.probe_backend(os.environ.get("MUJOCO_GL", "egl"))
    assert ok, msg
    assert "renders" in msg


def test_probe_of_an_unknown_backend_says_what_to_do():
    ok, msg = render.probe_backend("nonexistent")
    assert not ok
    assert "nonexistent" in msg and "MUJOCO_GL=egl" in msg


# ------------------------------------------------------------------ frames

def test_render_frames_shape_and_content(model):
    q0 = model.key_qpos[0]
    qs = np.array([q0 + [dx, 0, 0, 0, 0] for dx in (0.0, 0.3)])
    qs[1, 3] += 0.4  # legs swing forward
    frames = render.render_frames(model, qs, width=160, height=120, caption="hello")
    assert frames.shape == (2, 120, 160, 3) and frames.dtype == np.uint8
    assert _pixel_std(frames[0]) > 10
    assert np.abs(frames[0].astype(int) - frames[1]).mean() > 1


def test_grf_arrows_and_caption_change_the_picture(model):
    q = model.key_qpos[:1]
    plain = render.render_frames(model, q, 160, 120, marks=False)
    grf = {"grf_foot": [[0.0, 800.0]], "crutch_tip": [[50.0, 300.0]]}
    drawn = render.render_frames(model, q, 160, 120, grf=grf, caption="t = 0.00 s",
                                 marks=False)
    assert np.abs(plain.astype(int) - drawn).sum() > 1000


def test_named_model_camera(model):
    frames = render.render_frames(model, model.key_qpos[:1], 64, 48, camera="side")
    assert frames.shape == (1, 48, 64, 3)
    with pytest.raises(ValueError, match="no camera"):
        render.render_frames(model, model.key_qpos[:1], 64, 48, camera="nope")


def test_render_frames_rejects_bad_input(model):
    with pytest.raises(ValueError, match="qpos_frames"):
        render.render_frames(model, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="width"):
        render.render_frames(model, model.key_qpos[:1], width=8)


# ------------------------------------------------------------------ playback

def test_solution_frames_periodic_playback(model, solution):
    play = render.solution_frames(solution, model, fps=20, cycles=2)
    assert len(play) == 40 and play.qpos.shape == (40, 5)
    # one cycle later: same pose, root_x shifted by the stride
    np.testing.assert_allclose(play.qpos[20, 1:], play.qpos[0, 1:], atol=1e-12)
    assert play.qpos[20, 0] == pytest.approx(play.qpos[0, 0] + solution.stride_length)
    assert play.phase[0] == "double_support_1" and "foot_stance" in play.phase
    assert play.cycle[19] == 0 and play.cycle[20] == 1
    assert set(play.grf) == set(crutchenv.SITES) and play.grf["foot"].shape == (40, 2)
    slow = render.solution_frames(solution, model, fps=20, cycles=1, slowmo=2.0)
    assert len(slow) == 40 and slow.time[-1] == pytest.approx(39 / 40)


def test_model_for_uses_solution_options():
    m = render.model_for(synthetic_solution(sci="high"))
    params = crutchenv.model_parameters(m)
    assert params["actuators"]["glutei"]["strength"] == 0.0


# ------------------------------------------------------------------ video

@pytest.mark.parametrize("overlays", [False, True])
def test_solution_video_round_trip(tmp_path, solution, model, overlays):
    """Decoded frame k is the render of the solution's pose at t = k / fps
    (PSNR above the encoder's loss, below it for every other frame's pose)."""
    import mediapy
    fps = 20
    out = render.render_solution_video(solution, tmp_path / "v.mp4", model=model,
                                       cycles=0.5, fps=fps, width=160, height=120,
                                       grf=overlays, caption=overlays)
    assert out == tmp_path / "v.mp4"
    video = mediapy.read_video(out)
    n = round(0.5 * solution.cycle_time * fps)
    assert video.shape == (n, 120, 160, 3) and n == 10
    assert video.metadata.fps == pytest.approx(fps)
    poses = _poses_at(solution, np.arange(n) / fps)
    kwargs = {}
    if overlays:
        play = render.solution_frames(solution, model, fps, cycles=0.5)
        np.testing.assert_allclose(play.qpos, poses, atol=1e-12)
        kwargs = dict(grf=play.grf, caption=render.solution_caption(solution, play))
    _check_frames_match_poses(video, render.render_frames(model, poses, 160, 120, **kwargs))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files


def test_shipped_gait_video(tmp_path):
    """A real gait (the shipped low-SCI one) rendered on its own model: a short
    clip whose frames are the gait's poses (root_x included: the camera follows)."""
    import mediapy
    low = Solution.load(Path(crutchenv.__file__).parent / "data" / "low.npz")
    fps, seconds = 10, 0.6
    out = render.render_solution_video(low, tmp_path / "low.mp4", cycles=seconds / low.cycle_time,
                                       fps=fps, width=160, height=120, grf=False,
                                       caption=False)
    video = mediapy.read_video(out)
    assert video.shape == (round(seconds * fps), 120, 160, 3)
    poses = _poses_at(low, np.arange(len(video)) / fps)
    assert np.ptp(poses[:, 0]) > 0.1          # it walks: the hip moves forward in the clip
    _check_frames_match_poses(video, render.render_frames(render.model_for(low), poses,
                                                          160, 120))


def test_odd_sizes(tmp_path, solution, model):
    frames = np.zeros((2, 31, 40, 3), np.uint8)
    with pytest.raises(ValueError, match="odd.*40x30"):
        render.write_video(tmp_path / "odd.mp4", frames, 10)
    assert not (tmp_path / "odd.mp4").exists()
    with pytest.warns(UserWarning, match="odd side.*using 160x120"):
        out = render.render_solution_video(solution, tmp_path / "r.mp4", model=model,
                                           cycles=0.1, fps=20, width=161, height=121,
                                           grf=False, caption=False)
    import mediapy
    assert mediapy.read_video(out).shape[1:3] == (120, 160)


def test_containers_that_cannot_hold_h264_are_refused_before_encoding(tmp_path):
    """A .gif (or .webm) name is refused up front with the .mp4 name to use,
    instead of ffmpeg failing after every frame is rendered; the containers
    named as alternatives really hold the video."""
    import mediapy
    frames = np.full((3, 32, 32, 3), 128, np.uint8)
    for name in ("walk.gif", "walk.webm"):
        with pytest.raises(ValueError, match=r"cannot hold h264.*walk\.mp4"):
            render.write_video(tmp_path / name, iter(_never_called()), 10)
    assert list(tmp_path.iterdir()) == []
    for suffix in render.encoding.H264_CONTAINERS + (".MP4",):
        out = render.write_video(tmp_path / f"walk{suffix}", frames, 10)
        assert mediapy.read_video(out).shape == (3, 32, 32, 3)


def _never_called():
    raise AssertionError("rendered a frame for a video that cannot be written")
    yield


def test_failing_encoder_leaves_no_file_and_keeps_the_old_one(tmp_path):
    frames = np.full((3, 32, 32, 3), 128, np.uint8)
    path = tmp_path / "keep.mp4"
    with pytest.raises(render.RenderError, match="no_such_codec"):
        render.write_video(path, frames, 10, codec="no_such_codec")
    assert list(tmp_path.iterdir()) == []
    path.write_bytes(b"old video")
    with pytest.raises(render.RenderError):
        render.write_video(path, frames, 10, codec="no_such_codec")

    def broken():
        yield frames[0]
        yield frames[1]
        raise KeyboardInterrupt  # e.g. Ctrl-C while rendering

    with pytest.raises(KeyboardInterrupt):
        render.write_video(path, broken(), 10)
    assert path.read_bytes() == b"old video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.mp4"]
    render.write_video(path, frames, 10)  # and a good write replaces it
    assert path.stat().st_size > 100


def test_missing_ffmpeg_is_reported(tmp_path, monkeypatch):
    monkeypatch.setenv("IMAGEIO_FFMPEG_EXE", str(tmp_path / "no-ffmpeg"))
    with pytest.raises(render.RenderError, match="imageio-ffmpeg"):
        render.write_video(tmp_path / "x.mp4", np.zeros((1, 16, 16, 3), np.uint8), 10)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ figures

def _png_std(path: Path) -> float:
    from PIL import Image
    with Image.open(path) as im:
        return _pixel_std(np.asarray(im.convert("RGB")))


def test_strobe_and_plots(tmp_path, solution):
    other = synthetic_solution(cycle=1.2, stride=0.9, phase=0.3)
    s = figures.strobe([solution, other], tmp_path / "strobe.png", labels=["a", "b"])
    p = figures.plots([solution, other], tmp_path / "plots.png", labels=["a", "b"])
    for path in (s, p):
        assert path.exists() and _png_std(path) > 20
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]


def test_figure_and_video_commands(tmp_path, solution_file):
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "crutchenv.cli"]
    res = subprocess.run(cmd + ["figure", str(solution_file), "-o", str(tmp_path / "fig")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "fig" / "strobe.png").exists()
    assert (tmp_path / "fig" / "plots.png").exists()
    res = subprocess.run(cmd + ["video", str(solution_file), "-o", str(tmp_path / "v.mp4"),
                                "--cycles", "0.25", "--fps", "12", "--size", "96x64",
                                "--no-grf"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    import mediapy
    from PIL import Image
    mediapy.set_ffmpeg(render.find_ffmpeg())    # encoded in the subprocess
    video = mediapy.read_video(tmp_path / "v.mp4")
    n = round(0.25 * Solution.load(solution_file).cycle_time * 12)
    assert video.shape == (n, 64, 96, 3) and video.metadata.fps == pytest.approx(12)
    for name in ("strobe.png", "plots.png"):
        with Image.open(tmp_path / "fig" / name) as im:
            assert min(im.size) >= 200 and _png_std(tmp_path / "fig" / name) > 20
    res = subprocess.run(cmd + ["video", str(tmp_path / "missing.npz")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2 and "missing.npz" in res.stderr


def test_video_command_with_a_broken_backend_names_the_fix(tmp_path, solution_file):
    env = dict(os.environ, MUJOCO_GL="nonexistent")
    out = tmp_path / "v.mp4"
    res = subprocess.run([sys.executable, "-m", "crutchenv.cli", "video", str(solution_file),
                          "-o", str(out)], capture_output=True, text=True, env=env,
                         timeout=120)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert "MUJOCO_GL='nonexistent'" in res.stderr and "MUJOCO_GL=egl" in res.stderr
    assert not out.exists()
