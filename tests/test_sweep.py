"""Sweeps: spec parsing, the local pool vs a real Dask cluster, kill-and-resume,
failed cases, and the report figures.

Real IPOPT solves on a tiny grid (3 hip strengths x 2 speeds at 24 nodes),
validation off except in the failure test, so the module stays near a minute
on 2 cores.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from crutchenv.solution import Solution
from optimize.sweep import run_sweep
from optimize.sweep_spec import load_spec, parse_spec
from optimize.sweep_store import INDEX_NAME, case_states, read_index

SMALL_SLIP = 0.05   # m/s: the small low-SCI test problems hold the stance contacts (conftest)
GRID = {"nodes": 24, "validate": False, "max_slip": SMALL_SLIP,
        "axes": {"hip_strength": [1.0, 0.75, 0.5], "speed": [0.6, 0.7]}}
GRID_TOML = textwrap.dedent("""\
    nodes = 24
    validate = false
    max_slip = 0.05
    [axes]
    hip_strength = [1.0, 0.75, 0.5]
    speed = [0.6, 0.7]
    """)
MINIMAL = textwrap.dedent("""\
    output = "sweep-out"
    nodes = 40
    [axes]
    hip_strength = [1.0, 0.5]
    speed = [0.9, 1.0]
    """)


def _quiet(_line: str) -> None:
    pass


def _by_case(rows: list[dict]) -> dict[str, dict]:
    return {r["case"]: r for r in rows}


def _assert_same(rows_a: list[dict], rows_b: list[dict]) -> None:
    """Same cases, statuses and objectives (to 1e-6 relative)."""
    a, b = _by_case(rows_a), _by_case(rows_b)
    assert set(a) == set(b)
    for name in a:
        assert a[name]["status"] == b[name]["status"], name
        assert math.isclose(a[name]["objective"], b[name]["objective"], rel_tol=1e-6), name


def _assert_intact(out: Path) -> list[Path]:
    """Every case file loads and the index (if any) parses: nothing half-written."""
    files = sorted(p for p in out.glob("*.npz") if not p.name.startswith("."))
    for p in files:
        Solution.load(p)
    if (out / INDEX_NAME).exists():
        _, rows = read_index(out / INDEX_NAME)
        for r in rows:
            assert r["file"] is None or (out / r["file"]).exists()
    return files


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory):
    """The grid on a local pool of 2 workers."""
    out = tmp_path_factory.mktemp("pool")
    spec = parse_spec({**GRID, "output": str(out)})
    result = run_sweep(spec, workers=2, printer=_quiet)
    return spec, result


# ------------------------------------------------------------------ the spec
def test_minimal_spec_parses(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(MINIMAL)
    spec = load_spec(path)
    assert spec.output == Path("sweep-out")  # relative to the CWD, as documented
    assert spec.chain_axis == "hip_strength"
    names = [c.name for c in spec.cases()]
    assert names == ["hip_strength=1_speed=0.9", "hip_strength=1_speed=1",
                     "hip_strength=0.5_speed=0.9", "hip_strength=0.5_speed=1"]
    assert all(c.options["nodes"] == 40 for c in spec.cases())
    chains = [[c.name for c in ch] for ch in spec.chains()]
    assert chains == [["hip_strength=1_speed=0.9", "hip_strength=0.5_speed=0.9"],
                      ["hip_strength=1_speed=1", "hip_strength=0.5_speed=1"]]


def test_example_spec_parses():
    spec = load_spec(Path(__file__).parents[1] / "examples" / "sweep.toml")
    assert len(spec.cases()) == len(spec.axes["hip_strength"]) * len(spec.axes["speed"])


@pytest.mark.parametrize("data, words", [
    ({"output": "o", "nodez": 40}, ["'nodez'", "nodes", "axes"]),
    ({"output": "o", "axes": {"strength": [1.0]}}, ["'strength'", "hip_strength", "speed"]),
    ({"output": "o", "axes": {"speed": 0.6}}, ["'speed'", "list"]),
    ({"output": "o", "speed": 0.6, "axes": {"speed": [0.6]}}, ["both"]),
    ({"output": "o", "axes": {"speed": [0.6, -1.0]}}, ["speed=-1", "positive"]),
    ({"output": "o", "axes": {"p": [2, 2.5]}}, ["integer"]),
    ({"axes": {"speed": [0.6]}}, ["output"]),
])
def test_spec_errors_name_the_problem(data, words):
    with pytest.raises(ValueError) as err:
        parse_spec(data, source="spec.toml")
    for w in words:
        assert w in str(err.value)


# ------------------------------------------------------------------ running
def test_pool_runs_the_grid(pool_run):
    spec, result = pool_run
    assert result.complete and result.total == 6 and result.converged == 6
    axes, rows = read_index(spec.output / INDEX_NAME)
    assert axes == ["hip_strength", "speed"]
    assert [r["case"] for r in rows] == [c.name for c in spec.cases()]
    for r in rows:
        sol = Solution.load(spec.output / r["file"])
        assert sol.success and math.isclose(sol.objective, r["objective"], rel_tol=1e-12)
        assert 0 < r["crutch_stance_fraction"] < 1 and r["cycle_time_s"] > 0
        assert 0 <= r["peak_act_shoulder_extensors"] <= 1
    rows = _by_case(rows)
    # continuation: first case of a chain from the default path, then down the strengths
    assert rows["hip_strength=1_speed=0.7"]["warm_start"] == "default-path"
    assert rows["hip_strength=0.5_speed=0.7"]["warm_start"] == "hip_strength=0.75_speed=0.7"
    # ... by branch-following continuation in the strength, as the sweep's path log says
    walked = Solution.load(spec.output / rows["hip_strength=0.5_speed=0.7"]["file"])
    steps = walked.diagnostics["path"]
    assert steps and all("hip strength" in s for s in steps), steps
    assert walked.options["hip_strength"] == 0.5
    # weaker hips cost more effort
    assert rows["hip_strength=0.5_speed=0.6"]["objective"] > \
        rows["hip_strength=1_speed=0.6"]["objective"]


def test_dask_cluster_gives_the_same_results(pool_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = parse_spec({**GRID, "output": str(tmp_path)})
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        result = run_sweep(spec, scheduler=cluster.scheduler_address, printer=_quiet)
    assert result.complete and result.converged == 6
    _assert_same(read_index(tmp_path)[1], pool_run[1].rows)


def _first_case_file(out: Path, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if any(not p.name.startswith(".") for p in out.glob("*.npz")):
            return
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended early: {proc.stderr.read()}")
        time.sleep(0.05)
    raise AssertionError("no case file appeared")


def test_killed_sweep_resumes_without_redoing_cases(pool_run, tmp_path):
    out = tmp_path / "out"
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(f'output = "{out}"\n' + GRID_TOML)
    proc = subprocess.Popen([sys.executable, "-m", "crutchenv.cli", "sweep", str(spec_path),
                             "--workers", "2"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _first_case_file(out, proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, mid-solve
        proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in _assert_intact(out)}
    assert 1 <= len(before) < 6

    spec = load_spec(spec_path)
    states = case_states(spec)
    assert sum(1 for s in states.values() if s == "done") == len(before)
    result = run_sweep(spec, workers=2, printer=_quiet)
    assert result.complete and result.converged == 6
    assert result.skipped == len(before) and result.solved_now == 6 - len(before)
    for name, mtime in before.items():  # finished cases were not redone
        assert (out / name).stat().st_mtime_ns == mtime
    _assert_intact(out)
    assert not list(out.glob(".*.tmp"))
    _assert_same(read_index(out)[1], pool_run[1].rows)


def test_failed_case_is_recorded_and_the_chain_goes_on(tmp_path):
    # 3.0 m/s has no gait (within 600 iterations IPOPT reports it infeasible, in
    # about 20 s; the 150 here end it in about 8 s); 0.7 then starts from 0.6
    # (19 iterations; 0.6 takes 17 from the default path)
    spec = parse_spec({"output": str(tmp_path), "nodes": 24, "max_iter": 150,
                       "max_slip": SMALL_SLIP,
                       "axes": {"speed": [0.6, 3.0, 0.7]}})
    result = run_sweep(spec, workers=1, printer=_quiet)
    assert result.complete and result.converged == 2 and result.failed == 1
    rows = _by_case(read_index(tmp_path)[1])
    bad = rows["speed=3"]
    assert bad["success"] is False and bad["status"] != "Solve_Succeeded"
    assert bad["status"] in ("Maximum_Iterations_Exceeded", "Infeasible_Problem_Detected",
                             "Restoration_Failed", "Maximum_CpuTime_Exceeded")
    assert bad["file"] == "speed=3.failed.npz" and not (tmp_path / "speed=3.npz").exists()
    assert Solution.load(tmp_path / bad["file"]).status == bad["status"]
    assert rows["speed=0.7"]["success"] and rows["speed=0.7"]["warm_start"] == "speed=0.6"
    from optimize.sweep_store import validation_available
    if validation_available():
        assert isinstance(rows["speed=0.6"]["validation_passed"], bool)
        assert rows["speed=0.6"]["dynamics_residual"] < 1e-6
    else:
        assert rows["speed=0.6"]["validation_passed"] is None

    again = run_sweep(spec, workers=1, printer=_quiet)  # failed cases are kept ...
    assert again.solved_now == 0 and again.failed == 1
    retry = run_sweep(spec, workers=1, retry_failed=True, printer=_quiet)  # ... or retried
    assert retry.solved_now == 1 and retry.failed == 1


def test_cli_dry_run_lists_the_cases(tmp_path, capsys):
    from crutchenv.cli import main
    spec = tmp_path / "spec.toml"
    spec.write_text(MINIMAL)
    assert main(["sweep", str(spec), "--dry-run", "--output", str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    assert "hip_strength=0.5_speed=1" in text and "chain 1:" in text
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2


def test_report_writes_non_blank_pngs(pool_run, tmp_path, capsys):
    from matplotlib.image import imread

    from crutchenv.cli import main
    spec, _ = pool_run
    assert main(["sweep-report", str(spec.output / INDEX_NAME), "-o", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    pngs = sorted(tmp_path.glob("*.png"))
    assert {p.stem for p in pngs} == {"crutch_stance_fraction", "cycle_time",
                                      "shoulder_effort", "overview"}
    for p in pngs:
        assert str(p) in printed
        img = imread(p)
        assert img.shape[0] > 100 and np.std(img[..., :3]) > 0.05  # not blank


# ------------------------------------------------------------------ resume, corruption, lock, CLI
# Two cases of the pool's grid (hip strength 1 at both speeds: two chains, each
# from the default path, as in the pool run), so their files can be copied.
SUB = {k: v for k, v in GRID.items() if k != "axes"}
SUB["axes"] = {"hip_strength": [1.0], "speed": [0.6, 0.7]}
SUB_NAMES = ["hip_strength=1_speed=0.6", "hip_strength=1_speed=0.7"]
SUB_TOML = textwrap.dedent("""\
    nodes = 24
    validate = false
    max_slip = 0.05
    [axes]
    hip_strength = [1.0]
    speed = [0.6, 0.7]
    """)


def _copy_pool_cases(pool_run, out: Path) -> dict[str, float]:
    """The SUB cases' files from the pool run into `out`; {case: objective}."""
    import shutil
    out.mkdir(parents=True, exist_ok=True)
    rows = _by_case(pool_run[1].rows)
    for name in SUB_NAMES:
        shutil.copy2(pool_run[0].output / f"{name}.npz", out / f"{name}.npz")
    return {name: rows[name]["objective"] for name in SUB_NAMES}


def _mtimes(out: Path) -> dict[str, int]:
    return {n: (out / f"{n}.npz").stat().st_mtime_ns for n in SUB_NAMES}


def test_resume_solves_again_the_files_of_changed_options(pool_run, tmp_path):
    out = tmp_path / "out"
    objective = _copy_pool_cases(pool_run, out)
    spec = parse_spec({**SUB, "output": str(out)})
    assert case_states(spec) == dict.fromkeys(SUB_NAMES, "done")
    before = _mtimes(out)
    same = run_sweep(spec, workers=1, printer=_quiet)
    assert same.skipped == 2 and same.solved_now == 0 and same.converged == 2
    assert _mtimes(out) == before
    # the options changed (max_iter): the files are stale and solved again
    changed = parse_spec({**SUB, "max_iter": 2500, "output": str(out)})
    assert case_states(changed) == dict.fromkeys(SUB_NAMES, "solve")
    res = run_sweep(changed, workers=1, printer=_quiet)
    assert res.complete and res.solved_now == 2 and res.skipped == 0 and res.converged == 2
    after = _mtimes(out)
    for name in SUB_NAMES:
        assert after[name] != before[name], name
        sol = Solution.load(out / f"{name}.npz")
        assert sol.success and sol.diagnostics["sweep"]["case_options"]["max_iter"] == 2500
        # the same problem (max_iter does not bind), so the same optimum
        assert math.isclose(sol.objective, objective[name], rel_tol=1e-6), name
    assert case_states(changed) == dict.fromkeys(SUB_NAMES, "done")
    assert case_states(spec) == dict.fromkeys(SUB_NAMES, "solve")      # now the old ones are stale
    rows = _by_case(read_index(out)[1])
    assert [rows[n]["file"] for n in SUB_NAMES] == [f"{n}.npz" for n in SUB_NAMES]


def test_corrupt_case_file_is_solved_again(pool_run, tmp_path):
    out = tmp_path / "out"
    objective = _copy_pool_cases(pool_run, out)
    bad, good = (out / f"{n}.npz" for n in SUB_NAMES)
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])             # e.g. a disk that filled up
    (out / f"{SUB_NAMES[0]}.failed.npz").write_bytes(b"garbage")
    kept = good.stat().st_mtime_ns
    spec = parse_spec({**SUB, "output": str(out)})
    assert case_states(spec) == {SUB_NAMES[0]: "solve", SUB_NAMES[1]: "done"}
    res = run_sweep(spec, workers=1, printer=_quiet)
    assert res.complete and res.solved_now == 1 and res.skipped == 1 and res.converged == 2
    sol = Solution.load(bad)
    assert sol.success and math.isclose(sol.objective, objective[SUB_NAMES[0]], rel_tol=1e-6)
    assert not (out / f"{SUB_NAMES[0]}.failed.npz").exists()
    assert good.stat().st_mtime_ns == kept
    _assert_intact(out)


@contextlib.contextmanager
def _cli_sweep(spec_path: Path, workers: int):
    """A CLI sweep in its own session, yielded once it holds the folder's lock (its
    first progress line is printed after taking it); killed with its workers on
    the way out if it is still running."""
    proc = subprocess.Popen([sys.executable, "-m", "crutchenv.cli", "sweep", str(spec_path),
                             "--workers", str(workers)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        first = proc.stderr.readline()
        if not first.startswith("sweep: "):
            raise AssertionError(f"the sweep did not start: {first}{proc.stderr.read()}")
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_folder_lock_and_ctrl_c(tmp_path, capsys):
    """A second sweep on a folder in use is refused (exit 2); Ctrl-C (SIGINT)
    stops the first during a solve with exit 130 without recording the
    interrupted case as failed; the lock goes with the process."""
    import fcntl

    from crutchenv.cli import main
    from optimize.sweep_store import LOCK_NAME
    out = tmp_path / "out"
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(f'output = "{out}"\n' + SUB_TOML)
    with _cli_sweep(spec_path, workers=1) as proc:
        assert main(["sweep", str(spec_path), "--workers", "1"]) == 2
        assert "another sweep is running" in capsys.readouterr().err
        with pytest.raises(RuntimeError, match="another sweep is running"):
            run_sweep(load_spec(spec_path), workers=1, printer=_quiet)
        os.kill(proc.pid, signal.SIGINT)                # Ctrl-C, mid-solve
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "crutchgait: interrupted" in err and "Traceback" not in err
    assert not list(out.glob("*.failed.npz")), err
    states = case_states(load_spec(spec_path))
    assert "failed" not in states.values() and "solve" in states.values(), states
    _assert_intact(out)
    with open(out / LOCK_NAME, "a") as f:               # free again
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of a process's children (Linux /proc)."""
    out = []
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return out
    for c in kids:
        try:
            out.append((int(c), Path(f"/proc/{c}/cmdline").read_text()))
        except OSError:
            pass                                        # it just ended
    return out


def test_sweep_command_exit_codes(pool_run, tmp_path, capsys):
    from crutchenv.cli import main
    # 0: every case has a result (here all from earlier runs)
    done = tmp_path / "done"
    _copy_pool_cases(pool_run, done)
    spec_done = tmp_path / "done.toml"
    spec_done.write_text(f'output = "{done}"\n' + SUB_TOML)
    assert main(["sweep", str(spec_done), "--workers", "1"]) == 0
    assert "2 cases: 2 converged, 0 failed, 0 unfinished" in capsys.readouterr().out
    # 2: bad input
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    assert main(["sweep", str(spec_done), "--workers", "0"]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text(f'output = "{tmp_path / "b"}"\nnodez = 24\n[axes]\nspeed = [0.6]\n')
    assert main(["sweep", str(bad)]) == 2
    assert "'nodez'" in capsys.readouterr().err
    # 1: some cases unfinished: a pool worker killed while solving
    out = tmp_path / "killed"
    spec_path = tmp_path / "killed.toml"
    spec_path.write_text(f'output = "{out}"\n' + SUB_TOML)
    with _cli_sweep(spec_path, workers=2) as proc:
        worker = None
        for _ in range(600):                            # up to 30 s for the pool to start
            workers = [c for c in _children(proc.pid) if "spawn_main" in c[1]]
            if workers:
                worker = workers[0][0]
                break
            time.sleep(0.05)
        assert worker is not None, "no pool worker appeared"
        os.kill(worker, signal.SIGKILL)
        stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "a worker process died" in err and "unfinished" in stdout
    _assert_intact(out)
