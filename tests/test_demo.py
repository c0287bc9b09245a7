"""The demo pipeline end to end at a reduced size (``--cases low --nodes 40``):
the default path (a re-solve of the shipped gait on 40 nodes), validation, figures, video and table (~16 s), then a second
run that reuses everything, and the failure exit codes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from crutchenv.references import REFERENCE_SPEED

from crutchenv.features import format_table, gait_features
from crutchenv.solution import Solution
from test_ocp import check_solution


def demo(cwd, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", "crutchenv.cli", "demo", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          env=dict(os.environ))


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("demo")
    res = demo(cwd, "--cases", "low", "--nodes", "40")
    return cwd, res


def test_demo_solves_validates_and_renders(first_run):
    import mediapy
    from PIL import Image

    from crutchenv.render import find_ffmpeg
    mediapy.set_ffmpeg(find_ffmpeg())       # the video was encoded in the subprocess
    cwd, res = first_run
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    sol = Solution.load(cwd / "solutions" / "low.npz")
    # a genuine 40-node low-SCI solve at the reference speed, independently re-checked
    assert sol.n_nodes == 41 and sol.options["sci"] == "low" and sol.options["nodes"] == 40
    assert sol.options["speed"] == REFERENCE_SPEED
    check_solution(sol)
    # the validation report of that solution
    report = json.loads((cwd / "solutions" / "low.validation.json").read_text())
    assert report["solution"]["nodes"] == 41
    assert report["dynamics_residual"] <= 1e-8
    assert report["open_loop_passed"] == all(c["passed"] for c in report["checks"].values())
    assert report["passed"] == (report["open_loop_passed"]
                                and report["closed_loop_passed"] is not False)
    assert report["verdict"].startswith("PASSED: " if report["passed"] else "FAILED: ")
    assert "closed loop:" in report["verdict"]            # the demo walks it too
    assert f"[demo] low: {report['verdict']} -> " in res.stdout
    # figures and a 2-cycle video at 30 fps, 640x480
    for name in ("low_strobe.png", "low_plots.png"):
        with Image.open(cwd / "figures" / name) as im:
            assert min(im.size) >= 200 and np.asarray(im.convert("L")).std() > 10
    video = mediapy.read_video(cwd / "videos" / "low.mp4")
    assert video.shape == (round(2 * sol.cycle_time * 30), 480, 640, 3)
    # the comparison table of the solved gait
    assert format_table([gait_features(sol)], ["low SCI"]) in res.stdout
    assert not (cwd / "figures" / "compare_plots.png").exists()    # one case: no comparison


def test_second_run_reuses_everything(first_run):
    cwd, res = first_run
    assert res.returncode == 0
    files = [cwd / "solutions" / "low.npz", cwd / "solutions" / "low.validation.json",
             cwd / "figures" / "low_strobe.png", cwd / "videos" / "low.mp4"]
    before = {p: p.stat().st_mtime_ns for p in files}
    again = demo(cwd, "--cases", "low", "--nodes", "40")
    assert again.returncode == 0, again.stderr[-2000:]
    for what in ("solutions/low.npz", "solutions/low.validation.json", "videos/low.mp4"):
        assert f"[demo] low: reusing {what}" in again.stdout
    assert "solving" not in again.stdout
    assert {p: p.stat().st_mtime_ns for p in files} == before
    # an unknown case stops before any solve: exit 2
    bad = demo(cwd, "--cases", "low,medium")
    assert bad.returncode == 2 and "medium" in bad.stderr


def test_demo_reports_a_case_that_cannot_converge(tmp_path):
    """2 m/s is outside high SCI's feasible range: reported, skipped, exit 1."""
    res = demo(tmp_path, "--cases", "high", "--speed", "2.0", "--nodes", "40", "--no-video")
    assert res.returncode == 1, res.stdout + res.stderr
    assert "[demo] not converged: high" in res.stdout
    assert "outside the range" in res.stdout
    assert not (tmp_path / "solutions" / "high.npz").exists()


def test_a_report_of_other_software_is_not_reused(first_run, tmp_path):
    """The demo reuses a validation report only if it is newer than its
    solution, has the closed-loop walk and was made by the installed software
    (its ``versions``: packages, Python, the plugins' C sources)."""
    from crutchenv.commands.demo import reusable_report
    from optimize.validate import validation_versions
    cwd, res = first_run
    assert res.returncode == 0
    solution = cwd / "solutions" / "low.npz"
    report = json.loads((cwd / "solutions" / "low.validation.json").read_text())
    assert report["versions"] == validation_versions()
    assert set(report["versions"]) >= {"python", "mujoco", "crutchgait", "plugins"}

    def reuse(doc):
        out = tmp_path / "low.validation.json"
        out.write_text(json.dumps(doc))
        return reusable_report(out, solution)

    assert reuse(report) == report
    assert reuse(dict(report, versions=dict(report["versions"], plugins="other"))) is None
    assert reuse({k: v for k, v in report.items() if k != "versions"}) is None
    assert reuse(dict(report, closed_loop=None)) is None
    (tmp_path / "broken.json").write_text("{")
    assert reusable_report(tmp_path / "broken.json", solution) is None
