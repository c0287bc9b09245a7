"""Push recovery: does the controller keep the low-SCI gait walking after a push on
the trunk, by push size, direction and gait phase?

Question: where in the swing-through cycle is the stabilized gait most and least
robust?  Method: the shipped ``low`` gait (0.5 m/s, planted contacts, the one the
periodic LQR controller of ``crutchenv.controller`` walks for 20 cycles) in
``CrutchGait-v0`` at the default physics; one unperturbed cycle, then a push of the given impulse
(N s, forward +, backward -, over 0.1 s on the trunk) starting at the given gait
phase, then more cycles.  Survived: the body did not fall and still walked half
a stride in the last cycle (``crutchenv.battery.run_trial``).  The trials run in
parallel, one process per core.

    python examples/push_recovery.py           # 10 phases x 10 impulses, 2 cycles after
    python examples/push_recovery.py --quick   # 2 phases x 2 impulses, 1 cycle after
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gallery import arguments  # noqa: E402

from crutchenv.battery import run_battery  # noqa: E402
from crutchenv.controller import GaitController  # noqa: E402
from crutchenv.env import ACCURATE_PHYSICS  # noqa: E402
from crutchenv.battery import Trial, phase_midpoints  # noqa: E402
from crutchenv.references import reference_path  # noqa: E402
from crutchenv.solution import Solution  # noqa: E402


def main() -> None:
    args = arguments(__doc__, workers=dict(type=int, default=None,
                                           help="worker processes (default: one per core)"))
    if args.quick:
        phases, impulses, cycles, workers = [0.3, 0.8], [-10.0, 10.0], 1, 1
    else:
        phases = list((np.arange(10) + 0.5) / 10)
        impulses = [-40.0, -30.0, -20.0, -10.0, -5.0, 5.0, 10.0, 20.0, 30.0, 40.0]
        cycles, workers = 2, args.workers or os.cpu_count() or 1

    gait = Solution.load(reference_path("low"))
    controller = GaitController(gait)
    bounds = gait.t[gait.phase_start_nodes] / gait.cycle_time
    names = dict(zip(range(gait.n_phases), gait.phase_names))

    def phase_name(f: float) -> str:
        return names[int(np.searchsorted(bounds[1:-1], f, side="right"))]

    trials = [Trial("baseline", "baseline")] + [
        Trial(f"push {j:+g} N s @ {f:.2f}", "push", j, f, phase_name(f))
        for j in impulses for f in phases]
    t0 = time.perf_counter()
    results = run_battery({"low": gait}, {"low": trials}, {"low": controller},
                          dict(ACCURATE_PHYSICS), cycles, workers)["low"]
    print(f"{len(trials)} trials in {time.perf_counter() - t0:.1f} s on {workers} worker(s); "
          f"baseline {'survived' if results[0]['survived'] else 'FELL'}")

    n = len(phases)
    grid = np.array([[r["survived"] for r in results[1 + i * n:1 + (i + 1) * n]]
                     for i in range(len(impulses))], dtype=float)
    for j, row in zip(impulses, grid):
        print(f"{j:+6.0f} N s  " + " ".join("o" if v else "x" for v in row))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(8, 4.2), constrained_layout=True)
    dphase = phases[1] - phases[0] if len(phases) > 1 else 0.2
    edges_x = np.concatenate([[phases[0] - dphase / 2], np.array(phases) + dphase / 2])
    edges_y = np.arange(len(impulses) + 1) - 0.5
    ax.pcolormesh(edges_x, edges_y, grid, cmap=ListedColormap(["#d9534f", "#5cb85c"]),
                  vmin=0, vmax=1, edgecolors="white", linewidth=1)
    ax.set_yticks(range(len(impulses)), [f"{j:+g}" for j in impulses])
    SHORT = {"double_support_1": "DS1", "crutch_stance": "crutch stance",
             "double_support_2": "DS2", "foot_stance": "foot stance"}
    mids = phase_midpoints(gait)
    for k in range(gait.n_phases):
        ax.axvline(bounds[k], color="k", lw=0.8, ls="--")
    top = ax.secondary_xaxis("top")
    top.set_xticks([m for _, m in mids], [SHORT.get(n, n) for n, _ in mids], fontsize=8)
    ax.set_xlim(0, 1)
    ax.set_xlabel("gait phase at the push (0 = crutch strike)")
    ax.set_ylabel("impulse on the trunk (N s, + forward)")
    ax.set_title(f"Push recovery of low.npz with the LQR controller: green survived, red fell "
                 f"({cycles} cycle(s) after)", fontsize=9)
    path = args.out / "push_recovery.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":   # the trials run in spawned worker processes
    main()
