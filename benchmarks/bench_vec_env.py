"""Benchmark: CrutchGait-v0 throughput as vector environments (gymnasium.make_vec).

Random actions (the vector action space, seeded), autoreset by the vector env.
Rows: one plain environment (``gymnasium.make``), then ``make_vec`` in "sync" mode
(all sub-environments in this process: one core) and "async" mode (one worker
process per sub-environment), for several ``num_envs``, at the default physics
(1 ms BDF2, 10 steps per 10 ms control step), ``IMPLICITFAST_PHYSICS`` (the
MJCF's own 1 ms implicitfast), ``FAST_PHYSICS`` (2 ms implicitfast) and
``ACCURATE_PHYSICS`` (0.05 ms semi-implicit Euler, 200 steps per control step).  Printed: environment steps per second summed over the
sub-environments, and per core used (sync: 1; async: min(num_envs, cores)).
The load average is printed too: on a shared machine the figures are noisy.

    python benchmarks/bench_vec_env.py [--seconds 3] [--num-envs 1 2 4]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym

import crutchenv  # noqa: F401  (registers CrutchGait-v0, loads the plugins)
from crutchenv.env import ACCURATE_PHYSICS, FAST_PHYSICS, IMPLICITFAST_PHYSICS


def steps_per_second(envs, seconds: float, vector: bool) -> float:
    """Environment steps per wall second over about ``seconds`` of random stepping."""
    envs.reset(seed=0)
    envs.action_space.seed(0)
    n_sub = envs.num_envs if vector else 1
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(10):
            _, _, terminated, truncated, _ = envs.step(envs.action_space.sample())
            if not vector and (terminated or truncated):
                envs.reset()
        steps += 10 * n_sub
    return steps / (time.perf_counter() - t0)


def cases(num_envs: list[int]):
    for physics_name, physics in (("default", {}), ("implicitf", IMPLICITFAST_PHYSICS),
                                  ("fast", FAST_PHYSICS), ("accurate", ACCURATE_PHYSICS)):
        yield physics_name, "make", 1, lambda p=physics: gym.make("CrutchGait-v0", **p)
        for mode in ("sync", "async"):
            for n in num_envs:
                yield physics_name, mode, n, (lambda p=physics, m=mode, k=n: gym.make_vec(
                    "CrutchGait-v0", num_envs=k, vectorization_mode=m, **p))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per row")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 2, 4])
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    print(f"cores {cores}, load average {os.getloadavg()[0]:.2f} (start)")
    print(f"{'physics':9s} {'mode':6s} {'envs':>4s} {'steps/s':>9s} {'per core':>9s}")
    for physics, mode, n, make in cases(args.num_envs):
        envs = make()
        try:
            rate = steps_per_second(envs, args.seconds, vector=(mode != "make"))
        finally:
            envs.close()
        used = min(n, cores) if mode == "async" else 1
        print(f"{physics:9s} {mode:6s} {n:4d} {rate:9.0f} {rate / used:9.0f}")
    print(f"load average {os.getloadavg()[0]:.2f} (end)")


if __name__ == "__main__":
    main()
