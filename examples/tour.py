"""The ten-line tour: predict a low-SCI gait, validate it in MuJoCo, render it.

Question: what does the whole pipeline look like from Python?  Predict one gait
cycle by optimal control (CasADi + IPOPT, warm-started on the default path from the
shipped reference), replay it in MuJoCo with the same C plugins and compare, then
render a headless video (``videos/tour.mp4``; beside the figure with ``--out``) and a
stick-figure strobe (``docs/tour.png``).

    python examples/tour.py            # 100 nodes, about 10-20 s on 2 cores
    python examples/tour.py --quick    # 40 nodes, a short low-resolution video
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gallery import DOCS, REPO, arguments  # noqa: E402

args = arguments(__doc__)
nodes, size = (40, (320, 240)) if args.quick else (100, (640, 480))
video = REPO / "videos" / "tour.mp4" if args.out == DOCS else args.out / "tour.mp4"

# ---- the tour: ten lines -----------------------------------------------------
import crutchenv                                                  # noqa: E402
import optimize                                                   # noqa: E402
from crutchenv.figures import strobe                              # noqa: E402
from crutchenv.render import render_solution_video                # noqa: E402
from optimize.validate import format_report, validate             # noqa: E402

gait = optimize.solve_default(optimize.SolveOptions(crutchenv.Body(), speed=0.6, nodes=nodes))
print(gait, f"crutch-stance fraction {gait.crutch_stance_fraction:.2f}")
report = validate(gait, cycles=2)                                 # replay in MuJoCo
print(format_report(report))
render_solution_video(gait, video, cycles=1, width=size[0], height=size[1])
strobe(gait, args.out / "tour.png", labels=[f"low SCI, 0.6 m/s, {nodes} nodes"], spread=0.25)
# ------------------------------------------------------------------------------

print(f"wrote {args.out / 'tour.png'} and {video}")
# on the coarse --quick mesh the one-interval replay errors exceed the default
# tolerances (a few mm): the validation then reports FAILED, as it should
print(f"solve {gait.status}; validation {'passed' if report['passed'] else 'FAILED'}")
sys.exit(0 if gait.success else 1)
