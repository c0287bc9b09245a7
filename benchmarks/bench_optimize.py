"""Benchmark: build and solve times of the predictive gait problem (IPOPT + MUMPS).

Rows (low SCI, 0.6 m/s, the reference mesh of 100 nodes unless --nodes):

1. trapezoidal, cold from the key-pose guess (feasibility stage, then effort);
2. Hermite-Simpson, cold from the key-pose guess (slow: --skip-hs-cold);
3. Hermite-Simpson warm-started from row 1's solution;
4. trapezoidal warm re-solve at a new speed, 0.6 -> 0.65 m/s, from row 1 with
   the same Optimizer (built problem and solver reused, as in a speed sweep);
5. high SCI at 0.6 m/s by ``optimize.paths.solve_default`` (the default path:
   a warm re-solve of the shipped high-SCI gait), target < 20 s (issue 5);
6. high SCI at 0.6 m/s cold from the key-pose guess (--skip-high skips 5-6).

``build`` is the NLP transcription (GaitProblem), ``total`` the whole call
(model, build, IPOPT solver creation, all stages), ``ipopt`` the stages alone.
Targets: cold < 15 s, warm < 3 s.

    python benchmarks/bench_optimize.py [--nodes 100] [--skip-hs-cold] [--skip-high]
"""

from __future__ import annotations

import argparse
import time

from optimize.solve import Optimizer, SolveOptions

COLD_TARGET, WARM_TARGET, HIGH_TARGET = 15.0, 3.0, 20.0   # s


def _row(label: str, solution, total: float, target: float | None) -> dict:
    """Table row of one timed solve (times in s)."""
    d = solution.diagnostics
    stages = d.get("stages", [])
    ok = "" if target is None else ("yes" if solution.success and total < target else "NO")
    return {"case": label, "status": solution.status,
            "iters": "+".join(str(s["iterations"]) for s in stages),
            "build": d.get("build_time") or 0.0, "ipopt": sum(s["time"] for s in stages),
            "total": total, "J": solution.objective,
            "viol": d.get("constraint_violation", float("nan")),
            "target": "" if target is None else f"<{target:g}", "met": ok}


def _timed(optimizer: Optimizer, options: SolveOptions, guess=None):
    """(solution, wall time in s) of one Optimizer.solve."""
    t0 = time.perf_counter()
    sol = optimizer.solve(options, guess=guess)
    return sol, time.perf_counter() - t0


def _print(rows: list[dict]) -> None:
    head = (f"{'case':<34} {'status':<28} {'iterations':>10} {'build':>6} {'ipopt':>7} "
            f"{'total':>7} {'J':>8} {'viol':>8} {'target':>6} {'met':>4}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:<34} {r['status']:<28} {r['iters']:>10} {r['build']:6.2f} "
              f"{r['ipopt']:7.2f} {r['total']:7.2f} {r['J']:8.4f} {r['viol']:8.1e} "
              f"{r['target']:>6} {r['met']:>4}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=100)
    ap.add_argument("--skip-hs-cold", action="store_true",
                    help="skip the cold Hermite-Simpson solve (minutes)")
    ap.add_argument("--skip-high", action="store_true",
                    help="skip the high-SCI default path (minutes)")
    ap.add_argument("--verbose", action="store_true", help="IPOPT progress on stderr")
    args = ap.parse_args()
    quiet = None if args.verbose else (lambda s: None)
    make = lambda: Optimizer(print_every=25 if args.verbose else 0, printer=quiet)  # noqa: E731
    n = args.nodes
    base = SolveOptions(sci="low", speed=0.6, nodes=n)
    rows = []

    trap_opt = make()
    trap, t = _timed(trap_opt, base)
    rows.append(_row(f"trapezoidal {n}, cold", trap, t, COLD_TARGET))
    _print(rows[-1:])
    hs_opts = base.replace(method="hermite-simpson")
    if not args.skip_hs_cold:
        sol, t = _timed(make(), hs_opts)
        rows.append(_row(f"hermite-simpson {n}, cold", sol, t, COLD_TARGET))
        _print(rows[-1:])
    if trap.success:
        sol, t = _timed(make(), hs_opts, guess=trap)
        rows.append(_row(f"hermite-simpson {n}, warm from trap", sol, t, None))
        warm, t = _timed(trap_opt, base.replace(speed=0.65), guess=trap)
        rows.append(_row(f"trapezoidal {n}, warm 0.6->0.65 m/s", warm, t, WARM_TARGET))
    else:
        print("note: the cold trapezoidal solve failed; warm rows skipped")
    notes = []
    if args.skip_high:
        notes.append("high SCI skipped (--skip-high)")
    else:
        from optimize.paths import solve_default
        high = SolveOptions(sci="high", speed=0.6, nodes=n)
        t0 = time.perf_counter()
        sol = solve_default(high, optimizer=make(), printer=lambda s: None)
        rows.append(_row(f"high SCI {n}, default path", sol, time.perf_counter() - t0,
                         HIGH_TARGET))
        _print(rows[-1:])
        notes.append("high SCI path: " + "; ".join(sol.diagnostics.get("path", [])))
        sol, t = _timed(make(), high)
        rows.append(_row(f"high SCI {n}, cold", sol, t, HIGH_TARGET))
    print()
    _print(rows)
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
