"""Render a headless mp4 of an optimized gait (kinematic playback of a solution).

The camera follows the hip from the side; the ground has distance marks every
0.5 m (labelled every metre); arrows show the ground reaction forces at the
foot and the crutch tip (1 m = body weight); a caption gives the case, the
time and the gait phase.  Rendering uses EGL (MUJOCO_GL=egl, Mesa's software
renderer works) or OSMesa; `crutchgait doctor` checks both.

Examples:
    crutchgait video solutions/low.npz -o videos/low.mp4
    crutchgait video solutions/high.npz -o videos/high-slow.mp4 --cycles 1 --slowmo 2
"""

from __future__ import annotations

import argparse
from pathlib import Path


def parse_size(text: str) -> tuple[int, int]:
    """``WxH`` (pixels) as (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT in pixels, e.g. "
                                         f"640x480; got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size must be at least 16x16 pixels, got {text!r}")
    return w, h


def add_arguments(parser) -> None:
    parser.add_argument("solution", type=Path, help="solution file (.npz)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="video file to write (default: videos/<solution name>.mp4)")
    parser.add_argument("--cycles", type=float, default=2.0,
                        help="gait cycles to show (default 2; fractions allowed)")
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second (30)")
    parser.add_argument("--size", type=parse_size, default=(640, 480), metavar="WxH",
                        help="frame size, pixels (default 640x480)")
    parser.add_argument("--slowmo", type=float, default=1.0,
                        help="slow-motion factor, e.g. 2 = half speed (default 1)")
    parser.add_argument("--no-grf", action="store_true",
                        help="do not draw ground-reaction-force arrows")
    parser.add_argument("--no-caption", action="store_true", help="do not draw the caption")
    parser.add_argument("--quality", choices=["fast", "high"], default="fast",
                        help="fast (default): no anti-aliasing or shadows, >= 60 fps on a CPU; "
                             "high: 4x anti-aliasing and shadows, about 4x slower")


def run(args) -> int:
    import time
    import warnings

    from crutchenv import render
    from crutchenv.solution import Solution

    for name in ("cycles", "fps", "slowmo"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name} must be positive, got {getattr(args, name)}")
    solution = Solution.load(args.solution)
    out = args.output or Path("videos") / f"{args.solution.stem}.mp4"
    render.check_backend()
    render.find_ffmpeg()
    width, height, note = render.even_size(*args.size)
    if note:
        print(f"note: {note}")
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = render.render_solution_video(
            solution, out, cycles=args.cycles, fps=args.fps, width=width, height=height,
            slowmo=args.slowmo, grf=not args.no_grf, caption=not args.no_caption,
            **render.QUALITY[args.quality])
    for w in caught:
        print(f"warning: {w.message}")
    seconds = time.perf_counter() - start
    frames = max(1, round(args.cycles * solution.cycle_time * args.slowmo * args.fps))
    print(f"wrote {path} ({frames} frames, {width}x{height}, {frames / args.fps:.1f} s of "
          f"video, {args.cycles:g} cycle(s); {seconds:.1f} s to make)")
    return 0
