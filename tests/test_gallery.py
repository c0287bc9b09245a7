"""The example gallery: every script runs at its reduced size (--quick) and writes
its figure.  Real solves, replays, rendering and environment rollouts, each
script in its own process as a user would run it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCRIPTS = ["tour", "crutch_length", "partial_injury", "push_recovery", "learning"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", SCRIPTS)
def test_example_runs_quick_and_writes_its_figure(name, tmp_path):
    proc = subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), "--quick",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    figure = tmp_path / f"{name}.png"
    assert figure.is_file(), proc.stdout[-2000:]
    data = figure.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert f"wrote {figure}" in proc.stdout


def test_every_gallery_script_is_tested():
    found = sorted(p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("_"))
    assert found == sorted(SCRIPTS)


def test_quick_by_environment_variable(tmp_path, monkeypatch):
    """CRUTCHGAIT_QUICK=1 is the same as --quick (the scripts' shared parser)."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    from _gallery import arguments
    monkeypatch.setattr(sys, "argv", ["x.py", "--out", str(tmp_path)])
    monkeypatch.setenv("CRUTCHGAIT_QUICK", "1")
    assert arguments("doc").quick
    monkeypatch.setenv("CRUTCHGAIT_QUICK", "0")
    assert not arguments("doc").quick
