"""Gaits that do not skate (issue 17): planted stance contacts by default.

Sliding is measured in MuJoCo (the contact plugin's forces and the sites'
velocities at the solution's nodes), independently of the CasADi transcription
that imposed the bound.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from crutchenv.features import LOADED_N, SKATING_M, solution_sliding
from crutchenv.references import data_dir, load_reference
from crutchenv.solution import Solution
from optimize.solve import Optimizer, SolveOptions, contact_law

DOCS = Path(__file__).resolve().parent.parent / "docs"
SHIPPED = sorted(data_dir().glob("*.npz"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_gaits_do_not_skate(path):
    """Every shipped gait slides <= 1 cm per cycle per contact point while loaded."""
    assert LOADED_N == 50.0 and SKATING_M == 0.01
    solution = Solution.load(path)
    sliding = solution_sliding(solution)
    for site, slide in sliding["loaded_slide_m"].items():
        assert slide <= SKATING_M, (site, slide)
    assert sliding["skating"] == []
    assert contact_law(SolveOptions.from_dict(solution.options)).startswith("planted")


def test_planted_is_the_default_and_free_slip_still_converges():
    """Free slip (the published law alone) converges from the shipped low gait at a
    small mesh, and says so in its metadata."""
    assert SolveOptions().max_slide == 0.005
    ref = load_reference("low")
    free = Optimizer(print_every=0, printer=lambda s: None).solve(
        SolveOptions(nodes=40, max_slide=None), guess=ref)
    assert free.success, free.status
    assert free.options["max_slide"] is None and free.options["max_slip"] is None
    assert free.diagnostics["contact_law"].startswith("free slip")


def test_validate_warns_about_skating():
    """The report says when a point skates (> 1 cm per cycle while loaded)."""
    from optimize.validate import format_report, validate
    report = validate(load_reference("low"), cycles=1, local=False, integrate=False)
    assert report["sliding"]["skating"] == []
    assert "skates" not in format_report(report)
    report["sliding"] = {"loaded_slide_m": {"foot": 0.002, "crutch_tip": 0.034},
                         "friction_work_J": {}, "skating": ["crutch_tip"]}
    text = format_report(report)
    assert "WARNING: the crutch_tip slides 3.4 cm per cycle while loaded" in text


def test_speed_map_has_a_non_skating_high_sci_row():
    """The mapped speeds (docs/speed_map/*.json, drawn in docs/speed_map.png) have a
    high-SCI case with planted contacts."""
    maps = [json.loads(p.read_text()) for p in sorted((DOCS / "speed_map").glob("*.json"))]
    planted_high = [m for m in maps if m["case"]["sci"] == "high"
                    and m["case"]["max_slide"] is not None]
    assert planted_high and len(planted_high[0]["converged"]) >= 3
    assert (DOCS / "speed_map.png").stat().st_size > 10_000
