"""Benchmark: does the controller walk the gaits a user optimizes, beyond the
shipped ones?

For every hip strength (``--strengths``: 1, 0.75, 0.5, 0.25 and 0, which is high
SCI) and speed (``--speeds``: 0.4, 0.45, 0.5 m/s) it solves three variants along
the default path (``optimize.paths.solve_default``, as ``crutchgait optimize``
without ``--guess``):

- ``100 nodes``: the default problem;
- ``200 nodes``: the same on a finer mesh;
- ``brisk``: 100 nodes, a cycle of at most 1.2 s and 2 cm of swing clearance
  (``--max-cycle-time 1.2 --min-clearance 0.02``, as the shipped ``low_brisk``);

then validates each with ``--cycles`` closed-loop cycles (20) under its tracking
controller (``optimize.validate.validate``, as ``crutchgait validate FILE
--closed-loop``), walks it again without the controller's re-timing clock (as
``--no-retime``) and prints the README's table ("Controller", "Gaits beyond the
shipped ones"): J, cycle time, cycles walked with / without re-timing, and
"(local)" where the open-loop per-interval check failed; ``--json`` writes the
map (``crutchenv.walking_map``).  Solutions are kept in ``--out`` and reused by
a rerun (delete the folder to solve afresh); 15-30 minutes for all 45 on the
2-core machine.  Work is capped in IPOPT iterations, so the gaits do not depend
on the machine's load.

    python benchmarks/bench_user_gaits.py [--out user_gaits] [--cycles 20]
                                          [--strengths 1 0.5] [--speeds 0.4 0.5]
                                          [--json crutchenv/data/walking_map.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from crutchenv import walking_map
from crutchenv.atomic import write_json
from crutchenv.body import Body
from crutchenv.closed_loop import closed_loop
from crutchenv.solution import Solution
from optimize.paths import solve_default
from optimize.solve import Optimizer, SolveOptions
from optimize.validate import validate


def options(strength: float, speed: float, variant: str) -> SolveOptions:
    body = Body(sci="high") if strength == 0 else Body(hip_strength=strength)
    return SolveOptions(body, speed=speed, **walking_map.VARIANTS[variant])


def solved(path: Path, opts: SolveOptions) -> Solution | None:
    """The case's solution, from `path` if a former run saved it, else solved
    (and saved) now; None where the default path finds no gait."""
    failed = path.with_suffix(".failed")
    if path.exists():
        return Solution.load(path)
    if failed.exists():
        return None
    quiet = Optimizer(print_every=0, printer=lambda s: None)
    solution = solve_default(opts, optimizer=quiet, printer=lambda s: None)
    if not solution.success:
        failed.write_text(solution.status + "\n")
        return None
    solution.save(path)
    return solution


def measure(strength: float, speed: float, variant: str, solution: Solution | None,
            cycles: int) -> dict:
    """One record of the map (``crutchenv.walking_map``): the case, and for a
    gait its J, cycle time, open-loop verdict and the cycles walked with and
    without re-timing (`cycles` where the walk passed: every cycle walked and
    still advancing; else the cycle of the fall, or `cycles` less 0.01 for a
    walk that stalled)."""
    record = {"strength": strength, "speed": speed, "variant": variant,
              "sci": "high" if strength == 0 else "low"}
    if solution is None:
        return {**record, "gait": False}
    report = validate(solution, closed_loop_cycles=cycles)
    plain = closed_loop(solution, cycles=cycles, retime=False)
    return {**record, "gait": True, "J": round(float(solution.objective), 6),
            "cycle_time_s": round(float(solution.cycle_time), 4),
            "open_loop_passed": bool(report["open_loop_passed"]),
            "walked": _walked(report["closed_loop"], cycles),
            "walked_without_retime": _walked(plain, cycles)}


def _walked(result: dict, cycles: int) -> float:
    if result["passed"]:
        return cycles
    return round(min(result["closed_loop_cycles"], cycles - 0.01), 4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("user_gaits"))
    parser.add_argument("--json", type=Path, default=None,
                        help="write the map (crutchenv/data/walking_map.json is the one the "
                             "README's table and validate's advice quote)")
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument("--strengths", type=float, nargs="*", default=[1.0, 0.75, 0.5, 0.25, 0.0])
    parser.add_argument("--speeds", type=float, nargs="*", default=[0.4, 0.45, 0.5])
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    records = []
    for strength in args.strengths:
        for speed in args.speeds:
            t0 = time.perf_counter()
            for i, variant in enumerate(walking_map.VARIANTS):
                solution = solved(args.out / f"s{strength:g}_v{speed:g}_{i}.npz",
                                  options(strength, speed, variant))
                records.append(measure(strength, speed, variant, solution, args.cycles))
            print(f"# {strength:g}, {speed:g} m/s: {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    doc = {"kind": "crutchgait.walking_map", "version": 1, "cycles": args.cycles,
           "gaits": records}
    print(walking_map.table(doc))
    print(walking_map.summary(doc))
    if args.json is not None:
        write_json(args.json, doc, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
