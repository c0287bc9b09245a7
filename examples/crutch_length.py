"""Crutch length: effort, crutch-stance fraction and peak crutch force against the
crutch length, for low and high SCI at the shipped gaits' speed (0.5 m/s).

Question: how much does the model's main assumption, the shoulder-to-tip length
of the rigid arm+crutch segment (1.42 m by default), shape the predicted gait?
Method: from each shipped reference gait (1.42 m), re-solved on the study's mesh,
warm-started continuation in crutch length, outward in both directions, each
length from its converged neighbour (a failed step is halved twice, then that
direction stops: the figure shows where a gait was found).  Each point is a
local optimum; J can jump where the continuation changes branch.

    python examples/crutch_length.py           # 100 nodes, 1.34-1.45 m in 1 cm steps
    python examples/crutch_length.py --quick   # 30 nodes, 1.41-1.43 m, low SCI only
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gallery import (arguments, base_options, feature_figure, gait_numbers,  # noqa: E402
                      quiet_optimizer, table, walk)

args = arguments(__doc__)
if args.quick:
    nodes, lengths, cases = 30, [1.41, 1.42, 1.43], ["low"]
else:
    nodes, lengths, cases = 100, list(np.round(np.arange(1.34, 1.455, 0.01), 2)), ["low", "high"]

optimizer = quiet_optimizer()
curves = {}
for case in cases:
    reference, options = base_options(case, nodes)
    start = optimizer.solve(options, guess=reference)
    print(f"{case} SCI, 1.42 m, {nodes} nodes: {start.status}, J {start.objective:.4f}")
    if not start.success:
        raise SystemExit(f"the {case} reference did not re-solve on {nodes} nodes")
    options = options.replace(max_iter=800)   # per continuation step (iterations, not time)
    found = walk(optimizer, (1.42, start), lambda L: options.replace(crutch_length=float(L)),
                 lengths, "crutch length")
    curves[f"{case} SCI"] = (lengths, [gait_numbers(found[L]) for L in lengths])

print(table(curves, "length"))
feature_figure(curves, "crutch length, shoulder to tip (m)",
               f"Crutch length at {options.speed:g} m/s ({nodes} nodes; gaps: no gait found "
               f"by continuation)",
               args.out / "crutch_length.png")
