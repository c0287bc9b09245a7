"""`crutchgait doctor`: the checks, the table, the exit code and broken backends.

The broken-backend cases run the real command in a subprocess with a bad
MUJOCO_GL (mujoco reads it at import), with no mocks.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from crutchenv import doctor

ESSENTIAL = {"python", "C compiler", "mujoco", "plugins", "ffmpeg", "IPOPT (casadi)",
             "gymnasium", "matplotlib"}


def _doctor(*args, gl=None, timeout=180):
    env = dict(os.environ)
    if gl is not None:
        env["MUJOCO_GL"] = gl
    return subprocess.run([sys.executable, "-m", "crutchenv.cli", "doctor", *args],
                          capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def checks():
    return doctor.run_checks()


def test_all_checks_pass_here(checks):
    names = {c.name for c in checks}
    assert ESSENTIAL <= names
    assert any(n.startswith("rendering (MUJOCO_GL=") for n in names)
    failed = [c for c in checks if c.essential and c.status == doctor.FAIL]
    assert not failed, doctor.format_table(failed)
    assert doctor.essential_ok(checks)
    assert {c.status for c in checks} <= {doctor.OK, doctor.WARN, doctor.FAIL}


def test_table_lists_every_check(checks):
    table = doctor.format_table(checks, width=100)
    for c in checks:
        assert c.name in table
    assert "all essential checks passed" in table


def test_ipopt_and_ffmpeg_details(checks):
    by = {c.name: c for c in checks}
    assert "Solve_Succeeded" in by["IPOPT (casadi)"].detail
    assert "imageio-ffmpeg" in by["ffmpeg"].detail and "h264" in by["ffmpeg"].detail


def test_failed_essential_check_fails_the_verdict():
    bad = [doctor.Check("x", doctor.OK, "fine"),
           doctor.Check("y", doctor.FAIL, "broken", "do this", essential=False)]
    assert doctor.essential_ok(bad)
    bad.append(doctor.Check("z", doctor.FAIL, "broken", "do that"))
    assert not doctor.essential_ok(bad)
    assert "FAIL" in doctor.format_table(bad) and "fix: do that" in doctor.format_table(bad)


def test_json_output_and_exit_code():
    res = _doctor("--json")
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads(res.stdout)
    assert report["ok"] is True
    assert {c["name"] for c in report["checks"]} >= ESSENTIAL


@pytest.mark.parametrize("gl, problem", [
    ("nonexistent", "not a rendering backend"),
    ("osmesa", None),  # a real failure only where libosmesa6 is missing
])
def test_broken_backend_is_reported_with_a_fix(gl, problem):
    from crutchenv import render
    if problem is None:
        ok, _ = render.probe_backend(gl)
        if ok:
            pytest.skip(f"MUJOCO_GL={gl} works on this machine")
        problem = "libosmesa6"
    res = _doctor(gl=gl)
    out = res.stdout
    assert res.returncode == 1, out + res.stderr
    assert "Traceback" not in res.stderr
    line = next(ln for ln in out.splitlines() if ln.startswith(f"rendering (MUJOCO_GL={gl})"))
    assert "FAIL" in line
    text = " ".join(out.split())   # the table wraps at the terminal's width (COLUMNS)
    assert problem in text
    assert "fix:" in text and "MUJOCO_GL=" in text
    assert "essential checks FAILED" in text
    assert "plugins" in text  # the rest of the report still ran
