"""Perturbation battery: how robustly does a predicted gait walk under feedback?

Each solution is walked in the MuJoCo environment by the stabilizing periodic
LQR controller (crutchenv.controller, gains designed for the solution's own
body) through a standard battery of independent trials, each one cycle of
unperturbed walking, then the perturbation, then 5 more cycles:

  * pushes on the trunk, forward and backward, of 5, 10, 20, 40 and 80 N s
    (applied over 0.1 s), starting at the middle of each of the 4 gait phases;
  * a step up and a step down of 2 cm and 5 cm, half a stride ahead of the
    crutch tips;
  * hip weakness (hip muscle strength 0.75, 0.5, 0.25; full-strength low-SCI
    solutions only), the controller still designed for full strength;
  * and the unperturbed baseline.

With no solution named, it runs every shipped gait (crutchenv/data/*.npz).

A trial is survived if the body did not fall (the environment's termination:
trunk angle or hip height out of range) and still walks at its end (the hip
advanced at least half a stride in the last cycle).  The tables (stdout) list
every trial, the largest push survived per direction and phase (the
largest impulse that, with every smaller one, was survived) and the survival
per phase (pushes of that phase survived, of 2 x the number of impulses);
--json writes all of it (``summary.per_phase``).  Progress goes to stderr.  The trials run in parallel, one process
per core by default (--workers 1: serially).

The simulation is the environment's default (1 ms BDF2 inside mj_step,
crutchenv.env.DEFAULT_PHYSICS); --implicitfast uses the MJCF's own 1 ms
implicitfast step (IMPLICITFAST_PHYSICS, the default before BDF2),
--fast-physics 2 ms implicitfast (FAST_PHYSICS), coarser (see the simulation
paragraph of crutchenv/env.py and the README's "Physics step").  The full
battery of one low-SCI solution is 48 trials, about 1 s of CPU each (50 s
serially on one core).

Examples:
    crutchgait perturb --json results/perturb.json      # every shipped gait
    crutchgait perturb crutchenv/data/low.npz --json results/perturb_low.json
    crutchgait perturb low.npz high.npz          # both side by side
    crutchgait perturb low.npz --quick --workers 1
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("solutions", type=Path, nargs="*",
                        help="solution files (.npz); several are run side by side "
                             "(default: every shipped gait, crutchenv/data/*.npz)")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="write every trial's result and the summary as JSON")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes (default: one per core; 1 = serial)")
    parser.add_argument("--quick", action="store_true",
                        help="3 trials per solution (baseline, +10 and -80 N s in mid "
                             "crutch stance) and 2 cycles after the perturbation")
    parser.add_argument("--cycles", type=int, default=None, metavar="N",
                        help="cycles walked after the perturbation's cycle (default 5; "
                             "2 with --quick)")
    parser.add_argument("--impulses", type=str, default=None, metavar="J,J,...",
                        help="push impulses, N s (default 5,10,20,40,80)")
    physics = parser.add_mutually_exclusive_group()
    physics.add_argument("--fast-physics", action="store_true",
                         help="simulate with 2 ms implicitfast (crutchenv.env.FAST_PHYSICS: "
                              "faster, coarser) instead of the default 1 ms BDF2")
    physics.add_argument("--implicitfast", action="store_true",
                         help="simulate with the MJCF's own 1 ms implicitfast step "
                              "(crutchenv.env.IMPLICITFAST_PHYSICS, the default before BDF2)")
    physics.add_argument("--second-order", action="store_true",
                         help="1 ms BDF2 inside mj_step: the default (kept for scripts "
                              "that name it)")
    parser.add_argument("--no-retime", action="store_true",
                        help="the controller without its re-timing clock (the reference at "
                             "the environment's clock; README 'Gaits beyond the shipped ones')")
    parser.add_argument("--gains-cache", type=Path, default=None, metavar="DIR",
                        help="keep the controller gains in DIR (gains_<hash>.npz) and "
                             "reuse them on later runs")


# ----------------------------------------------------------------------------- workers

def _labels(paths: list[Path]) -> list[str]:
    """Short unique labels for the solution files (their stems, else the paths)."""
    stems = [p.stem for p in paths]
    return stems if len(set(stems)) == len(stems) else [str(p) for p in paths]


def _mark(r: dict | None) -> str:
    if r is None:
        return "-"
    if r["survived"]:
        return "ok"
    return f"fell {r['cycles_walked']:.1f}" if r["fell"] else "stalled"


def _union(groups) -> list:
    """The items of several iterables, each once, in order of first appearance."""
    return list(dict.fromkeys(item for group in groups for item in group))


def print_tables(labels: list[str], trials: dict, results: dict, out=None) -> None:
    """Every trial (rows) by solution (columns), then the largest pushes and
    the survival per phase; to ``out`` (default: the current ``sys.stdout``)."""
    if out is None:
        out = sys.stdout       # looked up now: a default bound at import goes stale
    names = _union([t.name for t in trials[label]] for label in labels)
    by_name = {label: {r["name"]: r for r in results[label]} for label in labels}
    w = max(len(n) for n in names) + 2
    cw = max(12, *(len(label) + 2 for label in labels))
    print("trial".ljust(w) + "".join(label.rjust(cw) for label in labels), file=out)
    for n in names:
        print(n.ljust(w) + "".join(_mark(by_name[label].get(n)).rjust(cw)
                                   for label in labels), file=out)
    print(file=out)
    print("largest push survived (N s; every smaller one survived too)", file=out)
    from crutchenv.battery import largest_push_survived, per_phase
    largest = {label: largest_push_survived(results[label]) for label in labels}
    keys = _union(largest[label] for label in labels)
    kw = max([len(f"{d} @ {p}") for d, p in keys] + [10]) + 2
    print("push".ljust(kw) + "".join(label.rjust(cw) for label in labels), file=out)
    for d, p in sorted(keys, key=lambda k: (k[0] != "forward", keys.index(k))):
        cells = "".join((f"{largest[label][(d, p)]:g}" if (d, p) in largest[label] else "-")
                        .rjust(cw) for label in labels)
        print(f"{d} @ {p}".ljust(kw) + cells, file=out)
    print(file=out)
    print("pushes survived per phase (largest forward / backward, N s)", file=out)
    phases = {label: per_phase(results[label]) for label in labels}
    order = _union(phases[label] for label in labels)
    pw = max([len(n) for n in order] + [10]) + 2
    cw2 = max(cw, 18)
    print("phase".ljust(pw) + "".join(label.rjust(cw2) for label in labels), file=out)
    for name in order:
        cells = []
        for label in labels:
            row = phases[label].get(name)
            cells.append("-" if row is None else
                         f"{row['survived']}/{row['trials']} ({row['largest_forward_Ns']:g}/"
                         f"{row['largest_backward_Ns']:g})")
        print(name.ljust(pw) + "".join(c.rjust(cw2) for c in cells), file=out)
    print(file=out)
    print("survived".ljust(kw) + "".join(
        f"{sum(r['survived'] for r in results[label])}/{len(results[label])}".rjust(cw)
        for label in labels), file=out)
    for label in labels:
        base = by_name[label].get("baseline")
        if base is not None and not base["survived"]:
            print(f"note: {label}: the unperturbed baseline did not survive; the controller "
                  f"does not walk this gait, so its other trials say nothing about "
                  f"robustness", file=out)


# ----------------------------------------------------------------------------- run

def _impulses(text: str | None):
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--impulses must be numbers separated by commas, got {text!r}") \
            from None
    if not vals or any(v <= 0 for v in vals):
        raise ValueError(f"--impulses must be positive N s values, got {text!r}")
    return tuple(sorted(vals))


def run(args) -> int:
    from crutchenv import battery as pt
    from crutchenv.atomic import write_json
    from crutchenv.battery import run_battery
    from crutchenv.env import DEFAULT_PHYSICS, FAST_PHYSICS, IMPLICITFAST_PHYSICS
    from crutchenv.solution import Solution

    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    cycles = args.cycles if args.cycles is not None else (2 if args.quick else pt.BATTERY_CYCLES)
    if cycles < 1:
        raise ValueError(f"--cycles must be >= 1, got {cycles}")
    impulses = _impulses(args.impulses) or pt.BATTERY_IMPULSES
    physics = dict(FAST_PHYSICS if args.fast_physics else
                   IMPLICITFAST_PHYSICS if args.implicitfast else DEFAULT_PHYSICS)
    physics_label = ("2 ms implicitfast" if args.fast_physics else
                     "1 ms implicitfast" if args.implicitfast else "default 1 ms BDF2")
    paths = _solution_paths(args.solutions)
    labels = _labels(paths)
    solutions = {label: Solution.load(path) for label, path in zip(labels, paths)}
    trials = {label: pt.battery_trials(sol, impulses=impulses, quick=args.quick)
              for label, sol in solutions.items()}
    controllers, gains_info = _controllers(solutions, args.gains_cache, not args.no_retime)
    total = sum(len(t) for t in trials.values())
    print(f"crutchgait perturb: {total} trials, {workers} worker(s), "
          f"{physics_label} physics, "
          f"{pt.SETTLE_CYCLES} + 1 + {cycles} cycles each"
          f"{', re-timing off' if args.no_retime else ''}", file=sys.stderr, flush=True)

    def progress(done, n, label, r):
        print(f"[{done:>{len(str(n))}}/{n}] {label}: {r['name']}: "
              f"{'survived' if r['survived'] else _mark(r)} ({r['wall_s']:.1f} s)",
              file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    results = run_battery(solutions, trials, controllers, physics, cycles, workers, progress)
    wall = time.perf_counter() - t0
    print_tables(labels, trials, results)
    print(f"\nwall time {wall:.1f} s for {total} trials ({workers} worker(s))")

    if args.json is not None:
        doc = {
            "kind": "crutchgait.perturb", "version": 1,
            "physics": physics or {"timestep": "model default", "integrator": "model default"},
            "settle_cycles": pt.SETTLE_CYCLES, "cycles_after": cycles,
            "push_duration_s": pt.PUSH_DURATION, "impulses_Ns": list(impulses),
            "workers": workers, "wall_s": wall, "retime": not args.no_retime,
            "solutions": {label: {"path": str(path), "controller": gains_info[label],
                                  "summary": pt.summarize(results[label]),
                                  "trials": results[label]}
                          for label, path in zip(labels, paths)},
        }
        write_json(args.json, doc, indent=2)
        print(f"wrote {args.json}")
    return 0


def _solution_paths(named: list[Path]) -> list[Path]:
    """The solution files named, or every shipped gait (crutchenv/data/*.npz)."""
    if named:
        return list(named)
    from crutchenv.references import data_dir
    paths = sorted(data_dir().glob("*.npz"))
    if not paths:
        raise FileNotFoundError(f"no shipped gaits (*.npz) in {data_dir()}; name a "
                                f"solution file")
    return paths


def _controllers(solutions: dict, cache_dir, retime: bool) -> tuple[dict, dict]:
    """A :class:`~crutchenv.controller.GaitController` per solution at the
    environment's control period (with or without its re-timing clock), and
    what its gains cost and do (reported to stderr and in the JSON):
    ({label: controller}, {label: info})."""
    from crutchenv.controller import GaitController
    from crutchenv.env import CONTROL_PERIOD
    controllers, gains_info = {}, {}
    for label, sol in solutions.items():
        t0 = time.perf_counter()
        ctrl = GaitController(sol, dt=CONTROL_PERIOD, cache_dir=cache_dir, retime=retime)
        g = ctrl.gains
        controllers[label] = ctrl
        gains_info[label] = {"compute_s": g.compute_time, "wall_s": time.perf_counter() - t0,
                             "closed_loop_rho": g.closed_loop_rho,
                             "open_loop_rho": g.open_loop_rho, "knots": len(g.t)}
        print(f"crutchgait perturb: {label}: controller gains in "
              f"{time.perf_counter() - t0:.2f} s (linear one-cycle growth "
              f"{g.open_loop_rho:.3g} open loop, {g.closed_loop_rho:.3g} closed loop)",
              file=sys.stderr, flush=True)
    return controllers, gains_info
