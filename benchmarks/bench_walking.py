"""Benchmark: how robustly the controller walks every shipped gait, and what each
part of its design contributes.

For every gait in ``crutchenv/data/*.npz`` (or the files named), walks
``--cycles`` cycles (20) unperturbed at the default physics (1 ms
BDF2) from the gait's crutch strike, and from ``--seeds`` noisy starts
(reset noise ``--noise``, 0.002), under:

- the shipped design (nominal projected onto the physics, continuous clock at
  3 ms per step);
- ``no projection`` (``projection_iterations=0``: linearized along the
  collocation gait itself);
- ``no re-timing`` (the reference indexed by the environment's clock);
- ``clock rate R`` for each ``--rates`` (the clock's largest correction per
  10 ms step, s).

It prints, per gait and design, the cycles walked from the exact start, the
noisy starts that walk every cycle, and the largest deviation from the gait's
orbit (mm of hip height, deg).  These are the figures of the README's
"Controller" section; the outcomes turn on details (the margins are narrow),
so they are measured, not asserted (``tests/test_closed_loop.py`` asserts 20
cycles of the shipped design on every shipped gait).

    python benchmarks/bench_walking.py [--cycles 20] [--seeds 6] [--noise 0.002]
                                       [--rates 0.001 0.005 0.01] [SOLUTION.npz ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from crutchenv.closed_loop import closed_loop
from crutchenv.controller import GaitController
from crutchenv.env import CrutchGaitEnv
from crutchenv.references import data_dir
from crutchenv.solution import Solution


def noisy_walks(solution: Solution, controller: GaitController, cycles: int, seeds: int,
                noise: float) -> int:
    """How many of ``seeds`` noisy starts walk ``cycles`` cycles without a fall."""
    walked = 0
    n_steps = None
    for seed in range(seeds):
        env = CrutchGaitEnv(solution.body, reference=solution, reset_noise_scale=noise)
        n_steps = n_steps or int(round(cycles * solution.cycle_time / env.dt))
        controller.reset()
        env.reset(seed=seed)
        terminated = False
        for _ in range(n_steps):
            _, _, terminated, _, _ = env.step(controller.act(env))
            if terminated:
                break
        env.close()
        walked += not terminated
    return walked


def designs(rates) -> list[tuple[str, dict]]:
    """(label, GaitController keyword arguments) of the designs compared."""
    out = [("shipped design", {}), ("no projection", {"projection_iterations": 0}),
           ("no re-timing", {"retime": False})]
    out += [(f"clock rate {rate * 1e3:g} ms", {"retime_rate": rate}) for rate in rates]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("solutions", nargs="*", type=Path)
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--noise", type=float, default=0.002)
    parser.add_argument("--rates", type=float, nargs="*", default=[0.001, 0.005, 0.01])
    args = parser.parse_args()
    paths = args.solutions or sorted(data_dir().glob("*.npz"))
    print(f"# {args.cycles} cycles at the default physics; noisy starts: reset noise "
          f"{args.noise:g}, seeds 0-{args.seeds - 1}")
    print(f"{'gait':<10} {'design':<20} {'exact start':>12} {'noisy':>7} "
          f"{'orbit mm':>9} {'deg':>6} {'wall s':>7}")
    for path in paths:
        solution = Solution.load(path)
        for label, kwargs in designs(args.rates):
            t0 = time.perf_counter()
            controller = GaitController(solution, **kwargs)
            r = closed_loop(solution, cycles=args.cycles, controller=controller)
            noisy = noisy_walks(solution, controller, args.cycles, args.seeds, args.noise)
            print(f"{path.stem:<10} {label:<20} {r['closed_loop_cycles']:>12.2f} "
                  f"{noisy:>4}/{args.seeds:<2} {r['closed_loop_orbit_max_mm']:>9.1f} "
                  f"{r['closed_loop_orbit_max_deg']:>6.2f} {time.perf_counter() - t0:>7.1f}",
                  flush=True)


if __name__ == "__main__":
    main()
