"""Benchmark: solve times of the predictive gait problem (IPOPT + MUMPS), issue 13's rows.

Rows (100 trapezoidal nodes, 0.5 m/s (the default) unless said; the shipped gaits keep their
primal-dual points):

1. re-solve of each shipped gait at its own settings: ``first`` includes the
   model, the NLP build and the IPOPT solver creation, ``again`` reuses them
   (a built Optimizer, as in every continuation step);
2. warm 0.05 m/s speed step from the shipped low-SCI gait (built Optimizer), and
   a warm hip-strength step 1 -> 0.9 from it, built and with a fresh Optimizer
   (a hip strength above 0 is an NLP parameter: one build serves a strength path);
3. the default path of low SCI to 1.0 m/s, the whole ``crutchgait optimize
   --speed 1.0`` command in a subprocess (target also: J <= 0.30);
4. low SCI cold from the key-pose guess (feasibility stage, then effort);
5. Hermite-Simpson warm-started from the shipped low-SCI gait;
6. with ``--multistart``: ``multistart`` of 16 starts (+ the shipped gaits) on
   2 workers, its default search (the starts on a coarse mesh, the best few
   refined on the 100 nodes; ``iters`` is the whole search's IPOPT iterations);
   with ``--all-fine`` also the search with every start on 100 nodes, for
   comparison (4-9 minutes more).

    python benchmarks/bench_optimize.py [--multistart [--all-fine]] [--verbose]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from crutchenv.body import Body
from crutchenv.references import NAMES, load_reference
from crutchenv.solution import Solution
from optimize.paths import with_strength
from optimize.solve import Optimizer, SolveOptions

TARGETS = {"resolve": 0.5, "step": 1.0, "path": 30.0, "cold": 10.0, "multistart": 180.0}
PATH_J_TARGET = 0.30


def _row(label, solution, seconds, target=None, extra="") -> dict:
    met = "" if target is None else ("yes" if solution.success and seconds <= target else "NO")
    return {"case": label, "status": solution.status, "iters": solution.iterations,
            "seconds": seconds, "J": solution.objective,
            "target": "" if target is None else f"<={target:g}", "met": met, "note": extra}


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def _print(rows) -> None:
    head = (f"{'case':<44} {'status':<26} {'iters':>6} {'seconds':>8} {'J':>8} "
            f"{'target':>7} {'met':>4}  note")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:<44} {r['status']:<26} {r['iters']:>6} {r['seconds']:8.2f} "
              f"{r['J']:8.4f} {r['target']:>7} {r['met']:>4}  {r['note']}", flush=True)


def _path_command(tmp: Path, *extra: str):
    """The whole default-path command to 1.0 m/s, as a user runs it (``extra``
    arguments on top, e.g. ``--max-slide none``)."""
    out = tmp / "low10.npz"
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "crutchenv.cli", "optimize", "--sci", "low",
                           "--speed", "1.0", "--print-every", "0", "-o", str(out), *extra],
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        print(done.stdout[-2000:], done.stderr[-2000:])
    return Solution.load(out if out.exists() else out.with_name("low10.failed.npz")), seconds


def _multistart_row(start_nodes, target=TARGETS["multistart"]) -> dict:
    """16 key-pose starts + the shipped gaits on 2 workers (start mesh: multistart's
    default, or `start_nodes`); iters counts every start and refinement."""
    from optimize.multistart import multistart
    with tempfile.TemporaryDirectory() as tmp:
        res, t = _timed(multistart, SolveOptions(Body(sci="low")), starts=16, seed=0,
                        start_nodes=start_nodes, folder=tmp, workers=2, printer=lambda s: None)
    ms = res.best.diagnostics["multistart"]
    iters = sum((r.get("iterations") or 0) + (r.get("refined_iterations") or 0)
                for r in res.rows)
    mesh = (f"starts on {ms['start_nodes']} nodes, {ms['refined']} refined on {ms['nodes']}"
            if ms["start_nodes"] != ms["nodes"] else f"all starts on {ms['nodes']} nodes")
    row = _row("multistart, 16 starts + shipped, 2 workers", res.best, t,
               target, f"{mesh}; {ms['converged']}/{ms['starts']} converged, "
               f"J {ms['J_min']:.4f}..{ms['J_max']:.4f} on {ms['start_nodes']} nodes")
    row["iters"] = iters
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--multistart", action="store_true", help="also time a 16-start multistart")
    ap.add_argument("--all-fine", action="store_true", help="with --multistart: also time "
                    "the search with every start on the 100 nodes (start_nodes=100)")
    ap.add_argument("--verbose", action="store_true", help="IPOPT progress on stderr")
    args = ap.parse_args()
    printer = None if args.verbose else (lambda s: None)
    make = lambda: Optimizer(print_every=25 if args.verbose else 0, printer=printer)  # noqa: E731
    rows = []
    for name in NAMES:
        ref = load_reference(name)
        options = SolveOptions.from_dict(ref.options)
        opt = make()
        first, t_first = _timed(opt.solve, options, guess=ref)
        again, t_again = _timed(opt.solve, options, guess=ref)
        rel = abs(again.objective - ref.objective) / ref.objective
        rows.append(_row(f"re-solve {name}.npz (built)", again, t_again, TARGETS["resolve"],
                         f"first call {t_first:.2f} s incl. build; |dJ|/J {rel:.1e}"))
        _print(rows[-1:])
        if name == "low":
            v = options.speed
            step, t = _timed(opt.solve, options.replace(speed=v + 0.05), guess=ref)
            rows.append(_row(f"warm step {v:g} -> {v + 0.05:g} m/s (built)", step, t,
                             TARGETS["step"]))
            _print(rows[-1:])
            weaker = with_strength(options, 0.9)
            step, t = _timed(opt.solve, weaker, guess=ref)
            _, t_fresh = _timed(make().solve, weaker, guess=ref)
            rows.append(_row("warm step hip strength 1 -> 0.9 (built)", step, t,
                             TARGETS["step"], f"{t_fresh:.2f} s with a fresh Optimizer "
                             f"(its NLP and solver build)"))
            _print(rows[-1:])
    with tempfile.TemporaryDirectory() as tmp:
        sol, t = _path_command(Path(tmp))
        met_J = "J target met" if sol.objective <= PATH_J_TARGET else "J target NOT met"
        rows.append(_row("crutchgait optimize --speed 1.0 (command)", sol, t, TARGETS["path"],
                         f"{met_J} (<= {PATH_J_TARGET}); cycle {sol.cycle_time:.2f} s"))
        _print(rows[-1:])
    with tempfile.TemporaryDirectory() as tmp:      # the law the J target was set on
        sol, t = _path_command(Path(tmp), "--max-slide", "none")
        met_J = "J target met" if sol.objective <= PATH_J_TARGET else "J target NOT met"
        rows.append(_row("same, --max-slide none (free slip, skates)", sol, t,
                         TARGETS["path"], f"{met_J} (<= {PATH_J_TARGET}); cycle "
                         f"{sol.cycle_time:.2f} s"))
        _print(rows[-1:])
    cold, t = _timed(make().solve, SolveOptions(Body(sci="low")))
    stages = "+".join(str(s["iterations"]) for s in cold.diagnostics["stages"])
    rows.append(_row("low SCI cold from the key-pose guess", cold, t, TARGETS["cold"],
                     f"stages {stages} iterations"))
    _print(rows[-1:])
    hs, t = _timed(make().solve, SolveOptions(Body(sci="low"), method="hermite-simpson"),
                   guess=load_reference("low"))
    rows.append(_row("hermite-simpson, warm from low.npz", hs, t))
    _print(rows[-1:])
    if args.multistart:
        rows.append(_multistart_row(None))
        _print(rows[-1:])
        if args.all_fine:
            rows.append(_multistart_row(100, target=None))     # for comparison
            _print(rows[-1:])
    print()
    _print(rows)


if __name__ == "__main__":
    main()
