"""Benchmark: wall time of the standard perturbation battery, serial vs parallel.

Runs the battery of ``crutchgait perturb`` (48 trials for the shipped low-SCI
gait: baseline, pushes of 5-80 N s both ways at the middle of the 4 phases,
+-2 and +-5 cm steps, 3 hip-weakness levels; 1 + 1 + 5 cycles each, the
default physics) twice in one process, once serially and once with a process
pool (default one worker per core), checks that both give the same outcomes
(the simulation is deterministic), and prints the wall times, their ratio and
the controller's gain computation time, and the times of the gain caches
(in memory, on disk) against a fresh computation (moved here from
tests/test_controller.py, where wall-time bounds failed at random on a loaded
machine).

    python benchmarks/bench_perturb.py [--workers N] [--quick] [SOLUTION.npz]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import mujoco

from crutchenv import perturb as pt
from crutchenv.commands.perturb import run_battery
from crutchenv.controller import GaitController, clear_cache, compute_gains
from crutchenv.env import DEFAULT_PHYSICS
from crutchenv.references import reference_path
from crutchenv.solution import Solution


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
    parser.add_argument("solution", type=Path, nargs="?", default=reference_path("low_noslip"))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--quick", action="store_true", help="3 trials, 2 cycles after")
    args = parser.parse_args()

    solution = Solution.load(args.solution)
    cycles = 2 if args.quick else pt.BATTERY_CYCLES
    trials = {"s": pt.battery_trials(solution, quick=args.quick)}
    clear_cache()
    t0 = time.perf_counter()
    controller = GaitController(solution)
    gains_wall = time.perf_counter() - t0
    controllers, solutions = {"s": controller}, {"s": solution}
    bench_gains_cache(solution)

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}; mujoco {mujoco.__version__}; {args.solution}: "
          f"{len(trials['s'])} trials, 1 + 1 + {cycles} cycles, physics {DEFAULT_PHYSICS}")
    print(f"controller gains: {controller.gains.compute_time:.2f} s "
          f"({gains_wall:.2f} s with the model), {len(controller.gains.t)} knots")
    wall, outcome = {}, {}
    for label, workers in (("serial", 1), ("parallel", args.workers)):
        t0 = time.perf_counter()
        res = run_battery(solutions, trials, controllers, DEFAULT_PHYSICS, cycles, workers)
        wall[label] = time.perf_counter() - t0
        outcome[label] = [(r["name"], r["survived"]) for r in res["s"]]
        cpu = sum(r["wall_s"] for r in res["s"])
        print(f"{label:<9} workers {workers:>2}: wall {wall[label]:7.1f} s "
              f"(trials' own time {cpu:.1f} s), survived "
              f"{sum(ok for _, ok in outcome[label])}/{len(outcome[label])}")
    same = outcome["serial"] == outcome["parallel"]
    print(f"serial / parallel wall time = {wall['serial'] / wall['parallel']:.2f} "
          f"with {args.workers} workers; outcomes identical: {same}")


if __name__ == "__main__":
    main()
