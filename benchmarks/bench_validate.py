"""Benchmark: open-loop MuJoCo replay and validation report of one gait cycle.

Times (best of ``--repeat``, wall and CPU) for a 100-node solution:

- ``replay``: one cycle at dt 1e-4 (~20k RK4 steps with ``mujoco.rollout``)
  including the ground reaction forces and contact heights at every step;
- ``validate, 1 cycle``: replay plus the whole report (dynamics residual,
  CasADi RK4 integration, one-interval errors, events), target < 1 s;
- ``validate, 5 cycles``: the default (time to fall over 5 cycles; a gait that
  falls in the first cycle stops there).

It prints the replay's drift too.  Without a file it solves the reference case
first (low SCI, 0.5 m/s (the default), 100 nodes; its time is printed separately).

    python benchmarks/bench_validate.py [solutions/low.npz] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

from crutchenv.model import load_model
from crutchenv.replay import replay
from crutchenv.solution import Solution
from optimize.validate import validate


def _best(fn, repeat: int) -> tuple[float, float, object]:
    """(best wall s, CPU s of that run, last result) of ``fn()`` over ``repeat`` calls."""
    best, cpu, out = float("inf"), float("nan"), None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall = time.perf_counter() - t0
        if wall < best:
            best, cpu = wall, time.process_time() - c0
    return best, cpu, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("solution", nargs="?", help="solution .npz (default: solve the case)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if args.solution:
        solution = Solution.load(args.solution)
    else:
        from optimize.solve import Optimizer, SolveOptions
        t0 = time.perf_counter()
        solution = Optimizer(print_every=0).solve(SolveOptions(nodes=100))
        print(f"solved the reference case (cold, 100 nodes): {time.perf_counter() - t0:.1f} s, "
              f"{solution.status}")
    model = load_model(solution.body)
    print(f"solution: {solution.n_nodes} nodes, {solution.options.get('method')}, cycle "
          f"{solution.cycle_time:.3f} s")
    print(f"{'what':<28}{'wall s':>9}{'cpu s':>9}")
    wall, cpu, rep = _best(lambda: replay(solution, model, stop_on_fall=False), args.repeat)
    print(f"{'replay (1 cycle, dt 1e-4)':<28}{wall:>9.3f}{cpu:>9.3f}   {rep.t.size - 1} steps")
    wall, cpu, rpt = _best(lambda: validate(solution, model, cycles=1), args.repeat)
    print(f"{'validate, 1 cycle':<28}{wall:>9.3f}{cpu:>9.3f}   target < 1 s")
    wall, cpu, rpt5 = _best(lambda: validate(solution, model), args.repeat)
    print(f"{'validate, 5 cycles':<28}{wall:>9.3f}{cpu:>9.3f}")
    mi, lo = rpt["model_integration"], rpt["local"]
    print(f"\ndynamics residual {rpt['dynamics_residual']:.2e}; one cycle: max "
          f"{rpt['max_mm']:.3g} mm {rpt['max_deg']:.3g} deg, RMS {rpt['rms_mm']:.3g} mm "
          f"{rpt['rms_deg']:.3g} deg (until a fall: {rpt5['time_to_fall_s']} s); CasADi RK4 vs "
          f"MuJoCo {mi['difference_max_mm']:.2e} mm; one interval {lo['local_max_mm']:.3g} mm "
          f"{lo['local_max_deg']:.3g} deg; passed {rpt['passed']}")


if __name__ == "__main__":
    main()
