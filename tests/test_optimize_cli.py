"""The `crutchgait optimize` and `crutchgait export` commands, run as real
subprocesses of the installed entry point (exit codes, stdout/stderr, files)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from crutchenv.solution import Solution


def crutchgait(*args, cwd) -> subprocess.CompletedProcess:
    """Run the crutchgait command (the venv's entry point, else ``-m crutchenv.cli``)."""
    exe = shutil.which("crutchgait", path=os.path.dirname(sys.executable))
    cmd = [exe] if exe else [sys.executable, "-m", "crutchenv.cli"]
    return subprocess.run(cmd + [str(a) for a in args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def cli_solve(tmp_path_factory):
    """One cold CLI solve at 40 nodes with CSV and STO output (~6 s), the problem
    of the shared fixture ``low_solution_40`` (default options)."""
    cwd = tmp_path_factory.mktemp("cli")
    proc = crutchgait("optimize", "--nodes", 40, "--cold",
                      "-o", "tmp/low.npz", "--csv", "tmp/low.csv", "--sto", "tmp/low.sto",
                      cwd=cwd)
    return proc, cwd


def test_optimize_writes_a_converged_solution(cli_solve, low_solution_40):
    """Exit 0, the summary on stdout, a loadable converged file; the CLI solves
    the same problem as the API (same objective as the shared fixture)."""
    proc, cwd = cli_solve
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for row in ("status", "Solve_Succeeded", "objective J", "cycle time", "stride length",
                "crutch-stance fraction", "constraint violation", "wrote tmp/low.npz"):
        assert row in proc.stdout
    sol = Solution.load(cwd / "tmp" / "low.npz")
    assert sol.success and sol.n_nodes == 41 and sol.options["nodes"] == 40
    assert sol.objective == pytest.approx(low_solution_40.objective, rel=1e-6)


def test_optimize_progress_goes_to_stderr(cli_solve):
    """Iteration lines (every 25 by default) and stage results are on stderr only."""
    proc, _ = cli_solve
    progress = [line for line in proc.stderr.splitlines() if " iter " in line]
    assert len(progress) >= 2
    assert "feasibility" in proc.stderr and "effort" in proc.stderr
    assert "infeasibility" in progress[0]
    assert " iter " not in proc.stdout


def test_optimize_csv_and_sto(cli_solve):
    """--csv: header + one row per node, 1 + 16 + 6 columns; --sto: OpenSim header."""
    proc, cwd = cli_solve
    sol = Solution.load(cwd / "tmp" / "low.npz")
    lines = (cwd / "tmp" / "low.csv").read_text().splitlines()
    assert lines[0].split(",")[0] == "time" and len(lines[0].split(",")) == 23
    table = np.loadtxt(cwd / "tmp" / "low.csv", delimiter=",", skiprows=1)
    assert table.shape == (sol.n_nodes, 23)
    assert np.allclose(table[:, 0], sol.t) and np.allclose(table[:, 1:17], sol.x)
    sto = (cwd / "tmp" / "low.sto").read_text()
    assert "endheader" in sto and f"nRows={sol.n_nodes}" in sto and "inDegrees=yes" in sto


def test_failed_solve_keeps_output_and_writes_failed(tmp_path):
    """A solve that cannot converge (3 iterations): exit 1, says so, leaves an
    existing output untouched and writes <output>.failed.npz."""
    out = tmp_path / "keep.npz"
    out.write_bytes(b"previous result")
    proc = crutchgait("optimize", "--nodes", 40, "--max-iter", 3, "-o", out, cwd=tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "did not converge" in proc.stdout and "Maximum_Iterations_Exceeded" in proc.stdout
    # at the reference speed the advice does not suggest moving towards it
    assert "more --max-iter" in proc.stdout and "a speed closer" not in proc.stdout
    assert out.read_bytes() == b"previous result"
    failed = Solution.load(tmp_path / "keep.failed.npz")
    assert failed.success is False and failed.status == "Maximum_Iterations_Exceeded"


def test_warm_start_from_file(low_solution_40_file, tmp_path):
    """--guess: one effort stage from a saved solution at a new speed."""
    proc = crutchgait("optimize", "--nodes", 40, "--speed", 0.65, "--guess",
                      low_solution_40_file, "-o", "warm.npz", "--print-every", 0, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warm start from" in proc.stdout
    assert "feasibility" not in proc.stderr and " iter " not in proc.stderr
    sol = Solution.load(tmp_path / "warm.npz")
    assert sol.success and sol.speed == pytest.approx(0.65, abs=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--speed", "-0.5"], "speed must be a positive number"),
    (["--sci", "mid"], "invalid choice"),
    (["--nodes", "3"], "nodes must be"),
    (["-o", "out.csv"], "must end in .npz"),
    (["--cold", "--guess", "x.npz"], "exclude each other"),
])
def test_bad_arguments_exit_2(args, message, tmp_path):
    """Bad input: exit 2 with a message on stderr, nothing written."""
    proc = crutchgait("optimize", *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_optimize_help():
    """--help: exit 0, the module docstring with examples and the options."""
    proc = crutchgait("optimize", "--help", cwd=None)
    assert proc.returncode == 0
    for text in ("Examples:", "--speed", "--hip-strength", "--method", "--phases",
                 "--guess", "--max-slip", "--csv", "--sto"):
        assert text in proc.stdout


def test_help_constants_agree_with_the_library():
    """The defaults and speed ranges that the optimize command repeats (so that
    --help imports nothing heavy) are the library's."""
    from crutchenv.commands import optimize_cmd
    from crutchenv.references import REFERENCE_SPEED
    from optimize.paths import KNOWN_RANGES
    from optimize.solve import SolveOptions
    defaults = SolveOptions()
    assert optimize_cmd.SLIDE_DEFAULT == defaults.max_slide
    assert optimize_cmd.REFERENCE_SPEED == defaults.speed == REFERENCE_SPEED
    assert optimize_cmd.KNOWN_RANGES == KNOWN_RANGES


def test_export(low_solution_40_file, tmp_path):
    """export writes .csv and .sto from a saved solution; an unknown format exits 2."""
    proc = crutchgait("export", low_solution_40_file, "a.csv", "b.sto", "c.mot", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in ("a.csv", "b.sto", "c.mot"):
        assert (tmp_path / name).stat().st_size > 0 and f"wrote {name}" in proc.stdout
    sol = Solution.load(low_solution_40_file)
    table = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    assert np.allclose(table[:, 1:17], sol.x)
    bad = crutchgait("export", low_solution_40_file, "d.txt", cwd=tmp_path)
    assert bad.returncode == 2 and "unknown format" in bad.stderr
    missing = crutchgait("export", tmp_path / "none.npz", "e.csv", cwd=tmp_path)
    assert missing.returncode == 2 and not (tmp_path / "e.csv").exists()
