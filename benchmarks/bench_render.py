"""Frames per second of a solution video: replay + render + encode at 640x480.

Times the three stages of ``crutchenv.render.render_solution_video`` on this
machine's GL (EGL on Mesa llvmpipe without a GPU):

- replay: ``solution_frames`` (interpolation + mj_forward for the forces);
- render: ``iter_frames`` (MuJoCo offscreen render + marks, arrows, caption);
- video: the whole pipeline (replay + render + h264 encode, frames streamed
  to ffmpeg while the next ones render), the figure that matters.

For both quality presets (``render.QUALITY``): "fast", the default (no
anti-aliasing, no shadows), and "high" (4x MSAA + shadows, each about 2x on a
software rasterizer).  Target: >= 60 fps for the default video.
The solution is a given file or, by default, a synthetic periodic gait cycle.
CPU ms/frame (all threads, ffmpeg included) is printed beside the wall-clock
rate: it varies less when other work shares the machine.

Usage:  python benchmarks/bench_render.py [--solution FILE] [--frames 120]
            [--size 640x480] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import crutchenv
from crutchenv import render
from crutchenv.commands.video import parse_size
from crutchenv.solution import Solution

PHASES = ["double_support_1", "crutch_stance", "double_support_2", "foot_stance"]
CONTACTS = [(True, True), (True, False), (True, True), (False, True)]


def synthetic_solution(n: int = 101, cycle: float = 1.0, stride: float = 1.0) -> Solution:
    """A periodic gait-like cycle (sinusoids) with four phases on n nodes."""
    t = np.linspace(0.0, cycle, n)
    w = 2 * np.pi / cycle
    s, c = np.sin(w * t), np.cos(w * t)
    q = np.column_stack([stride * t / cycle, 0.93 + 0.02 * s, -0.35 + 0.12 * s,
                         0.35 * c, 0.30 * c])
    qd = np.column_stack([np.full(n, stride / cycle), 0.02 * w * c, 0.12 * w * c,
                          -0.35 * w * s, -0.30 * w * s])
    act = 0.3 + 0.25 * np.column_stack([np.sin(w * t + k) for k in range(6)])
    starts = np.round(np.array([0, 0.1, 0.45, 0.55, 1.0]) * (n - 1)).astype(int)
    return Solution(t=t, x=np.column_stack([q, qd, act]), u=act, phase_names=PHASES,
                    phase_contacts=CONTACTS, phase_durations=np.diff(t[starts]),
                    phase_start_nodes=starts, objective=0.0, status="synthetic",
                    success=True, iterations=0, solve_time=0.0,
                    options={"sci": "low"}, model_params={})


def best(fn, repeats: int) -> tuple[float, float]:
    """Shortest wall time and CPU time (s, all threads and child processes
    such as ffmpeg) of ``repeats`` calls."""
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t = os.times(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t)
        c1 = os.times()
        cpus.append(sum(c1[:4]) - sum(c0[:4]))
    return min(walls), min(cpus)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--solution", type=Path, default=None)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--size", type=parse_size, default=(640, 480), metavar="WxH",
                    help="frame size, pixels (as crutchgait video's --size)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    sol = Solution.load(args.solution) if args.solution else synthetic_solution()
    model = crutchenv.model.load_model(sol.body)
    fps = 30.0
    cycles = args.frames / (fps * sol.cycle_time)
    w, h = args.size
    play = render.solution_frames(sol, model, fps, cycles)
    caps = render.solution_caption(sol, play)
    n = len(play)

    def replay():
        render.solution_frames(sol, model, fps, cycles)

    def render_only(quality):
        for _ in render.iter_frames(model, play.qpos, w, h, grf=play.grf, caption=caps,
                                    **render.QUALITY[quality]):
            pass

    rows = [("replay (solution_frames)", *best(replay, args.repeats))]
    for quality in ("fast", "high"):
        rows.append((f"render {w}x{h}, quality {quality}",
                     *best(lambda: render_only(quality), args.repeats)))
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "bench.mp4"
            wall, cpu = best(lambda: render.render_solution_video(
                sol, out, model=model, cycles=cycles, fps=fps, width=w, height=h,
                **render.QUALITY[quality]), args.repeats)
            size = out.stat().st_size
        rows.append((f"video: replay+render+encode, {quality}", wall, cpu))
    print(f"# bench_render: {n} frames of {w}x{h}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
          f"{platform.machine()}, {os.cpu_count()} CPUs, best of {args.repeats}")
    ok, gl = render.probe_backend(os.environ.get("MUJOCO_GL", "egl"))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {gl}; load average {load:.1f}; last video {size / 1024:.0f} KiB")
    print(f"{'stage':<44} {'frames/s':>9} {'CPU ms/frame':>13}")
    for name, wall, cpu in rows:
        print(f"{name:<44} {n / wall:9.1f} {1e3 * cpu / n:13.2f}")
    target = n / rows[2][1]
    print(f"target >= 60 fps for the default video: {'met' if target >= 60 else 'NOT met'} "
          f"({target:.0f} fps)")


if __name__ == "__main__":
    main()
