"""Benchmark: sweep throughput (cases per minute) and warm vs cold starts.

Runs one grid (default 5 hip strengths x 4 speeds = 20 cases at 100 nodes,
validation off) twice: in one process (``workers=1``) and on the local pool
(``--workers``, default 2), and reports cases per minute and the speed-up
(the two runs must agree on every status and objective).  Then it solves a
few of the cases cold (key-pose guess, feasibility stage, then the effort
cost) and compares their time with the warm-started solves of the same cases
in the sweep.  The machine's load average is printed: on a shared machine the
speed-up is only as good as the free cores.

    python benchmarks/bench_sweep.py                 # the full benchmark (minutes)
    python benchmarks/bench_sweep.py --nodes 40 --strengths 3 --speeds 2   # quick
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

from optimize.solve import Optimizer, SolveOptions
from optimize.sweep import run_sweep
from optimize.sweep_spec import parse_spec
from optimize.sweep_store import read_index

STRENGTHS = [1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4]
SPEEDS = [0.6, 0.7, 0.5, 0.8, 0.9]


def _grid(args, output: Path) -> dict:
    return {"output": str(output), "nodes": args.nodes, "validate": args.validate,
            "axes": {"hip_strength": STRENGTHS[:args.strengths],
                     "speed": sorted(SPEEDS[:args.speeds])}}


def _cpu() -> float:
    """CPU seconds used so far by this process and its finished children."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), \
        resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _run(args, output: Path, workers: int) -> tuple[float, float, list[dict]]:
    """Wall time (s), CPU time (s) of a fresh sweep, and its index rows."""
    spec = parse_spec(_grid(args, output))
    c0, t0 = _cpu(), time.perf_counter()
    result = run_sweep(spec, workers=workers, printer=lambda s: None)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    if not result.complete:
        raise RuntimeError(f"the sweep in {output} did not finish")
    return wall, cpu, read_index(output)[1]


def _same(rows_a: list[dict], rows_b: list[dict]) -> bool:
    a = {r["case"]: r for r in rows_a}
    return all(a[r["case"]]["status"] == r["status"] and
               (r["objective"] is None or
                math.isclose(a[r["case"]]["objective"], r["objective"], rel_tol=1e-6))
               for r in rows_b)


def _cold(rows: list[dict], count: int) -> list[tuple[str, float, float, str]]:
    """Cold solves of `count` warm-started converged cases: (case, warm s, cold s, status)."""
    warm = [r for r in rows if r["success"] and r["warm_start"] not in ("default-path", "cold")]
    count = min(count, len(warm))  # spread over the grid: a diagonal of strengths/speeds
    picked = [warm[min(len(warm) - 1, i * len(warm) // count + i)] for i in range(count)]
    optimizer = Optimizer(print_every=0, printer=lambda s: None)
    out = []
    from crutchenv.solution import Solution
    for r in picked:
        options = SolveOptions.from_dict(Solution.load(Path(r["_dir"]) / r["file"]).options)
        t0 = time.perf_counter()
        sol = optimizer.solve(options)
        out.append((r["case"], r["solve_time_s"], time.perf_counter() - t0, sol.status))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--nodes", type=int, default=100)
    parser.add_argument("--strengths", type=int, default=5, help=f"<= {len(STRENGTHS)}")
    parser.add_argument("--speeds", type=int, default=4, help=f"<= {len(SPEEDS)}")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cold", type=int, default=4, help="cases to re-solve cold")
    parser.add_argument("--validate", action="store_true", help="validate every case too")
    args = parser.parse_args()
    n = args.strengths * args.speeds
    print(f"grid: {args.strengths} strengths x {args.speeds} speeds = {n} cases, "
          f"{args.nodes} nodes; {os.cpu_count()} cores; load average "
          f"{os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory() as tmp:
        t1, c1, rows1 = _run(args, Path(tmp) / "serial", 1)
        tn, cn, rows_n = _run(args, Path(tmp) / "pool", args.workers)
        ok = sum(1 for r in rows1 if r["success"])
        print(f"\n{'run':<22}{'wall s':>9}{'cases/min':>11}{'CPU s':>9}{'CPU/wall':>10}")
        print(f"{'one process':<22}{t1:9.1f}{n / t1 * 60:11.1f}{c1:9.1f}{c1 / t1:10.2f}")
        print(f"{f'pool, {args.workers} workers':<22}{tn:9.1f}{n / tn * 60:11.1f}{cn:9.1f}"
              f"{cn / tn:10.2f}")
        print(f"speed-up {t1 / tn:.2f}x with {args.workers} workers; {ok}/{n} converged; "
              f"same results: {_same(rows1, rows_n)}")
        first = [r["solve_time_s"] for r in rows1 if r["warm_start"] == "default-path"]
        warm = [r["solve_time_s"] for r in rows1 if r["warm_start"] != "default-path"
                and r["success"]]
        print(f"\nper case (one process): warm-started from a neighbour {statistics.mean(warm):.2f}"
              f" s (median {statistics.median(warm):.2f}, {len(warm)} cases); first of a chain "
              f"(default path from the reference) {statistics.mean(first):.2f} s "
              f"({len(first)} cases)")
        for r in rows1:
            r["_dir"] = str(Path(tmp) / "serial")
        cold = _cold(rows1, args.cold)
        if cold:
            print(f"\n{'case':<30}{'warm s':>8}{'cold s':>8}  cold status")
            for name, w, c, status in cold:
                print(f"{name:<30}{w:8.2f}{c:8.2f}  {status}")
            ratio = statistics.mean(c for _, _, c, _ in cold) / \
                statistics.mean(w for _, w, _, _ in cold)
            print(f"cold/warm time: {ratio:.1f}x")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
