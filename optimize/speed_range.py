"""Map the speeds at which a case admits a gait (issue 5's feasible range).

    python -m optimize.speed_range --sci high
    python -m optimize.speed_range --hip-strength 0.5 --nodes 100 --json range.json

From the case at its default-path speed (0.6 m/s), walk the speed up and then
down in steps of ``--step`` m/s, each a warm start from the last converged
gait (a failed step is retried at half size, as on the default path), and
report every speed reached with its effort J, cycle time and crutch-stance
fraction.  The range ends where a step fails even after halving: the
optimizer found no gait *locally*; a different path might.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from .paths import Continuation, solve_default, target_strength
from .solve import Optimizer, SolveOptions


def _row(solution) -> dict:
    return {"speed": round(solution.speed, 4), "J": solution.objective,
            "cycle_time": solution.cycle_time,
            "crutch_stance_fraction": solution.crutch_stance_fraction,
            "peak_shoulder_activation": float(solution.act[:, 4:].max())}


def map_speed_range(options: SolveOptions, step: float = 0.05, lo: float = 0.1,
                    hi: float = 1.5, optimizer: Optimizer | None = None,
                    printer=print) -> dict:
    """Walk the speed from ``options.speed`` up to `hi` and down to `lo`.

    Returns ``{"case": ..., "converged": [rows sorted by speed], "limits":
    {"up": first failed speed or None, "down": ...}}``.
    """
    optimizer = optimizer or Optimizer(print_every=0)
    start = solve_default(options, optimizer=optimizer, printer=printer, check=False)
    if not start.success:
        raise RuntimeError(f"the case does not converge at its start speed "
                           f"{options.speed} m/s: {start.status}")
    rows = {round(start.speed, 4): _row(start)}
    limits = {}
    for direction, end in (("up", hi), ("down", lo)):
        solution, limits[direction] = start, None
        path = Continuation(optimizer, printer)
        sign = 1 if direction == "up" else -1
        while sign * (end - solution.speed) > 1e-9:
            target = solution.speed + sign * min(step, abs(end - solution.speed))
            nxt = path.walk(solution, lambda v: options.replace(speed=v),
                            [solution.speed, target], "speed")
            if not nxt.success:
                limits[direction] = round(target, 4)
                break
            solution = nxt
            rows[round(solution.speed, 4)] = _row(solution)
    return {"case": {"sci": options.sci, "hip_strength": options.hip_strength,
                     "nodes": options.nodes, "method": options.method},
            "converged": [rows[k] for k in sorted(rows)], "limits": limits}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m optimize.speed_range",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--sci", choices=["low", "high"], default="low")
    parser.add_argument("--hip-strength", type=float, default=None)
    parser.add_argument("--speed", type=float, default=0.6, help="start speed (default 0.6)")
    parser.add_argument("--step", type=float, default=0.05, help="speed step, m/s")
    parser.add_argument("--min", type=float, default=0.1, dest="lo")
    parser.add_argument("--max", type=float, default=1.5, dest="hi")
    parser.add_argument("--nodes", type=int, default=100)
    parser.add_argument("--json", default=None, help="write the result here")
    args = parser.parse_args(argv)
    options = SolveOptions(sci=args.sci, hip_strength=args.hip_strength, speed=args.speed,
                           nodes=args.nodes)
    t0 = time.perf_counter()
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    result = map_speed_range(options, args.step, args.lo, args.hi, printer=say)
    result["time_s"] = time.perf_counter() - t0
    result["strength"] = target_strength(options)
    for r in result["converged"]:
        print(f"{r['speed']:6.3f} m/s  J {r['J']:.4f}  cycle {r['cycle_time']:.2f} s  "
              f"crutch stance {r['crutch_stance_fraction']:.2f}  "
              f"peak shoulder activation {r['peak_shoulder_activation']:.2f}")
    print(f"failed: up at {result['limits']['up']}, down at {result['limits']['down']} m/s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
