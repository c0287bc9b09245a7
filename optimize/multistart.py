"""Multistart: the best gait of many diverse starts, with the table of all of them.

    result = multistart(SolveOptions(Body(sci="low")), starts=16, seed=0, folder="ms")
    result.best            # the converged Solution with the lowest J (on options.nodes)
    result.rows            # one dict per start (J, status, iterations, ...)

A gait optimum is local: IPOPT converges to the optimum nearest its start, and
this problem has many (the README's speed map shows branches whose J differs
severalfold).  A reported optimum is therefore the best of a documented search:

1. the *starts*: ``starts`` variants of the key-pose guess (start 0 the guess
   itself; the others drawn from ``seed``: phase-duration splits, cycle time,
   trunk lean, seeded noise on the key poses; :func:`start_variants`), each a
   cold solve (feasibility stage, then the cost), plus every shipped reference
   gait of the same phase sequence as a warm start (``references``);
2. run in parallel on :func:`crutchenv.executor.map_tasks` (a local process
   pool, or Dask with ``scheduler``), each on the mesh of ``start_nodes``
   (default :data:`START_NODES` = 40 intervals, or ``options.nodes`` when that
   is coarser: a start costs a fraction there, and in the measured case the
   search found as good an optimum; ``start_nodes=options.nodes`` is the
   all-fine search);
3. when ``start_nodes`` differs from ``options.nodes``: the ``refine`` best
   converged starts (by their J on the start mesh) re-solved on the requested
   mesh, warm from their start solutions, so the gait returned is an optimum
   of the requested mesh; if none of them gives one (or, with ``validated``,
   none that passes), the next ranked starts are refined one at a time until
   one does;
4. the best converged result returned (the lowest refined J; with
   ``validated``, the best whose mesh resolves its dynamics: the open-loop
   checks of :func:`optimize.validate.validate`, e.g. a per-interval error
   <= 1 mm, pass); every start recorded in the table (``<folder>/starts.csv``
   and ``.json``: its mesh, J and iterations there, the refined J and
   iterations), a failed start recorded, not fatal.

Work is capped in iterations (``max_iter`` per stage), never in wall time, so
the same call gives the same gait on an idle or a busy machine.  Each finished
start is saved (``<folder>/start-NN.npz``) and skipped when the same call is
run again (resume after Ctrl-C); a start whose options changed is re-solved.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from crutchenv.references import NAMES, reference_path
from crutchenv.atomic import write_json, write_text
from crutchenv.solution import Solution, SolutionError

from crutchenv.executor import map_tasks
from .guess import GuessVariant
from .phases import sequence
from .solve import Optimizer, SolveOptions

START_MAX_ITER = 1000    # IPOPT iterations per stage of a start
# The default mesh of the starts (the requested mesh when that is coarser).
# Measured on low SCI at 0.5 m/s, 16 key-pose starts + 3 shipped gaits, 100
# requested nodes, 2 workers (README "Benchmarks"): 40 nodes found the best
# optimum of the all-fine search (J 0.0666) with seeds 0 and 1 in about a third
# of its time; 50 (seed 0) and 30 (seed 1) missed it (J 0.0700, 0.0780).
START_NODES = 40
TABLE_COLUMNS = ("start", "kind", "nodes", "status", "success", "J", "iterations",
                 "cycle_time", "crutch_stance_fraction", "refined_J", "refined_iterations",
                 "validated", "best", "shares", "cycle_scale", "trunk_lean_deg", "noise",
                 "seed")


def start_variants(count: int, seed: int, phases: str = "swing-through"
                   ) -> list[GuessVariant]:
    """`count` deterministic variants of the key-pose guess; the first is the guess.

    Drawn from ``numpy.random.default_rng(seed)``: phase time shares from a
    Dirichlet distribution around the default shares (concentration 30), cycle
    time x U(0.75, 1.35), trunk lean N(0, 6 deg), and key-pose noise 0.03 rad
    with its own seed.
    """
    base = np.array([p.time_share for p in sequence(phases)])
    rng = np.random.default_rng(seed)
    out = [GuessVariant()]
    for i in range(1, count):
        shares = rng.dirichlet(30 * base / base.sum())
        out.append(GuessVariant(shares=tuple(round(float(s), 6) for s in shares),
                                cycle_scale=round(float(rng.uniform(0.75, 1.35)), 6),
                                trunk_lean=round(float(rng.normal(0, math.radians(6))), 6),
                                noise=0.03, seed=int(seed) * 1000 + i))
    return out[:count]


@dataclass
class StartTask:
    """One start: its number, kind ("key-pose" or "reference:<name>"), options
    (as a dict), the guess variant of a key-pose start and where to save it."""
    index: int
    kind: str
    options: dict
    variant: dict | None
    path: str


@dataclass
class MultistartResult:
    """The best solution (None if no start converged) and the table of starts."""
    best: Solution | None
    rows: list[dict] = field(default_factory=list)
    table: Path | None = None


def _describe(solution: Solution | None, task: StartTask) -> dict:
    v = task.variant or {}
    row = {"start": task.index, "kind": task.kind, "nodes": task.options["nodes"],
           "shares": " ".join(f"{s:.3f}" for s in v["shares"]) if v.get("shares") else "",
           "cycle_scale": v.get("cycle_scale", ""),
           "trunk_lean_deg": round(math.degrees(v["trunk_lean"]), 3) if v else "",
           "noise": v.get("noise", ""), "seed": v.get("seed", "")}
    if solution is None:
        return dict(row, status="error", success=False)
    if not solution.success:     # the last iterate of a failed start is no gait
        return dict(row, status=solution.status, success=False,
                    iterations=solution.iterations)
    return dict(row, status=solution.status, success=True,
                J=solution.objective, iterations=solution.iterations,
                cycle_time=solution.cycle_time,
                crutch_stance_fraction=solution.crutch_stance_fraction)


def run_start(task: StartTask) -> dict:
    """Solve one start and save it (module level: runs in pool workers). Never raises."""
    options = SolveOptions.from_dict(task.options)
    optimizer = Optimizer(print_every=0, printer=lambda s: None)
    try:
        if task.kind.startswith("reference:"):
            guess = Solution.load(reference_path(task.kind.split(":", 1)[1]))
            solution = optimizer.solve(options, guess=guess)
        else:
            solution = optimizer.solve(options, variant=GuessVariant(**_variant_args(task)))
    except Exception as exc:  # noqa: BLE001 - a failed start is recorded, not fatal
        return dict(_describe(None, task), status=f"error: {type(exc).__name__}: {exc}")
    solution.diagnostics["multistart_start"] = asdict(task)
    solution.save(task.path)
    return _describe(solution, task)


def _variant_args(task: StartTask) -> dict:
    v = dict(task.variant or {})
    if v.get("shares") is not None:
        v["shares"] = tuple(v["shares"])
    return v


def _tasks(options: SolveOptions, starts: int, seed: int, references, folder: Path
           ) -> list[StartTask]:
    opts = options.to_dict()
    tasks = []
    for i, variant in enumerate(start_variants(starts, seed, options.phases)):
        tasks.append(StartTask(i, "key-pose", opts, asdict(variant),
                               str(folder / f"start-{i:02d}.npz")))
    for name in references:
        path = reference_path(name)
        if not path.exists():
            continue
        try:
            ref = Solution.load(path)
        except SolutionError:
            continue
        if ref.options.get("phases") == options.phases:
            i = len(tasks)
            tasks.append(StartTask(i, f"reference:{name}", opts, None,
                                   str(folder / f"start-{i:02d}.npz")))
    return tasks


def _done(task: StartTask) -> dict | None:
    """The row of a start already solved with the same task (resume), else None."""
    path = Path(task.path)
    if not path.exists():
        return None
    try:
        solution = Solution.load(path)
    except SolutionError:
        return None
    if solution.diagnostics.get("multistart_start") != _plain(asdict(task)):
        return None
    return _describe(solution, task)


def _plain(obj):
    return json.loads(json.dumps(obj))


def multistart(options: SolveOptions, starts: int = 16, seed: int = 0, refine: int = 3,
               start_nodes: int | None = None, references: tuple[str, ...] = NAMES,
               folder: str | Path = "multistart", table: str | Path | None = None,
               workers: int | None = None, scheduler: str | None = None,
               validated: bool = False,
               printer: Callable[[str], None] = print) -> MultistartResult:
    """Solve `options` from many starts and return the best; see the module docstring.

    Args:
        options: the problem (mesh, method, body, speed, ...).
        starts: number of key-pose variants (the shipped references come on top).
        seed: draws the variants (same seed, same starts, same result).
        refine: how many of the best starts are refined on ``options.nodes``
            when ``start_nodes`` is another mesh (more when none of them gives
            a converged, or with ``validated`` a validated, gait there).
        start_nodes: mesh of the starts (None: ``min(options.nodes,
            START_NODES)``; ``options.nodes``: every start on the requested
            mesh, nothing to refine).
        references: shipped reference gaits also used as (warm) starts.
        folder: where the starts are saved (resumable).
        table: the table's CSV path (default ``<folder>/starts.csv``; a JSON
            copy with the options goes beside it).
        workers, scheduler: see :func:`crutchenv.executor.map_tasks`.
        validated: return the best (refined) start that also passes validation's
            open-loop checks (the others tried are marked ``validated`` False).
    """
    if starts < 1:
        raise ValueError(f"starts must be >= 1, got {starts}")
    if refine < 1:
        raise ValueError(f"refine must be >= 1, got {refine}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if start_nodes is None:
        start_nodes = min(options.nodes, START_NODES)
    coarse = options.replace(nodes=start_nodes,
                             max_iter=min(options.max_iter, START_MAX_ITER))
    tasks = _tasks(coarse, starts, seed, references, folder)
    rows: list[dict | None] = [_done(t) for t in tasks]
    todo = [t for t, r in zip(tasks, rows) if r is None]
    printer(f"multistart: {len(tasks)} starts ({len(tasks) - len(todo)} already solved) "
            f"at {coarse.nodes} nodes, seed {seed}")

    def report(i, row):
        rows[todo[i].index] = row
        J = f"J {row['J']:.4f}" if row.get("success") else row["status"]
        printer(f"multistart: start {row['start']:2d} ({row['kind']}): {J}")

    map_tasks(run_start, todo, workers=workers, scheduler=scheduler, on_result=report)
    best = _pick(options, coarse, tasks, rows, refine, printer, validated)
    table = _write_table(Path(table or folder / "starts.csv"), rows, best, options, seed)
    if best is not None:
        best.diagnostics["multistart"] = _summary(rows, seed, best, table, coarse.nodes)
    return MultistartResult(best, rows, table)


def _pick(options, coarse, tasks, rows, refine, printer, validated=False
          ) -> Solution | None:
    """The best converged start, refined on the requested mesh if it differs;
    with `validated`, the best that passes validation's open-loop checks.

    On a coarser start mesh the `refine` best starts (by their J there) are
    re-solved on ``options.nodes`` and the lowest refined J wins; if none of
    them gives a (validated) optimum there, the next ranked starts are refined
    one at a time until one does, so a search with converged starts never
    returns nothing for want of refinement."""
    ok = sorted((r for r in rows if r.get("success")), key=lambda r: (r["J"], r["start"]))
    if coarse.nodes == options.nodes:
        for row in ok:
            solution = Solution.load(tasks[row["start"]].path)
            if validated and not _passes_validation(solution, row, printer):
                continue
            solution.options = options.to_dict()
            return solution
        return None
    refiner = _Refiner(options, tasks, printer)
    for batch in [ok[:refine]] + [[r] for r in ok[refine:]]:
        refined = sorted(((s.objective, r["start"], r, s) for r, s in map(refiner, batch)
                          if s is not None), key=lambda t: (t[0], t[1]))
        for _, _, row, solution in refined:
            if validated and not _passes_validation(solution, row, printer):
                continue
            return solution
    return None


class _Refiner:
    """Re-solves a start on the requested mesh, warm from its saved solution;
    (row, solution or None), the row given its refined J (or status) and
    iterations."""

    def __init__(self, options, tasks, printer):
        self.options, self.tasks, self.printer = options, tasks, printer
        self.optimizer = Optimizer(print_every=0, printer=lambda s: None)

    def __call__(self, row):
        task = self.tasks[row["start"]]
        solution = self.optimizer.solve(self.options, guess=Solution.load(task.path))
        row["refined_J"] = solution.objective if solution.success else solution.status
        row["refined_iterations"] = solution.iterations
        self.printer(f"multistart: start {row['start']} refined on {self.options.nodes} "
                     f"nodes: {solution.status} after {solution.iterations} iterations, "
                     f"J {solution.objective:.4f} (J {row['J']:.4f} on {task.options['nodes']})")
        if not solution.success:
            return row, None
        solution.diagnostics["multistart_start"] = asdict(task)
        return row, solution


def _passes_validation(solution: Solution, row: dict, printer) -> bool:
    """Validation's open-loop checks (dynamics residual, MuJoCo vs the optimizer's
    integration, per-interval error, convergence); recorded in the row."""
    from .validate import validate
    report = validate(solution, cycles=1)
    failed = [k for k, c in report["checks"].items() if not c["passed"]]
    row["validated"] = not failed
    if failed:
        printer(f"multistart: start {row['start']} (J {solution.objective:.4f}) fails "
                f"validation ({', '.join(failed)}): not taken")
    return not failed


def _summary(rows, seed, best, table, start_nodes) -> dict:
    """The search in figures: the best start and its J (on the requested mesh),
    the spread of J of the converged starts (on the start mesh)."""
    Js = [r["J"] for r in rows if r.get("success")]
    start = best.diagnostics.get("multistart_start", {}).get("index")
    return {"seed": seed, "starts": len(rows), "converged": len(Js),
            "start_nodes": start_nodes, "nodes": best.options["nodes"],
            "refined": sum(r.get("refined_iterations") is not None for r in rows),
            "best_start": start, "J": best.objective,
            "J_min": min(Js), "J_median": float(np.median(Js)),
            "J_max": max(Js), "table": str(table)}


def _write_table(path: Path, rows, best, options, seed) -> Path:
    """The CSV table (one row per start) and a JSON copy with the options."""
    best_start = None if best is None else best.diagnostics.get(
        "multistart_start", {}).get("index")
    for r in rows:
        r["best"] = r["start"] == best_start
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=TABLE_COLUMNS, extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_text(path, buf.getvalue())
    doc = {"options": options.to_dict(), "seed": seed, "starts": rows}
    write_json(path.with_suffix(".json"), _plain(doc), indent=1)
    return path
