"""Closed-loop validation: every shipped gait walked under its tracking
controller (crutchenv.controller.GaitController) in MuJoCo at the default
physics (1 ms BDF2), through ``crutchgait validate --closed-loop`` and
:func:`crutchenv.closed_loop.closed_loop`.  Real plugins, no mocks.

The shipped gaits are whatever ``crutchenv/data/*.npz`` holds: nothing here
names a file or assumes a cycle time."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from crutchenv import cli
from crutchenv.closed_loop import closed_loop
from crutchenv.controller import GaitController
from crutchenv.env import default_reference_path
from crutchenv.references import data_dir
from crutchenv.solution import Solution

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

SHIPPED = sorted(data_dir().glob("*.npz"))
KEYS = ("closed_loop_cycles", "closed_loop_rms_mm", "closed_loop_max_mm",
        "closed_loop_max_deg", "feedback_share")


def test_there_are_shipped_gaits():
    assert SHIPPED, f"no *.npz in {data_dir()}"


@pytest.fixture(scope="module")
def first_gait():
    """The environment's default (low-SCI) reference gait."""
    return default_reference_path("low")


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_gait_walks_a_few_cycles(path):
    cycles = 3
    r = closed_loop(path, cycles=cycles)
    assert r["passed"], f"{path.name}: {r['reason']}"
    assert r["closed_loop_cycles"] == cycles and not r["fell"]
    assert r["reason"] == f"walks {cycles} of {cycles} cycles"
    assert 0 <= r["feedback_share"] < 2.0
    assert r["last_cycle_progress_m"] > 0.5 * Solution.load(path).stride_length
    assert [c["cycle"] for c in r["closed_loop_per_cycle"]] == list(range(1, cycles + 1))
    assert r["physics"] == {"timestep": 1e-3, "integrator": "BDF2"}
    # the re-timed clock stays within the controller's limit (0.15 s), and over
    # these few cycles the walk stays near the gait's orbit (at that clock)
    offset = r["closed_loop_clock_offset_s"]
    assert -0.15 - 1e-9 <= offset["min"] <= offset["final"] <= offset["max"] <= 0.15 + 1e-9
    assert 0 <= r["closed_loop_orbit_max_deg"] < 8.0      # 3 cycles: 1.7-3.7 deg
    assert 0 <= r["closed_loop_orbit_max_mm"] < 20.0     # 3 cycles: 3.7-8.2 mm


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_gait_walks_20_cycles(path):
    r = closed_loop(path, cycles=20)
    assert r["passed"], f"{path.name}: {r['reason']}"
    assert r["closed_loop_cycles"] == 20
    # it keeps the gait: root_z, trunk, hip and shoulder stay near the reference's
    # orbit, compared at the controller's re-timed clock (measured: 4-8 mm, 1.8-4.2
    # deg); against the environment's clock 21-31 deg, as a walker lagging its
    # clock by up to the re-timing limit is compared with a reference up to 0.15 s
    # ahead
    assert r["closed_loop_orbit_max_mm"] < 20.0
    assert r["closed_loop_orbit_max_deg"] < 8.0
    assert r["closed_loop_max_deg"] < 45.0


def test_feedforward_only_falls_and_says_so(first_gait):
    r = closed_loop(first_gait, cycles=3, gain_scale=0.0)
    assert not r["passed"] and r["fell"]
    assert r["closed_loop_cycles"] < 3
    assert r["reason"].startswith("FALLS at cycle ") and "feedforward only" in r["reason"]
    assert r["feedback_share"] == pytest.approx(0.0, abs=0.1)   # (bounds clip a little)
    walk = closed_loop(first_gait, cycles=1)
    assert walk["feedback_share"] > r["feedback_share"]


def test_gain_scale_is_checked_and_pickled(first_gait):
    with pytest.raises(ValueError, match="gain_scale"):
        GaitController(first_gait, gain_scale=-1.0)
    with pytest.raises(ValueError, match="gain_scale"):
        GaitController(first_gait, gain_scale=float("nan"))
    with pytest.raises(ValueError, match="cycles"):
        closed_loop(first_gait, cycles=0)
    half = GaitController(first_gait, gain_scale=0.5)
    full = GaitController(first_gait)
    assert half.gains is full.gains                       # the same cached design
    again = pickle.loads(pickle.dumps(half))
    assert again.gain_scale == 0.5 and again.retime
    s = full.gains.s_ref[3] + 0.01
    u_full, u_half = full.control(0.03, s), again.control(0.03, s)
    ff = full.last_feedforward
    np.testing.assert_allclose(again.last_feedforward, ff)
    assert np.abs(u_half - ff).sum() < np.abs(u_full - ff).sum()
    assert not GaitController(first_gait, gain_scale=0.0).retime


def test_validate_closed_loop_cli(first_gait, tmp_path, capsys):
    out = tmp_path / "report.json"
    code = cli.main(["validate", str(first_gait), "--closed-loop", "--cycles", "2",
                     "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    doc = json.loads(out.read_text())
    for key in KEYS + ("passed", "open_loop_passed", "closed_loop_passed"):
        assert key in doc, key
    assert doc["closed_loop_cycles"] == 2 and doc["passed"] and doc["closed_loop"]["passed"]
    assert doc["closed_loop_max_mm"] >= doc["closed_loop_rms_mm"] > 0
    last = printed.strip().splitlines()[-1]
    assert last.startswith("PASSED: open-loop consistency") and "walks 2 of 2 cycles" in last


def test_validate_closed_loop_zero_gain_fails_with_reason(first_gait, tmp_path, capsys):
    out = tmp_path / "report.json"
    code = cli.main(["validate", str(first_gait), "--closed-loop", "--cycles", "2",
                     "--gain-scale", "0", "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 1
    verdict = [line for line in printed.splitlines() if line.startswith(("PASSED", "FAILED"))]
    assert verdict and all(line.startswith("FAILED: closed loop: FALLS at cycle")
                           for line in verdict), verdict
    assert "feedforward only" in verdict[-1]
    doc = json.loads(out.read_text())
    assert doc["open_loop_passed"] and doc["closed_loop_passed"] is False
    assert not doc["passed"] and doc["closed_loop_cycles"] < 2
    assert doc["advice"] == []        # no advice for a controller the user switched off


@pytest.mark.slow
def test_a_gait_the_controller_cannot_walk_gets_advice(tmp_path, capsys):
    """Hip strength 0.75 at 0.4 m/s on 100 nodes (the default path, about 4 s;
    README "Gaits beyond the shipped ones": its 3.05 s cycle falls at cycle 1.59
    and fails the per-interval check): the validation says both what failed and
    what to try, before the verdict, and exits 1."""
    from crutchenv.body import Body
    from optimize.paths import solve_default
    from optimize.solve import SolveOptions
    solution = solve_default(SolveOptions(Body(hip_strength=0.75), speed=0.4))
    assert solution.success, solution.status
    path = solution.save(tmp_path / "slow.npz")
    assert cli.main(["validate", str(path), "--closed-loop", "--cycles", "3",
                     "--json", str(tmp_path / "r.json")]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["closed_loop"]["fell"] and not doc["open_loop_passed"]
    mesh, walk = doc["advice"]
    assert "--nodes 200" in mesh and "per-interval" in mesh
    assert "did not walk" in walk and "--max-cycle-time 1.2" in walk and "--nodes 200" in walk
    assert "--no-retime" in walk
    advice = [i for i, line in enumerate(lines) if line.startswith("advice: ")]
    verdicts = [i for i, line in enumerate(lines) if line.startswith("FAILED: ")]
    assert len(advice) == 2 and verdicts and max(advice) < min(verdicts)


def test_validate_closed_loop_bad_input(first_gait):
    assert cli.main(["validate", str(first_gait), "--closed-loop", "--gain-scale", "-1"]) == 2
    assert cli.main(["validate", str(first_gait), "--gain-scale", "0.5"]) == 2  # no --closed-loop
    assert cli.main(["validate", str(first_gait), "--no-retime"]) == 2          # no --closed-loop
    assert cli.main(["validate", str(first_gait), "--second-order"]) == 2       # no --closed-loop
    assert cli.main(["validate", str(first_gait), "--implicitfast"]) == 2       # no --closed-loop


def _validate_two_cycles(gait, tmp_path, capsys, *flags) -> tuple[dict, str]:
    """``crutchgait validate GAIT --closed-loop --cycles 2 FLAGS --json``, which
    must exit 0: (the JSON report, what it printed)."""
    out = tmp_path / "report.json"
    code = cli.main(["validate", str(gait), "--closed-loop", "--cycles", "2", *flags,
                     "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    return json.loads(out.read_text()), printed


def test_validate_closed_loop_at_the_implicitfast_step(first_gait, tmp_path, capsys):
    """--implicitfast: the closed-loop walk at IMPLICITFAST_PHYSICS (the MJCF's
    own 1 ms step, the default before BDF2; README "Physics step"); the report
    and its text name the step."""
    doc, printed = _validate_two_cycles(first_gait, tmp_path, capsys, "--implicitfast")
    assert doc["closed_loop_cycles"] == 2 and doc["closed_loop"]["passed"]
    assert doc["closed_loop"]["physics"]["integrator"] == "implicitfast"
    assert "1 ms implicitfast" in printed


def test_validate_closed_loop_without_retiming(first_gait, tmp_path, capsys):
    """--no-retime: the controller's clock is the environment's (the report
    says so, and so does the verdict); the environment's low-SCI gait walks
    either way (README "Gaits beyond the shipped ones")."""
    doc, printed = _validate_two_cycles(first_gait, tmp_path, capsys, "--no-retime")
    assert doc["closed_loop"]["retime"] is False and doc["closed_loop_cycles"] == 2
    assert doc["closed_loop"]["closed_loop_clock_offset_s"] == {"final": 0.0, "min": 0.0,
                                                                "max": 0.0}
    assert printed.strip().splitlines()[-1].endswith("walks 2 of 2 cycles (re-timing off)")
    assert "re-timing off, 1 ms BDF2" in printed


# ----------------------------------------------------------------------------- battery

def test_battery_survival_per_phase():
    from crutchenv.battery import per_phase, summarize
    res = [{"kind": "push", "direction": d, "phase_name": p, "impulse_Ns": j, "survived": ok,
            "name": f"{d}{p}{j}"}
           for p, rows in (("a", ((5, True, True), (10, True, False))),
                           ("b", ((5, False, True), (10, False, True))))
           for j, fwd, bwd in rows for d, ok in (("forward", fwd), ("backward", bwd))]
    res.append({"kind": "baseline", "survived": True, "name": "baseline"})
    phases = per_phase(res)
    assert list(phases) == ["a", "b"]
    assert phases["a"] == {"trials": 4, "survived": 3, "largest_forward_Ns": 10,
                           "largest_backward_Ns": 5}
    assert phases["b"] == {"trials": 4, "survived": 2, "largest_forward_Ns": 0.0,
                           "largest_backward_Ns": 10}
    assert summarize(res)["per_phase"] == phases


def test_perturb_runs_every_shipped_gait_by_default(tmp_path, capsys):
    out = tmp_path / "perturb.json"
    code = cli.main(["perturb", "--quick", "--cycles", "1", "--workers", "2",
                     "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert sorted(doc["solutions"]) == sorted(p.stem for p in SHIPPED)
    for entry in doc["solutions"].values():
        assert entry["summary"]["trials"] == 3 and "per_phase" in entry["summary"]
    assert "pushes survived per phase" in capsys.readouterr().out
