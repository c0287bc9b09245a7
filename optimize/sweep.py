"""Parameter sweeps: a resumable grid of predictive solves, run as continuation chains.

The spec and its cases are :mod:`optimize.sweep_spec` (``load_spec``,
``parse_spec``); the output folder (case files, ``index.csv``, the lock, the
resume) is :mod:`optimize.sweep_store`.  This module runs the chains.

Chains.  The first case of a chain (:meth:`~optimize.sweep_spec.SweepSpec.chains`)
starts from the shipped reference gait along the default continuation path
(:func:`optimize.paths.solve_default`, or a cold solve with
``start = "cold"``); every later case is warm-started from the converged case
earlier in its chain whose chain-axis value is nearest (ties: the latest), so
a failed case does not break the chain.  Chains are the units of parallel
work: a local process pool (one worker per core by default) or, with a Dask
scheduler address, a Dask cluster; each worker process keeps one
:class:`~optimize.solve.Optimizer` (its built-problem cache).

The parent process writes every file atomically as results arrive, so an
interrupted sweep loses at most the cases in flight.  Re-running skips
converged cases whose file loads and whose options match, and failed ones
unless ``retry_failed``.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from crutchenv.executor import WorkerDied, default_workers, emit, map_tasks, parent_alive
from crutchenv.solution import Solution

from .solve import Optimizer, SolveOptions
from .sweep_spec import Case, SweepSpec
from .sweep_store import (INDEX_NAME, clean_temp_files, index_row, lock_folder, plan,
                          save_case, solution_row, write_index)


# ------------------------------------------------------------------ the chain
@dataclass
class CaseResult:
    """What a worker reports for one case: the solution (None after an error),
    where its warm start came from, the wall time of the solve (s) and the row."""
    name: str
    solution: Solution | None
    warm_start: str
    solve_time: float
    status: str
    row: dict


@dataclass
class ChainTask:
    """A chain to run: ``cases`` with an action each ("solve", "done", "failed"),
    the converged solutions of the "done" ones (warm-start sources), the spec's
    chain axis, start method and validation flag."""
    chain: int
    cases: list[tuple[Case, str]]
    done: dict[str, Solution]
    chain_axis: str | None
    start: str
    validate: bool


_LOCAL = threading.local()


def _optimizer() -> Optimizer:
    """The worker's Optimizer (one per process and thread), quiet."""
    opt = getattr(_LOCAL, "optimizer", None)
    if opt is None:
        opt = _LOCAL.optimizer = Optimizer(print_every=0, printer=lambda s: None)
    return opt


def _nearest(converged: list[tuple[Any, str, Solution]], value) -> tuple[str, Solution] | None:
    """The converged case nearest in chain-axis value (ties and non-numbers: the latest)."""
    if not converged:
        return None

    def distance(v):
        try:
            a = [float(x) for x in (v if isinstance(v, list) else [v])]
            b = [float(x) for x in (value if isinstance(value, list) else [value])]
            return max(abs(p - q) for p, q in itertools.zip_longest(a, b, fillvalue=math.inf))
        except (TypeError, ValueError):
            return 0.0
    best = min(range(len(converged)), key=lambda i: (distance(converged[i][0]), -i))
    return converged[best][1], converged[best][2]


def _solve_case(case: Case, guess: tuple[str, Solution] | None, start: str
                ) -> tuple[Solution, str]:
    """Solve one case: warm from `guess` (name, solution) or by the start method."""
    from .paths import solve_default
    options = SolveOptions.from_dict(case.options)
    optimizer = _optimizer()
    if guess is not None and guess[1].options.get("phases") == options.phases:
        return continue_from(guess[1], options, optimizer), guess[0]
    if start == "cold":
        return optimizer.solve(options), "cold"
    return solve_default(options, optimizer, printer=lambda s: None), "default-path"


def continue_from(neighbour: Solution, options: SolveOptions, optimizer: Optimizer
                  ) -> Solution:
    """`options` reached from a converged neighbour case: by branch-following
    continuation (:class:`optimize.paths.Continuation`) when the two differ in the
    speed or in one hip strength alone, else by one warm start."""
    from .paths import (SPEED_STEPS, STRENGTH_STEPS, Continuation, with_strength,
                        target_strength)
    base = SolveOptions.from_dict(neighbour.options)
    walk = Continuation(optimizer, lambda s: None)
    same = {k: v for k, v in options.to_dict().items() if k not in ("speed", "sci",
                                                                      "hip_strength")}
    if any(base.to_dict().get(k) != v for k, v in same.items()):
        return optimizer.solve(options, guess=neighbour)
    s0, s1 = target_strength(base), target_strength(options)
    if base.speed != options.speed and (s0, base.body.sci) == (s1, options.body.sci):
        solution = walk.walk(neighbour, lambda v: options.replace(speed=v), base.speed,
                             options.speed, "speed", SPEED_STEPS)
    elif base.speed == options.speed and None not in (s0, s1) and s0 != s1:
        solution = walk.walk(neighbour, lambda v: with_strength(options, v), s0, s1,
                             "hip strength", STRENGTH_STEPS)
    else:
        return optimizer.solve(options, guess=neighbour)
    if solution.success:
        solution.options = options.to_dict()     # the same problem, named as the case
    solution.diagnostics["path"] = walk.log
    solution.diagnostics["path_events"] = walk.events
    return solution


def run_chain(task: ChainTask, sink: Callable[[CaseResult], None] | None = None
              ) -> list[CaseResult]:
    """Run one chain of cases in order; report each finished case to `sink`
    (default :func:`crutchenv.executor.emit`: to the sweep process, as it finishes).

    The same function runs in-process, in a pool worker and on a Dask worker
    (a task of :func:`crutchenv.executor.map_tasks`).  A case that fails (or
    raises) is reported and the chain goes on, warm-starting from the nearest
    converged case before it.  Returns all results of the chain.
    """
    report = sink or emit
    converged: list[tuple[Any, str, Solution]] = []
    results = []
    for case, action in task.cases:
        value = case.params.get(task.chain_axis) if task.chain_axis else None
        if action == "done":
            converged.append((value, case.name, task.done[case.name]))
            continue
        if action != "solve":
            continue
        if not parent_alive():
            break  # the sweep process is gone: stop instead of solving for nobody
        result = _run_case(case, _nearest(converged, value), task)
        results.append(result)
        report(result)
        if result.solution is not None and result.solution.success:
            converged.append((value, case.name, result.solution))
    return results


def _run_case(case: Case, guess, task: ChainTask) -> CaseResult:
    """Solve, measure and describe one case (never raises)."""
    t0 = time.perf_counter()
    source = guess[0] if guess else ("cold" if task.start == "cold" else "default-path")
    try:
        solution, source = _solve_case(case, guess, task.start)
    except Exception as exc:  # noqa: BLE001 - a case error must not stop the sweep
        elapsed = time.perf_counter() - t0
        status = f"error: {type(exc).__name__}: {exc}"
        row = {"status": status, "success": False, "solve_time_s": elapsed,
               "warm_start": source, "chain": task.chain}
        return CaseResult(case.name, None, source, elapsed, status, row)
    if _SIGINT["seen"]:   # CasADi turned a Ctrl-C during IPOPT into a failed status
        raise KeyboardInterrupt
    elapsed = time.perf_counter() - t0
    row = solution_row(solution, validate=task.validate and solution.success)
    row.update({"solve_time_s": elapsed, "warm_start": source, "chain": task.chain})
    solution.diagnostics["sweep"] = {"case": case.name, "params": case.params,
                                     "case_options": case.options, "row": row}
    return CaseResult(case.name, solution, source, elapsed, solution.status, row)



@dataclass
class SweepResult:
    """Outcome of :func:`run_sweep`: counts, the index path and its rows."""
    output: Path
    index: Path
    total: int
    converged: int
    failed: int
    skipped: int
    solved_now: int
    lost: int
    elapsed: float
    rows: list[dict]

    @property
    def complete(self) -> bool:
        """True if every case has a result (converged or failed)."""
        return self.lost == 0



def _fmt_time(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class _Collector:
    """The parent's side: writes each result's files and the index, prints progress."""

    def __init__(self, spec: SweepSpec, rows: dict, to_solve: int, workers: int, printer):
        self.spec, self.rows, self.printer = spec, rows, printer
        self.by_name = {c.name: c for c in spec.cases()}
        self.to_solve, self.workers = to_solve, workers
        self.handled: set[str] = set()
        self.converged = self.failed = 0
        self.t0 = time.perf_counter()
        self.chain_left: dict[int, int] = {}

    def write_index(self) -> None:
        order = [c.name for c in self.spec.cases() if c.name in self.rows]
        write_index(self.spec.output / INDEX_NAME, list(self.spec.axes),
                    [self.rows[n] for n in order])

    def handle(self, result: CaseResult) -> None:
        """Persist one case's result (once; duplicates are ignored)."""
        if result.name in self.handled or result.name not in self.by_name:
            return
        self.handled.add(result.name)
        case = self.by_name[result.name]
        file = save_case(self.spec.output, case, result.solution)
        if result.solution is not None and result.solution.success:
            self.converged += 1
        else:
            self.failed += 1
        self.rows[case.name] = index_row(case, result.row, file)
        self.write_index()
        self.chain_left[case.chain] = self.chain_left.get(case.chain, 1) - 1
        self._progress(result)

    def _progress(self, result: CaseResult) -> None:
        n = self.converged + self.failed
        elapsed = time.perf_counter() - self.t0
        left = self.to_solve - n
        chains_left = sum(1 for v in self.chain_left.values() if v > 0)
        running = min(self.workers, chains_left, left)
        eta = f"~{_fmt_time(elapsed / n * left)}" if n and left else "0:00"
        obj = f"J={result.row.get('objective'):.4g}" if isinstance(
            result.row.get("objective"), float) else ""
        self.printer(f"[{n}/{self.to_solve}] {result.name}: {result.status} {obj} "
                     f"({result.solve_time:.1f} s, from {result.warm_start}) | done "
                     f"{self.converged}, failed {self.failed}, running {running}, elapsed "
                     f"{_fmt_time(elapsed)}, remaining {eta}")


def run_sweep(spec: SweepSpec, workers: int | None = None, scheduler: str | None = None,
              retry_failed: bool = False, printer: Callable[[str], None] | None = None
              ) -> SweepResult:
    """Run (or resume) a sweep; returns its :class:`SweepResult`.

    Args:
        spec: from :func:`optimize.sweep_spec.load_spec` / ``parse_spec``.
        workers: local pool size (default ``os.cpu_count()``); with 1 (or a
            single chain to run) the chains run in this process.  Ignored with
            `scheduler`.  The pool starts its workers with "spawn": a script
            that calls this must guard its top level with
            ``if __name__ == "__main__":``.
        scheduler: a Dask scheduler address (``tcp://host:8786``): run the chains
            on that cluster (its workers need this package installed; results
            come back to this process, which writes every file).
        retry_failed: re-solve cases recorded as failed (default: keep them).
            Cases that raised an error (no iterate saved) are always retried.
        printer: progress lines (default: stderr).
    """
    printer = printer or (lambda s: print(s, file=sys.stderr, flush=True))
    out = spec.output
    out.mkdir(parents=True, exist_ok=True)
    lock = lock_folder(out)
    try:
        clean_temp_files(out)
        actions, rows, done = plan(spec, retry_failed)
        tasks = _tasks(spec, actions, done)
        to_solve = sum(1 for a in actions.values() if a == "solve")
        workers = max(1, int(workers or default_workers()))
        parallel = len(tasks) if scheduler else min(workers, len(tasks))
        collector = _Collector(spec, rows, to_solve, max(parallel, 1), printer)
        for task in tasks:
            collector.chain_left[task.chain] = sum(1 for _, a in task.cases if a == "solve")
        where = f"on {scheduler}" if scheduler else f"with {parallel} worker(s)"
        printer(f"sweep: {len(actions)} cases in {len(spec.chains())} chain(s) along "
                f"{spec.chain_axis or '-'}; {len(actions) - to_solve} already done or failed, "
                f"{to_solve} to solve {where}")
        collector.write_index()
        if tasks:
            _run_chains(tasks, parallel, scheduler, collector)
        collector.write_index()
        return _summary(spec, collector, len(actions) - to_solve, printer)
    finally:
        lock.close()


def _summary(spec: SweepSpec, collector: _Collector, skipped: int, printer) -> SweepResult:
    """The SweepResult of a finished run, and its summary line."""
    elapsed = time.perf_counter() - collector.t0
    final = [collector.rows[c.name] for c in spec.cases() if c.name in collector.rows]
    n_ok = sum(1 for r in final if r.get("success"))
    solved = len(collector.handled)
    result = SweepResult(spec.output, spec.output / INDEX_NAME, len(spec.cases()), n_ok,
                         len(final) - n_ok, skipped, solved, len(spec.cases()) - len(final),
                         elapsed, final)
    printer(f"sweep: {result.total} cases: {result.converged} converged, {result.failed} "
            f"failed, {result.lost} unfinished; {solved} solved now in {_fmt_time(elapsed)}, "
            f"{skipped} kept from earlier runs; index {result.index}")
    return result


def _tasks(spec: SweepSpec, actions: dict, done: dict) -> list[ChainTask]:
    """One task per chain that has cases to solve, longest first."""
    tasks = []
    for k, chain in enumerate(spec.chains()):
        cases = [(c, actions[c.name]) for c in chain]
        if any(a == "solve" for _, a in cases):
            tasks.append(ChainTask(chain[0].chain, cases,
                                   {c.name: done[c.name] for c, a in cases if a == "done"},
                                   spec.chain_axis, spec.start, spec.validate))
    tasks.sort(key=lambda t: -sum(1 for _, a in t.cases if a == "solve"))
    return tasks


def _run_chains(tasks: list[ChainTask], workers: int, scheduler: str | None,
                collector: _Collector) -> None:
    """Run the chains on the shared executor: in this process (``workers`` 1),
    on a local pool or on Dask.  Each case reaches the collector as it finishes
    (run_chain emits it) and again with its chain's results (ignored then)."""
    def chain_done(i, results):
        for r in results:
            collector.handle(r)

    def chain_failed(i, exc):
        collector.printer(f"sweep: chain {tasks[i].chain} failed: {type(exc).__name__}: "
                          f"{exc}")

    serial = scheduler is None and workers <= 1
    try:
        with _catch_sigint() if serial else contextlib.nullcontext():
            map_tasks(run_chain, tasks, workers=workers, scheduler=scheduler,
                      on_result=chain_done, on_error=chain_failed,
                      on_message=collector.handle)
    except WorkerDied:
        collector.printer("sweep: a worker process died; the cases in flight are lost "
                          "(re-run the sweep to finish them)")


_SIGINT = {"seen": False}


@contextlib.contextmanager
def _catch_sigint():
    """While chains run in this process: a Ctrl-C stops the sweep.  CasADi
    catches the KeyboardInterrupt of a Ctrl-C during IPOPT and reports the
    status NonIpopt_Exception_Thrown, which would record the case as failed (and
    a resume would keep it) and go on with the next case; the flag makes
    _run_case raise instead, so the case stays unfinished."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        _SIGINT["seen"] = True
        raise KeyboardInterrupt

    _SIGINT["seen"] = False
    old = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        _SIGINT["seen"] = False
