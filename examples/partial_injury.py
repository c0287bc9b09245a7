"""Partial injury: effort, crutch-stance fraction and peak crutch force against hip
muscle strength (0..1), for each hip muscle alone and for all four together.

Question: which hip muscle's loss changes the low-SCI gait most, and how does the
gait change on the way from a low-SCI (all hip muscles) towards a high-SCI body (no
active hip force)?  A strength s scales a muscle's active force (its passive force
stays; ``crutchenv.load_model(hip_strength=...)``).  Method: from the shipped
low-SCI gait (0.5 m/s), re-solved on the study's mesh, warm-started continuation
down in strength, each level from its converged neighbour (a failed step halved
twice, then the curve stops: a missing point means no gait was found this way).

    python examples/partial_injury.py           # 100 nodes, s = 1, 0.75, 0.5, 0.25, 0
    python examples/partial_injury.py --quick   # 30 nodes, s = 1, 0.8; all and iliopsoas
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gallery import (arguments, base_options, feature_figure, gait_numbers,  # noqa: E402
                      quiet_optimizer, table, walk)

from crutchenv import MUSCLES  # noqa: E402

args = arguments(__doc__)
if args.quick:
    nodes, strengths, groups = 30, [0.8, 1.0], ["all", "iliopsoas"]
else:
    nodes, strengths, groups = 100, [0.0, 0.25, 0.5, 0.75, 1.0], ["all", *MUSCLES]


def strength_vector(group: str, s: float):
    """hip_strength for load_model: s for the group's muscles, 1 for the others."""
    if group == "all":
        return float(s)
    return [float(s) if m == group else 1.0 for m in MUSCLES]


optimizer = quiet_optimizer()
reference, options = base_options("low", nodes)
options = options.replace(max_iter=800)     # per continuation step (iterations, not time)
start = optimizer.solve(options, guess=reference)
print(f"low SCI, full strength, {nodes} nodes: {start.status}, J {start.objective:.4f}")
if not start.success:
    raise SystemExit(f"the low-SCI reference did not re-solve on {nodes} nodes")

curves = {}
for group in groups:
    found = walk(optimizer, (1.0, start),
                 lambda s, g=group: options.replace(hip_strength=strength_vector(g, s)),
                 strengths, f"{group} strength")
    curves[group] = (strengths, [gait_numbers(found[s]) for s in strengths])

print(table(curves, "strength"))
feature_figure(curves, "hip strength (fraction of active force)",
               f"Partial hip weakness, low-SCI body at {options.speed:g} m/s ({nodes} nodes; "
               f"each curve weakens one muscle, 'all' all four)", args.out / "partial_injury.png")
