"""Map the speeds at which a case admits a gait, and the gait at each speed.

    python -m optimize.speed_range --sci high
    python -m optimize.speed_range --hip-strength 0.5 --json range.json
    python -m optimize.speed_range --figure docs/speed_map.png low.json high.json ...

From the case at its start speed (the default path's gait, or ``start``), the
speed is walked up to ``--max`` and down to ``--min`` by branch-following
continuation (:class:`optimize.paths.Continuation`: secant predictor, adaptive
steps, a step shrunk on failure or on a jump to a costlier branch).  Every
converged point is reported with its effort J, cycle time, stride and
crutch-stance fraction.  A direction ends where a step fails at the smallest
step: the branch folds or becomes infeasible *locally*; a multistart at a
speed beyond it (``optimize.multistart``) is the check for other branches.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from crutchenv.body import Body

from .paths import SPEED_STEPS, Continuation, solve_default, target_strength
from .solve import Optimizer, SolveOptions


def _row(solution) -> dict:
    return {"speed": round(solution.speed, 4), "J": solution.objective,
            "cycle_time": solution.cycle_time, "stride": solution.stride_length,
            "crutch_stance_fraction": solution.crutch_stance_fraction,
            "peak_shoulder_activation": float(solution.act[:, 4:].max()),
            "iterations": solution.iterations}


def map_speed_range(options: SolveOptions, lo: float = 0.1, hi: float = 1.5,
                    optimizer: Optimizer | None = None, printer=print, start=None,
                    steps: tuple[float, float, float] = SPEED_STEPS) -> dict:
    """Walk the speed from the start gait up to `hi` and down to `lo`.

    `start`: a converged Solution of the case to walk from (default: the
    default path's gait at ``options.speed``).  Returns ``{"case": ...,
    "converged": [rows sorted by speed], "limits": {"up": first speed that
    failed or None, "down": ...}, "events": [shrunk or flagged steps]}``.
    """
    optimizer = optimizer or Optimizer(print_every=0)
    if start is None:
        start = solve_default(options, optimizer=optimizer, printer=printer, check=False)
    if not start.success:
        raise RuntimeError(f"the case does not converge at its start speed "
                           f"{options.speed} m/s: {start.status}")
    base = SolveOptions.from_dict(start.options)
    rows = {round(start.speed, 4): _row(start)}
    limits, events = {}, []
    for direction, end in (("up", hi), ("down", lo)):
        walk = Continuation(optimizer, printer)
        last = walk.walk(start, lambda v: base.replace(speed=v), base.speed, end, "speed",
                         steps, visit=lambda v, s: rows.__setitem__(round(v, 4), _row(s)))
        limits[direction] = None if last.success else round(last.options["speed"], 4)
        events += [dict(e, direction=direction) for e in walk.events]
    return {"case": {"sci": base.body.sci, "hip_strength": base.body.hip_strength,
                     "max_slide": base.max_slide, "nodes": base.nodes,
                     "method": base.method},
            "converged": [rows[k] for k in sorted(rows)], "limits": limits,
            "events": events}


def label(case: dict) -> str:
    """A legend label of a mapped case."""
    s = case.get("hip_strength")
    name = "high SCI" if case["sci"] == "high" else (
        "low SCI" if s in (None, 1.0) else f"hip strength {s}")
    return name + ("" if case.get("max_slide") is not None else " (free slip)")


def plot_speed_maps(maps: list[dict], path) -> None:
    """J, cycle time, stride and crutch-stance fraction against speed, one line
    per mapped case (the JSON results of :func:`map_speed_range`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = [("J", "effort J"), ("cycle_time", "cycle time (s)"), ("stride", "stride (m)"),
            ("crutch_stance_fraction", "crutch-stance fraction")]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for result in maps:
        rows = result["converged"]
        v = [r["speed"] for r in rows]
        free = result["case"].get("max_slide") is None
        for ax, (key, _) in zip(axes.flat, keys):
            ax.plot(v, [r[key] for r in rows], "--" if free else "-", marker=".",
                    label=label(result["case"]))
    for ax, (_, name) in zip(axes.flat, keys):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("speed (m/s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Gaits along the speed (branch-following continuation, 100 nodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m optimize.speed_range",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--sci", choices=["low", "high"], default="low")
    parser.add_argument("--hip-strength", type=float, default=None)
    parser.add_argument("--speed", type=float, default=None,
                        help="start speed (default: that of the start gait)")
    parser.add_argument("--start", default=None, metavar="NPZ",
                        help="walk from this converged solution (default: the default path)")
    parser.add_argument("--free-slip", action="store_true",
                        help="no planted-contact bound (max_slide None)")
    parser.add_argument("--min", type=float, default=0.1, dest="lo")
    parser.add_argument("--max", type=float, default=1.5, dest="hi")
    parser.add_argument("--nodes", type=int, default=100)
    parser.add_argument("--json", default=None, help="write the result here")
    parser.add_argument("--figure", nargs="+", default=None, metavar=("PNG", "JSON"),
                        help="plot mapped results (JSON files) into PNG instead of mapping")
    args = parser.parse_args(argv)
    if args.figure:
        png, *files = args.figure
        plot_speed_maps([json.load(open(f)) for f in files], png)
        print(f"wrote {png}")
        return 0
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    start = None
    if args.start:
        from crutchenv.solution import Solution
        start = Solution.load(args.start)
        options = SolveOptions.from_dict(start.options)
    else:
        options = SolveOptions(Body(sci=args.sci, hip_strength=args.hip_strength),
                               speed=args.speed or SolveOptions.speed, nodes=args.nodes,
                               max_slide=None if args.free_slip else SolveOptions.max_slide)
    t0 = time.perf_counter()
    result = map_speed_range(options, args.lo, args.hi, printer=say, start=start)
    result["time_s"] = time.perf_counter() - t0
    result["strength"] = target_strength(options)
    for r in result["converged"]:
        print(f"{r['speed']:6.3f} m/s  J {r['J']:.4f}  cycle {r['cycle_time']:.2f} s  "
              f"stride {r['stride']:.2f} m  crutch stance {r['crutch_stance_fraction']:.2f}  "
              f"peak shoulder activation {r['peak_shoulder_activation']:.2f}")
    print(f"failed: up at {result['limits']['up']}, down at {result['limits']['down']} m/s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
