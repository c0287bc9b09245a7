"""Push recovery: does the controller keep a low-SCI gait walking after a push on
the trunk, by push size, direction and gait phase, and what does a brisk cadence buy?

Question: where in the swing-through cycle is the stabilized gait most and least
robust, and how much more robust is the environment's brisk low-SCI gait than the
effort optimum?  Method: two shipped gaits at 0.5 m/s, planted contacts, each
walked by the periodic LQR controller of ``crutchenv.controller`` in
``CrutchGait-v0`` at the default physics (1 ms BDF2): ``low``, the effort
optimum (a 2.5 s cycle), and ``low_brisk``, the optimum under a 1.2 s cadence
bound with 2 cm of swing clearance (twice the effort).  One unperturbed cycle,
then a push of the given impulse (N s, forward +, backward -, over 0.1 s on the
trunk) starting at the given gait phase, then more cycles.  Survived: the body
did not fall and still walked half a stride in the last cycle
(``crutchenv.battery.run_trial``).  The trials run in parallel, one process per
core.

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

from crutchenv.battery import Trial, phase_midpoints, run_battery  # noqa: E402
from crutchenv.controller import GaitController  # noqa: E402
from crutchenv.references import reference_path  # noqa: E402
from crutchenv.solution import Solution  # noqa: E402

GAITS = ("low", "low_brisk")
SHORT = {"double_support_1": "DS1", "crutch_stance": "crutch stance",
         "double_support_2": "DS2", "foot_stance": "foot stance"}


def push_trials(gait: Solution, phases, impulses) -> list[Trial]:
    """The baseline, then every impulse at every phase (impulse-major)."""
    bounds = gait.t[gait.phase_start_nodes] / gait.cycle_time
    names = dict(zip(range(gait.n_phases), gait.phase_names))

    def phase_name(f: float) -> str:
        return names[int(np.searchsorted(bounds[1:-1], f, side="right"))]

    return [Trial("baseline", "baseline")] + [
        Trial(f"push {j:+g} N s @ {f:.2f}", "push", j, f, phase_name(f))
        for j in impulses for f in phases]


def draw(ax, gait: Solution, name: str, grid, phases, impulses, cycles: int) -> None:
    """One gait's survival map: green survived, red fell; phase bounds dashed."""
    from matplotlib.colors import ListedColormap
    dphase = phases[1] - phases[0] if len(phases) > 1 else 0.2
    edges_x = np.concatenate([[phases[0] - dphase / 2], np.array(phases) + dphase / 2])
    edges_y = np.arange(len(impulses) + 1) - 0.5
    ax.pcolormesh(edges_x, edges_y, grid, cmap=ListedColormap(["#d9534f", "#5cb85c"]),
                  vmin=0, vmax=1, edgecolors="white", linewidth=1)
    ax.set_yticks(range(len(impulses)), [f"{j:+g}" for j in impulses])
    bounds = gait.t[gait.phase_start_nodes] / gait.cycle_time
    for k in range(gait.n_phases):
        ax.axvline(bounds[k], color="k", lw=0.8, ls="--")
    top = ax.secondary_xaxis("top")
    mids = phase_midpoints(gait)
    top.set_xticks([m for _, m in mids], [SHORT.get(n, n) for n, _ in mids], fontsize=8)
    ax.set_xlim(0, 1)
    ax.set_ylabel("impulse (N s, + forward)")
    ax.set_title(f"{name}.npz (cycle {gait.cycle_time:.2f} s, J {gait.objective:.3f}): "
                 f"{int(grid.sum())} of {grid.size} pushes survived ({cycles} cycle(s) after)",
                 fontsize=9)


def main() -> None:
    args = arguments(__doc__, workers=dict(type=int, default=None,
                                           help="worker processes (default: one per core)"))
    if args.quick:
        phases, impulses, cycles, workers = [0.3, 0.8], [-10.0, 10.0], 1, 1
    else:
        phases = list((np.arange(10) + 0.5) / 10)
        impulses = [-40.0, -30.0, -20.0, -10.0, -5.0, 5.0, 10.0, 20.0, 30.0, 40.0]
        cycles, workers = 2, args.workers or os.cpu_count() or 1

    gaits = {name: Solution.load(reference_path(name)) for name in GAITS}
    trials = {name: push_trials(g, phases, impulses) for name, g in gaits.items()}
    controllers = {name: GaitController(g) for name, g in gaits.items()}
    t0 = time.perf_counter()
    results = run_battery(gaits, trials, controllers, {}, cycles, workers)
    print(f"{sum(map(len, trials.values()))} trials in {time.perf_counter() - t0:.1f} s "
          f"on {workers} worker(s) at the default physics")

    n = len(phases)
    grids = {}
    for name, res in results.items():
        grids[name] = np.array([[r["survived"] for r in res[1 + i * n:1 + (i + 1) * n]]
                                for i in range(len(impulses))], dtype=float)
        print(f"{name}: baseline {'survived' if res[0]['survived'] else 'FELL'}; "
              f"{int(grids[name].sum())} of {grids[name].size} pushes survived")
        for j, row in zip(impulses, grids[name]):
            print(f"  {j:+6.0f} N s  " + " ".join("o" if v else "x" for v in row))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(GAITS), 1, figsize=(8, 7.5), constrained_layout=True)
    for ax, name in zip(axes, GAITS):
        draw(ax, gaits[name], name, grids[name], phases, impulses, cycles)
    axes[-1].set_xlabel("gait phase at the push (0 = crutch strike)")
    fig.suptitle("Push recovery with the LQR controller: green survived, red fell", fontsize=10)
    path = args.out / "push_recovery.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":   # the trials run in spawned worker processes
    main()
