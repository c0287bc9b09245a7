"""Parameter sweeps: a resumable grid of predictive solves, run as continuation chains.

A sweep spec (TOML) names fixed :class:`~optimize.solve.SolveOptions` values
and, in its ``[axes]`` table, lists of values; the grid is their Cartesian
product.  Example (``examples/sweep.toml`` documents every key)::

    output = "sweep-out"          # folder, relative to the current directory
    nodes = 40
    [axes]
    hip_strength = [1.0, 0.5]
    speed = [0.9, 1.0]

Chains.  The cases are grouped into *chains*: one per combination of the
other axes, running along the *chain axis* (``chain = "..."``; default
``hip_strength`` if it is an axis, else the first axis) in the order its
values are listed.  The first case of a chain starts from the shipped
reference gait along the default continuation path
(:func:`optimize.paths.solve_default`, or a cold solve with
``start = "cold"``); every later case is warm-started from the converged case
earlier in its chain whose chain-axis value is nearest (ties: the latest), so
a failed case does not break the chain.  Chains are the units of parallel
work: a local process pool (one worker per core by default) or, with a Dask
scheduler address, a Dask cluster; each worker process keeps one
:class:`~optimize.solve.Optimizer` (its built-problem cache).

Output folder.  ``<case>.npz`` per converged case, named from its axis values
(``hip_strength=0.5_speed=0.9.npz``); ``<case>.failed.npz`` holds the last
iterate of a case that did not converge (never the case file); ``index.csv``
has one row per finished case (see :data:`INDEX_COLUMNS`; the columns between
``case`` and ``status`` are the axes, in spec order).  The parent process
writes every file atomically as results arrive, so an interrupted sweep loses
at most the cases in flight.  Re-running skips converged cases whose file
loads and whose options match, and failed ones unless ``retry_failed``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import io
import itertools
import json
import math
import os
import pickle
import queue as queue_mod
import re
import signal
import sys
import threading
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from crutchenv.atomic import write_text
from crutchenv.model import ACTUATORS
from crutchenv.solution import Solution, SolutionError

from crutchenv.executor import terminate_pool
from .solve import Optimizer, SolveOptions

INDEX_NAME = "index.csv"
LOCK_NAME = ".sweep.lock"
START_METHODS = ("default", "cold")
OPTION_FIELDS = tuple(f.name for f in dataclasses.fields(SolveOptions))
SPEC_KEYS = ("output", "axes", "chain", "start", "validate") + OPTION_FIELDS
_INT_FIELDS = {"p", "nodes", "max_iter"}
_STR_FIELDS = {"sci", "method", "phases"}

VALIDATION_KEYS = ("validation_passed", "rms_mm", "max_mm", "rms_deg", "max_deg",
                   "dynamics_residual", "time_to_fall_s")
#: Columns of index.csv after ``case`` and the axes.  Units: s, m, m/s; activations
#: 0..1 (peak over the nodes, time-mean); forces in body weights; validation
#: figures from :func:`optimize.validate.validate` (mm, deg; empty when it is not
#: available, the case failed, or ``validate = false``); ``solve_time_s`` is the
#: wall time of the case's solve (its continuation path included), ``iterations``
#: the IPOPT iterations of its last solve; ``warm_start`` the case it started
#: from, or ``default-path`` / ``cold``; ``file`` the solution file (``.failed.npz``
#: for the last iterate of a failed case; empty after an error).
INDEX_COLUMNS = (
    ["status", "success", "objective", "cycle_time_s", "stride_m", "speed_m_s",
     "crutch_stance_fraction"]
    + [f"peak_act_{a}" for a in ACTUATORS]
    + ["mean_act_shoulder_flexors", "mean_act_shoulder_extensors",
       "peak_tip_force_bw", "peak_foot_force_bw",
       "loaded_slide_foot_m", "loaded_slide_crutch_tip_m",
       "friction_work_foot_J", "friction_work_crutch_tip_J"]
    + list(VALIDATION_KEYS)
    + ["solve_time_s", "iterations", "warm_start", "chain", "file"])


# ------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Case:
    """One grid point: ``name`` (file stem), ``params`` (axis -> value), ``options``
    (the full SolveOptions dict), ``chain`` (chain number) and ``index`` (grid row)."""
    index: int
    name: str
    params: dict
    options: dict
    chain: int


@dataclass
class SweepSpec:
    """A parsed sweep: fixed options, axes (ordered), chain axis, start method."""
    output: Path
    fixed: dict
    axes: dict[str, list]
    chain_axis: str | None
    start: str = "default"
    validate: bool = True
    source: Path | None = None
    _cases: list[Case] | None = field(default=None, repr=False, compare=False)

    def cases(self) -> list[Case]:
        """All cases in grid order (the product of the axes, last axis fastest)."""
        if self._cases is None:
            self._cases = _build_cases(self)
        return self._cases

    def chains(self) -> list[list[Case]]:
        """The cases grouped into chains, each in continuation order."""
        chains: dict[int, list[Case]] = {}
        for case in self.cases():
            chains.setdefault(case.chain, []).append(case)
        return [sorted(c, key=lambda k: self._position(k)) for _, c in sorted(chains.items())]

    def _position(self, case: Case) -> int:
        if self.chain_axis is None:
            return 0
        return _index_of(self.axes[self.chain_axis], case.params[self.chain_axis])

    def to_dict(self) -> dict:
        return {"output": str(self.output), "fixed": self.fixed, "axes": self.axes,
                "chain": self.chain_axis, "start": self.start, "validate": self.validate}


def _index_of(values: list, value) -> int:
    for i, v in enumerate(values):
        if v == value:
            return i
    raise KeyError(value)


def _where(source) -> str:
    return f"{source}: " if source else ""


def _canonical(name: str, value, where: str):
    """A spec value converted to the type of SolveOptions field `name` (ValueError if wrong)."""
    if isinstance(value, dict):
        raise ValueError(f"{where}{name}: a table is not a valid value")
    if name in _INT_FIELDS:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (isinstance(value, float) and not value.is_integer()):
            raise ValueError(f"{where}{name} must be an integer, got {value!r}")
        return int(value)
    if name in _STR_FIELDS:
        if not isinstance(value, str):
            raise ValueError(f"{where}{name} must be a string, got {value!r}")
        return value
    if isinstance(value, bool):
        raise ValueError(f"{where}{name} must be a number, got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, list) and name == "hip_strength":
        return [_canonical(name, v, where) for v in value]
    raise ValueError(f"{where}{name} must be a number, got {value!r}")


def parse_spec(data: dict, source: str | os.PathLike | None = None,
               output: str | os.PathLike | None = None) -> SweepSpec:
    """Check and parse a sweep spec given as a dict (the TOML document).

    Args:
        data: the spec (top-level keys :data:`SPEC_KEYS`, ``[axes]`` of SolveOptions
            fields mapped to lists).
        source: the file it came from, for error messages.
        output: overrides the spec's ``output`` folder.  Relative folders are
            relative to the current working directory.
    Raises:
        ValueError: naming the offending key/value and listing the valid keys.
    """
    where = _where(source)
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise ValueError(f"{where}unknown key {unknown[0]!r} in the sweep spec; valid top-level "
                         f"keys: {', '.join(SPEC_KEYS)}")
    axes_in = data.get("axes", {})
    if not isinstance(axes_in, dict):
        raise ValueError(f"{where}'axes' must be a table ([axes]) of option = [values]")
    axes: dict[str, list] = {}
    for name, values in axes_in.items():
        if name not in OPTION_FIELDS:
            raise ValueError(f"{where}unknown axis {name!r} in [axes]; valid axes (SolveOptions "
                             f"fields): {', '.join(OPTION_FIELDS)}")
        if name in data:
            raise ValueError(f"{where}{name!r} is both a fixed value and an axis: keep one")
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}axis {name!r} must be a non-empty list of values, "
                             f"got {values!r}")
        vals = [_canonical(name, v, where) for v in values]
        names = [_value_text(v) for v in vals]
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup is not None:
            raise ValueError(f"{where}axis {name!r} lists the value {dup} twice")
        axes[name] = vals
    fixed = {k: _canonical(k, v, where) for k, v in data.items() if k in OPTION_FIELDS}
    out = output if output is not None else data.get("output")
    if out is None or (isinstance(out, str) and not out.strip()):
        raise ValueError(f"{where}no output folder: set output = \"FOLDER\" in the spec "
                         f"(or give --output)")
    if not isinstance(out, (str, os.PathLike)):
        raise ValueError(f"{where}output must be a folder name (string), got {out!r}")
    chain = data.get("chain")
    if chain is None:
        chain = "hip_strength" if "hip_strength" in axes else next(iter(axes), None)
    elif chain not in axes:
        raise ValueError(f"{where}chain = {chain!r} is not an axis; axes: {', '.join(axes)}")
    start = data.get("start", "default")
    if start not in START_METHODS:
        raise ValueError(f"{where}start must be one of {START_METHODS}, got {start!r}")
    validate = data.get("validate", True)
    if not isinstance(validate, bool):
        raise ValueError(f"{where}validate must be true or false, got {validate!r}")
    spec = SweepSpec(output=Path(out), fixed=fixed, axes=axes, chain_axis=chain, start=start,
                     validate=validate, source=Path(source) if source else None)
    spec.cases()  # check every case's options now, before any solve
    return spec


def load_spec(path: str | os.PathLike, output: str | os.PathLike | None = None) -> SweepSpec:
    """Read and parse a TOML sweep spec (see :func:`parse_spec`)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"sweep spec {path} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data, source=path, output=output)


def _value_text(value) -> str:
    """A value as it appears in a case name: 0.5, 1, 1e-06, low, 1-0.5-0.5-1."""
    if isinstance(value, list):
        return "-".join(_value_text(v) for v in value)
    if isinstance(value, float):
        return format(value, ".10g")
    return re.sub(r"[^A-Za-z0-9.+-]", "-", str(value))


def case_name(params: dict) -> str:
    """The file stem of a case: ``axis=value`` joined by ``_`` (``"case"`` with no axes)."""
    return "_".join(f"{k}={_value_text(v)}" for k, v in params.items()) or "case"


def _build_cases(spec: SweepSpec) -> list[Case]:
    names = list(spec.axes)
    others = [n for n in names if n != spec.chain_axis]
    chain_ids: dict[tuple, int] = {}
    cases = []
    for i, combo in enumerate(itertools.product(*(spec.axes[n] for n in names))):
        params = dict(zip(names, combo))
        try:
            options = SolveOptions(**{**spec.fixed, **params})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{_where(spec.source)}case {case_name(params)}: {exc}") from None
        key = tuple(_value_text(params[n]) for n in others)
        chain = chain_ids.setdefault(key, len(chain_ids))
        cases.append(Case(i, case_name(params), params, _json_round(options.to_dict()), chain))
    return cases


def _json_round(obj):
    return json.loads(json.dumps(obj))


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
    chain axis, start method and validation flag.  ``queue_name``: the Dask
    queue to report to (None in a local pool: the worker's process queue)."""
    chain: int
    cases: list[tuple[Case, str]]
    done: dict[str, Solution]
    chain_axis: str | None
    start: str
    validate: bool
    queue_name: str | None = None


_LOCAL = threading.local()
_PROCESS_QUEUE = None
_PARENT_PID = None


def _optimizer() -> Optimizer:
    """The worker's Optimizer (one per process and thread), quiet."""
    opt = getattr(_LOCAL, "optimizer", None)
    if opt is None:
        opt = _LOCAL.optimizer = Optimizer(print_every=0, printer=lambda s: None)
    return opt


def _init_pool_worker(result_queue) -> None:
    """Pool-worker initializer: the queue to report cases to; SIGINT left to the parent.

    The queue is only for timely progress (the chain's return value repeats every
    result), so a worker never waits at exit for the parent to read it.
    """
    global _PROCESS_QUEUE, _PARENT_PID
    _PROCESS_QUEUE, _PARENT_PID = result_queue, os.getppid()
    result_queue.cancel_join_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _sink_for(task: ChainTask) -> Callable[[CaseResult], None] | None:
    """Where a worker reports each finished case: a Dask queue or the pool's queue."""
    if task.queue_name is not None:
        from distributed import Queue
        q = Queue(task.queue_name)
        return lambda result: q.put(pickle.dumps(result))
    if _PROCESS_QUEUE is not None:
        return _PROCESS_QUEUE.put
    return None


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
    if base.speed != options.speed and (s0, base.sci) == (s1, options.sci):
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
    """Run one chain of cases in order; report each finished case to `sink`.

    The same function runs in-process, in a pool worker and on a Dask worker.
    A case that fails (or raises) is reported and the chain goes on, warm-starting
    from the nearest converged case before it.  Returns all results of the chain.
    """
    emit = sink or _sink_for(task)
    converged: list[tuple[Any, str, Solution]] = []
    results = []
    for case, action in task.cases:
        value = case.params.get(task.chain_axis) if task.chain_axis else None
        if action == "done":
            converged.append((value, case.name, task.done[case.name]))
            continue
        if action != "solve":
            continue
        if _PARENT_PID is not None and os.getppid() != _PARENT_PID:
            break  # the sweep process is gone: stop instead of solving for nobody
        result = _run_case(case, _nearest(converged, value), task)
        results.append(result)
        if emit is not None:
            emit(result)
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
    row = _solution_row(solution, validate=task.validate and solution.success)
    row.update({"solve_time_s": elapsed, "warm_start": source, "chain": task.chain})
    solution.diagnostics["sweep"] = {"case": case.name, "params": case.params,
                                     "case_options": case.options, "row": row}
    return CaseResult(case.name, solution, source, elapsed, solution.status, row)


def _solution_row(solution: Solution, validate: bool) -> dict:
    """Index-row values of a solution: results, features and validation figures."""
    row: dict[str, Any] = {"status": solution.status, "success": bool(solution.success),
                           "objective": solution.objective, "iterations": solution.iterations}
    try:
        from crutchenv.features import gait_features
        f = gait_features(solution)
        row.update({"cycle_time_s": f["cycle_time_s"], "stride_m": f["stride_m"],
                    "speed_m_s": f["speed_m_s"],
                    "crutch_stance_fraction": f["crutch_stance_fraction"],
                    "peak_tip_force_bw": f["peak_tip_force_bw"],
                    "peak_foot_force_bw": f["peak_foot_force_bw"]})
        for a in ACTUATORS:
            row[f"peak_act_{a}"] = f["peak_activation"][a]
        for a in ("shoulder_flexors", "shoulder_extensors"):
            row[f"mean_act_{a}"] = f["mean_activation"][a]
        for site in ("foot", "crutch_tip"):
            row[f"loaded_slide_{site}_m"] = f["loaded_slide_m"][site]
            row[f"friction_work_{site}_J"] = f["friction_work_J"][site]
    except Exception:  # noqa: BLE001 - a diverged iterate may have no features
        pass
    if validate:
        row.update(_validation(solution))
    return {k: _plain(v) for k, v in row.items()}


def validation_available() -> bool:
    """True if ``optimize.validate.validate`` can be imported."""
    try:
        from .validate import validate  # noqa: F401
    except ImportError:
        return False
    return True


def _validation(solution: Solution) -> dict:
    """The validation figures of a converged solution ({} if validate is unavailable)."""
    try:
        from .validate import validate
    except ImportError:
        return {}
    try:
        report = validate(solution)
    except Exception as exc:  # noqa: BLE001
        return {"validation_passed": False, "dynamics_residual": None,
                "validation_error": str(exc)}
    out = {"validation_passed": report.get("passed")}
    for k in VALIDATION_KEYS[1:]:
        out[k] = report.get(k)
    return out


def _plain(v):
    """A JSON/CSV-friendly scalar (numpy scalars to Python, NaN kept)."""
    if hasattr(v, "item") and not isinstance(v, (list, dict)):
        try:
            return v.item()
        except (ValueError, AttributeError):
            return v
    return v


# ------------------------------------------------------------------- the index
def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def _uncell(text: str):
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    if text[0] in "[{":
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return text
    try:
        return int(text) if re.fullmatch(r"-?\d+", text) else float(text)
    except ValueError:
        return text


def index_columns(axes: list[str]) -> list[str]:
    """The columns of index.csv for a sweep with these axes."""
    return ["case"] + list(axes) + INDEX_COLUMNS


def write_index(path: Path, axes: list[str], rows: list[dict]) -> None:
    """Write index.csv atomically (temp file in the same folder, fsync, rename)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    cols = index_columns(axes)
    writer.writerow(cols)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in cols])
    write_text(path, buf.getvalue())


def read_index(path: str | os.PathLike) -> tuple[list[str], list[dict]]:
    """Read a sweep's index.csv: (axis names, rows with typed values).

    Empty cells are None, ``true``/``false`` booleans, numbers floats or ints.
    """
    path = Path(path)
    if path.is_dir():
        path = path / INDEX_NAME
    if not path.exists():
        raise FileNotFoundError(f"sweep index {path} not found (run 'crutchgait sweep' first)")
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header or header[0] != "case" or "status" not in header:
            raise ValueError(f"{path}: not a sweep index (expected columns case, <axes>, "
                             f"status, ...)")
        axes = header[1:header.index("status")]
        rows = [{c: (_uncell(v) if c != "case" else v) for c, v in zip(header, r)}
                for r in reader if r]
    return axes, rows


# ------------------------------------------------------------------ the sweep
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


def _file_for(out: Path, case: Case, failed: bool) -> Path:
    return out / (f"{case.name}.failed.npz" if failed else f"{case.name}.npz")


def _matches(solution: Solution, case: Case) -> bool:
    target = solution.diagnostics.get("sweep", {}).get("case_options", solution.options)
    return target == case.options


def _row_for(case: Case, result_row: dict, file: str) -> dict:
    """The index row of a case: name, axis values, results, file name."""
    return {"case": case.name, **case.params, **result_row, "file": file}


def _plan(spec: SweepSpec, retry_failed: bool) -> tuple[dict, dict, dict]:
    """Per case: action ("solve"/"done"/"failed"), existing rows, done solutions."""
    out = spec.output
    actions, rows, done = {}, {}, {}
    for case in spec.cases():
        ok_path, bad_path = _file_for(out, case, False), _file_for(out, case, True)
        actions[case.name] = "solve"
        if ok_path.exists():
            try:
                sol = Solution.load(ok_path)
            except (SolutionError, OSError):
                sol = None
            if sol is not None and sol.success and _matches(sol, case):
                actions[case.name], done[case.name] = "done", sol
                rows[case.name] = _row_for(case, _stored_row(sol), ok_path.name)
                continue
        if bad_path.exists() and not retry_failed:
            try:
                sol = Solution.load(bad_path)
            except (SolutionError, OSError):
                sol = None
            if sol is not None and _matches(sol, case):
                actions[case.name] = "failed"
                rows[case.name] = _row_for(case, _stored_row(sol), bad_path.name)
    return actions, rows, done


def case_states(spec: SweepSpec, retry_failed: bool = False) -> dict[str, str]:
    """What a run would do with each case: "solve", "done" (converged file) or "failed"."""
    if not spec.output.exists():
        return {c.name: "solve" for c in spec.cases()}
    return _plan(spec, retry_failed)[0]


def _stored_row(solution: Solution) -> dict:
    row = dict(solution.diagnostics.get("sweep", {}).get("row", {}))
    if not row:
        row = _solution_row(solution, validate=False)
    return row


def _clean_temp_files(out: Path) -> None:
    """Remove temporary files a killed sweep left (safe: we hold the folder's lock)."""
    for p in out.glob(".*.tmp"):
        if p.name.startswith((".index.csv.", )) or ".npz." in p.name:
            p.unlink(missing_ok=True)


def _lock(out: Path):
    """An exclusive lock on the output folder (one sweep per folder at a time)."""
    f = open(out / LOCK_NAME, "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RuntimeError(f"another sweep is running in {out}: wait for it or use another "
                           f"output folder") from None
    return f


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
        ok_path, bad_path = _file_for(self.spec.output, case, False), \
            _file_for(self.spec.output, case, True)
        file = ""
        sol = result.solution
        if sol is not None and sol.success:
            sol.save(ok_path)
            bad_path.unlink(missing_ok=True)
            file = ok_path.name
            self.converged += 1
        else:
            ok_path.unlink(missing_ok=True)  # a stale file of other options
            if sol is not None:
                try:
                    sol.save(bad_path)
                    file = bad_path.name
                except (SolutionError, OSError):
                    bad_path.unlink(missing_ok=True)
            self.failed += 1
        self.rows[case.name] = _row_for(case, result.row, file)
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
        spec: from :func:`load_spec` / :func:`parse_spec`.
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
    lock = _lock(out)
    try:
        _clean_temp_files(out)
        actions, rows, done = _plan(spec, retry_failed)
        tasks = _tasks(spec, actions, done)
        to_solve = sum(1 for a in actions.values() if a == "solve")
        workers = max(1, int(workers or os.cpu_count() or 1))
        parallel = len(tasks) if scheduler else min(workers, len(tasks))
        collector = _Collector(spec, rows, to_solve, max(parallel, 1), printer)
        for task in tasks:
            collector.chain_left[task.chain] = sum(1 for _, a in task.cases if a == "solve")
        where = f"on {scheduler}" if scheduler else f"with {parallel} worker(s)"
        printer(f"sweep: {len(actions)} cases in {len(spec.chains())} chain(s) along "
                f"{spec.chain_axis or '-'}; {len(actions) - to_solve} already done or failed, "
                f"{to_solve} to solve {where}")
        collector.write_index()
        if scheduler is not None and tasks:
            _run_dask(tasks, scheduler, collector)
        elif parallel == 1:
            with _catch_sigint():
                for task in tasks:
                    run_chain(task, sink=collector.handle)
        elif tasks:
            _run_pool(tasks, parallel, collector)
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


def _run_pool(tasks: list[ChainTask], workers: int, collector: _Collector) -> None:
    """Run the chains on a local process pool, collecting per-case results."""
    import concurrent.futures as cf
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx,
                                  initializer=_init_pool_worker, initargs=(results,))
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) \
        if threading.current_thread() is threading.main_thread() else None
    try:
        pending = {pool.submit(run_chain, t) for t in tasks}
        while pending:
            finished, pending = cf.wait(pending, timeout=0.2,
                                        return_when=cf.FIRST_COMPLETED)
            _drain(results, collector)
            for fut in finished:
                try:
                    chain_results = fut.result()
                except cf.process.BrokenProcessPool:
                    collector.printer("sweep: a worker process died; the cases in flight "
                                      "are lost (re-run the sweep to finish them)")
                    for f in pending:
                        f.cancel()
                    pending = set()
                    break
                for r in chain_results:
                    collector.handle(r)
        _drain(results, collector)
    except BaseException:
        terminate_pool(pool)
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        pool.shutdown(wait=True, cancel_futures=True)
        results.close()


def _drain(results, collector: _Collector) -> None:
    while True:
        try:
            item = results.get_nowait()
        except queue_mod.Empty:
            return
        collector.handle(item)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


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


def _run_dask(tasks: list[ChainTask], address: str, collector: _Collector) -> None:
    """Run the chains on a Dask distributed cluster, one task per chain."""
    try:
        from distributed import Client, Queue
    except ImportError:
        raise RuntimeError("--scheduler needs dask.distributed: pip install "
                           "'crutchgait[dask]'") from None
    client = Client(address)
    futures = []
    try:
        name = f"crutchgait-sweep-{uuid.uuid4().hex}"
        q = Queue(name, client=client)
        for t in tasks:
            futures.append(client.submit(run_chain, dataclasses.replace(t, queue_name=name),
                                         pure=False, key=f"sweep-chain-{t.chain}-{name}"))
        pending = set(futures)
        while pending:
            time.sleep(0.2)
            for item in q.get(batch=True):
                collector.handle(pickle.loads(item))
            for fut in [f for f in pending if f.done()]:
                pending.discard(fut)
                if fut.status == "finished":
                    for r in fut.result():
                        collector.handle(r)
                else:
                    collector.printer(f"sweep: chain task {fut.key} {fut.status}: "
                                      f"{fut.exception()}")
        for item in q.get(batch=True):
            collector.handle(pickle.loads(item))
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        client.close()
