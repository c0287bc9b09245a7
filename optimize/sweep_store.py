"""A sweep's output folder: case files, the index table, the lock and resume.

``<case>.npz`` per converged case, named from its axis values
(``hip_strength=0.5_speed=0.9.npz``, :func:`optimize.sweep_spec.case_name`);
``<case>.failed.npz`` holds the last iterate of a case that did not converge
(never the case file); ``index.csv`` has one row per finished case (see
:data:`INDEX_COLUMNS`; the columns between ``case`` and ``status`` are the
axes, in spec order).  The sweep's parent process writes every file
atomically as results arrive (:func:`save_case`, :func:`write_index`), so an
interrupted sweep loses at most the cases in flight, and holds the folder's
lock (:func:`lock_folder`) while it runs.  :func:`plan` is the resume: it keeps
converged cases whose file loads and whose options match, and failed ones
unless ``retry_failed``.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import re
from pathlib import Path
from typing import Any

from crutchenv.atomic import write_text
from crutchenv.model import ACTUATORS
from crutchenv.solution import Solution, SolutionError

from .sweep_spec import Case, SweepSpec

INDEX_NAME = "index.csv"
LOCK_NAME = ".sweep.lock"

# validation_passed is validate()'s open-loop consistency verdict (dynamics residual,
# per-interval error), not closed-loop walking, which a sweep does not check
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


# ------------------------------------------------------- a solution's index row
def solution_row(solution: Solution, validate: bool) -> dict:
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


# ------------------------------------------------------------------ the folder
def case_file(out: Path, case: Case, failed: bool) -> Path:
    """The file of a case in folder `out`: ``<case>.npz``, or ``<case>.failed.npz``."""
    return out / (f"{case.name}.failed.npz" if failed else f"{case.name}.npz")


def _matches(solution: Solution, case: Case) -> bool:
    target = solution.diagnostics.get("sweep", {}).get("case_options", solution.options)
    return target == case.options


def index_row(case: Case, result_row: dict, file: str) -> dict:
    """The index row of a case: name, axis values, results, file name."""
    return {"case": case.name, **case.params, **result_row, "file": file}


def save_case(out: Path, case: Case, solution: Solution | None) -> str:
    """Write a finished case's file: a converged solution as ``<case>.npz`` (and
    no ``.failed.npz``), else its last iterate as ``<case>.failed.npz`` (and no
    stale ``<case>.npz`` of other options); the file name, "" if none was written."""
    ok_path, bad_path = case_file(out, case, False), case_file(out, case, True)
    if solution is not None and solution.success:
        solution.save(ok_path)
        bad_path.unlink(missing_ok=True)
        return ok_path.name
    ok_path.unlink(missing_ok=True)  # a stale file of other options
    if solution is not None:
        try:
            solution.save(bad_path)
            return bad_path.name
        except (SolutionError, OSError):
            bad_path.unlink(missing_ok=True)
    return ""


def plan(spec: SweepSpec, retry_failed: bool) -> tuple[dict, dict, dict]:
    """Per case: action ("solve"/"done"/"failed"), existing rows, done solutions."""
    out = spec.output
    actions, rows, done = {}, {}, {}
    for case in spec.cases():
        ok_path, bad_path = case_file(out, case, False), case_file(out, case, True)
        actions[case.name] = "solve"
        if ok_path.exists():
            try:
                sol = Solution.load(ok_path)
            except (SolutionError, OSError):
                sol = None
            if sol is not None and sol.success and _matches(sol, case):
                actions[case.name], done[case.name] = "done", sol
                rows[case.name] = index_row(case, _stored_row(sol), ok_path.name)
                continue
        if bad_path.exists() and not retry_failed:
            try:
                sol = Solution.load(bad_path)
            except (SolutionError, OSError):
                sol = None
            if sol is not None and _matches(sol, case):
                actions[case.name] = "failed"
                rows[case.name] = index_row(case, _stored_row(sol), bad_path.name)
    return actions, rows, done


def case_states(spec: SweepSpec, retry_failed: bool = False) -> dict[str, str]:
    """What a run would do with each case: "solve", "done" (converged file) or "failed"."""
    if not spec.output.exists():
        return {c.name: "solve" for c in spec.cases()}
    return plan(spec, retry_failed)[0]


def _stored_row(solution: Solution) -> dict:
    row = dict(solution.diagnostics.get("sweep", {}).get("row", {}))
    if not row:
        row = solution_row(solution, validate=False)
    return row


def clean_temp_files(out: Path) -> None:
    """Remove temporary files a killed sweep left (safe: we hold the folder's lock)."""
    for p in out.glob(".*.tmp"):
        if p.name.startswith((".index.csv.", )) or ".npz." in p.name:
            p.unlink(missing_ok=True)


def lock_folder(out: Path):
    """An exclusive lock on the output folder (one sweep per folder at a time)."""
    f = open(out / LOCK_NAME, "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RuntimeError(f"another sweep is running in {out}: wait for it or use another "
                           f"output folder") from None
    return f

