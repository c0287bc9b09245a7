"""The ``crutchgait`` entry point: exit codes, Ctrl-C, and the ``figure``
command's error paths.  Real subprocesses where a signal is involved."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import crutchenv
from crutchenv import cli

DATA = Path(crutchenv.__file__).parent / "data"
CLI = [sys.executable, "-m", "crutchenv.cli"]


def test_no_command_prints_help_and_exits_2(capsys):
    assert cli.main([]) == 2
    out = capsys.readouterr().out
    assert "usage: crutchgait" in out
    for name, _, _ in cli.COMMANDS:
        assert name in out, name
    res = subprocess.run(CLI, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "usage: crutchgait" in res.stdout


def test_unknown_command_and_help_exit_codes():
    res = subprocess.run(CLI + ["bogus"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "invalid choice" in res.stderr       # argparse
    res = subprocess.run(CLI + ["--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "demo" in res.stdout


def test_version_names_the_package_and_its_engines():
    """``--version``: one line, exit 0, the installed distribution's version
    (the same as ``crutchenv.__version__``) and the engines' versions."""
    from importlib import metadata

    import casadi
    import mujoco
    assert crutchenv.__version__ == metadata.version("crutchgait")
    res = subprocess.run(CLI + ["--version"], capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, COLUMNS="40"))
    assert res.returncode == 0, res.stderr
    line, = res.stdout.splitlines()
    assert line.startswith(f"crutchgait {crutchenv.__version__} (")
    assert f"mujoco {mujoco.__version__}" in line and f"casadi {casadi.__version__}" in line
    assert f"Python {sys.version.split()[0]}" in line


def _interrupt_when(proc: subprocess.Popen, marker: str) -> tuple[str, str]:
    """Send SIGINT (Ctrl-C) once a line containing ``marker`` is on stderr; return
    (stdout, stderr)."""
    seen = []
    try:
        while True:
            line = proc.stderr.readline()
            seen.append(line)
            if marker in line:
                break
            if not line:
                raise AssertionError("never got " + repr(marker) + ": " + "".join(seen))
        os.kill(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out, "".join(seen) + err


def test_ctrl_c_during_a_solve_exits_130(tmp_path):
    """SIGINT while IPOPT iterates (CasADi swallows the KeyboardInterrupt and
    returns a failed status: the CLI must still report the interrupt)."""
    out = tmp_path / "gait.npz"
    proc = subprocess.Popen(CLI + ["optimize", "--nodes", "60", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = _interrupt_when(proc, " iter ")          # the first progress line of IPOPT
    assert proc.returncode == 130, err
    assert err.rstrip().endswith("crutchgait: interrupted")
    assert "Traceback" not in err
    assert not out.exists()


def test_ctrl_c_while_rendering_exits_130_and_writes_nothing(tmp_path):
    """SIGINT in plain Python code (rendering a long video): KeyboardInterrupt,
    exit 130, no video and no temporary file left."""
    out = tmp_path / "v.mp4"
    proc = subprocess.Popen(CLI + ["video", str(DATA / "low.npz"), "-o", str(out),
                                   "--cycles", "50", "--size", "320x240"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    # wait until the encoder's temporary file exists: rendering is under way
    import time
    for _ in range(1200):
        if any(tmp_path.iterdir()) or proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "crutchgait: interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.fixture()
def gait_file():
    return DATA / "low.npz"


def test_figure_command_error_paths(gait_file, tmp_path, capsys):
    out = tmp_path / "fig"
    # works, as a reference point
    assert cli.main(["figure", str(gait_file), "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["plots.png", "strobe.png"]
    capsys.readouterr()
    cases = [
        (["figure", str(tmp_path / "missing.npz"), "-o", str(out)], "missing.npz"),
        (["figure", str(gait_file), str(gait_file), "--labels", "a", "-o", str(out)],
         "--labels"),
        (["figure", str(gait_file), "--poses", "0", "-o", str(out)], "--poses"),
        (["figure", str(gait_file), "-o", str(tmp_path / "gait.png")], "--strobe gait.png"),
    ]
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a solution")
    cases.append((["figure", str(bad), "-o", str(out)], "bad.npz"))
    blocker = tmp_path / "a-file"
    blocker.write_text("x")                           # the output folder is a file
    cases.append((["figure", str(gait_file), "-o", str(blocker)], "a-file"))
    for argv, needle in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("crutchgait figure: error:") and needle in err, (argv, err)
    # nothing half-written next to the good figures
    assert sorted(p.name for p in out.iterdir()) == ["plots.png", "strobe.png"]
    assert blocker.read_text() == "x"
    assert not (tmp_path / "gait.png").exists()      # no folder named like a figure
