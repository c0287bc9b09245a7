"""Benchmark: wall time of the standard perturbation battery, per shipped gait.

Runs the battery of ``crutchgait perturb`` (for a full-strength low-SCI gait 48
trials: baseline, pushes of 5-80 N s both ways at the middle of the 4 phases,
+-2 and +-5 cm steps, 3 hip-weakness levels; 1 + 1 + 5 cycles each) at the
default physics (1 ms BDF2; ``--implicitfast``: IMPLICITFAST_PHYSICS, the
default before BDF2) on a process pool (default one worker per core) for every
gait in ``crutchenv/data/*.npz`` (or the files named), and
prints per gait the wall time against the target (<= 20 s for 48 trials on 2
cores), the survival and the survival per phase.  ``--serial`` also runs each
battery serially and checks that the outcomes are the same (the simulation is
deterministic).  It also times the controller's gain caches (in memory, on disk)
against a fresh computation (moved here from tests/test_controller.py, where
wall-time bounds failed at random on a loaded machine).

    python benchmarks/bench_perturb.py [--workers N] [--serial] [--quick] [--bdf2] [SOLUTION.npz ...]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import mujoco

from crutchenv import battery as pt
from crutchenv.battery import per_phase, run_battery
from crutchenv.controller import GaitController
from crutchenv.env import DEFAULT_PHYSICS, IMPLICITFAST_PHYSICS
from crutchenv.gains import clear_cache, compute_gains
from crutchenv.references import data_dir
from crutchenv.solution import Solution

TARGET_S = 20.0       # for 48 trials on 2 cores


def bench_gains_cache(solution: Solution) -> None:
    """Wall time of compute_gains: computed, from the in-memory cache, from disk."""
    with tempfile.TemporaryDirectory() as folder:
        clear_cache()
        t0 = time.perf_counter()
        gains = compute_gains(solution, cache_dir=folder)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        compute_gains(solution)
        memory = time.perf_counter() - t0
        clear_cache()
        t0 = time.perf_counter()
        compute_gains(solution, cache_dir=folder)
        disk = time.perf_counter() - t0
    clear_cache()
    print(f"gains: computed {cold:.2f} s (of which Riccati etc. {gains.compute_time:.2f} s), "
          f"in-memory cache {memory * 1e3:.2f} ms, from disk {disk * 1e3:.1f} ms "
          f"(the tests used to require < 10 s, < 0.5 s and < 0.5 s + half the computation)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("solutions", type=Path, nargs="*")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--serial", action="store_true", help="also run serially")
    parser.add_argument("--quick", action="store_true", help="3 trials, 2 cycles after")
    parser.add_argument("--implicitfast", action="store_true",
                        help="at IMPLICITFAST_PHYSICS (the MJCF's own 1 ms implicitfast) "
                             "instead of the default 1 ms BDF2")
    args = parser.parse_args()
    physics = IMPLICITFAST_PHYSICS if args.implicitfast else DEFAULT_PHYSICS
    paths = args.solutions or sorted(data_dir().glob("*.npz"))
    cycles = 2 if args.quick else pt.BATTERY_CYCLES
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}; mujoco {mujoco.__version__}; physics "
          f"{physics}; 1 + 1 + {cycles} cycles per trial; {args.workers} workers")
    bench_gains_cache(Solution.load(paths[0]))
    for path in paths:
        solution = Solution.load(path)
        trials = {"s": pt.battery_trials(solution, quick=args.quick)}
        clear_cache()
        t0 = time.perf_counter()
        controller = GaitController(solution)
        gains_wall = time.perf_counter() - t0
        runs = [("parallel", args.workers)] + ([("serial", 1)] if args.serial else [])
        outcome = {}
        for label, workers in runs:
            t0 = time.perf_counter()
            res = run_battery({"s": solution}, trials, {"s": controller}, physics,
                              cycles, workers)["s"]
            wall = time.perf_counter() - t0
            outcome[label] = [(r["name"], r["survived"]) for r in res]
            n = len(res)
            scaled = wall * 48 / n
            ok = sum(r["survived"] for r in res)
            print(f"{path.name}: {label:<8} {workers:>2} worker(s): {wall:6.1f} s for {n} "
                  f"trials ({scaled:.1f} s per 48; target <= {TARGET_S:g} s on 2 cores: "
                  f"{'met' if scaled <= TARGET_S else 'MISSED'}); survived {ok}/{n}; "
                  f"gains {gains_wall:.2f} s")
            if label == "parallel":
                phases = per_phase(res)
                print("    per phase: " + ", ".join(
                    f"{name} {row['survived']}/{row['trials']} (largest "
                    f"{row['largest_forward_Ns']:g} fwd / {row['largest_backward_Ns']:g} bwd N s)"
                    for name, row in phases.items()))
        if args.serial:
            print(f"    outcomes serial == parallel: {outcome['serial'] == outcome['parallel']}")


if __name__ == "__main__":
    main()
