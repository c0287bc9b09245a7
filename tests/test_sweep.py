"""Sweeps: spec parsing, the local pool vs a real Dask cluster, kill-and-resume,
failed cases, and the report figures.

Real IPOPT solves on a tiny grid (3 hip strengths x 2 speeds at 24 nodes),
validation off except in the failure test, so the module stays near a minute
on 2 cores.
"""

from __future__ import annotations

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
from optimize.sweep import (INDEX_NAME, case_states, load_spec, parse_spec, read_index,
                            run_sweep)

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
    # 3.0 m/s has no gait within 600 iterations; 0.7 (~400) then starts from 0.6
    spec = parse_spec({"output": str(tmp_path), "nodes": 24, "max_iter": 600,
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
    from optimize.sweep import validation_available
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
