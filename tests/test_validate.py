"""Replay and validation of optimized gaits (crutchenv.replay, optimize.validate).

Real solves on small meshes: one cold low-SCI solve at 40 mesh intervals
(session fixture, a few seconds), warm re-solves at 20 and 80 intervals for
the mesh refinement and one Hermite-Simpson re-solve.  Everything runs the
real compiled plugins and IPOPT.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest

from crutchenv import cli
from crutchenv.model import load_model
from crutchenv.contacts import contact_outputs
from crutchenv.replay import FallCriteria, control_schedule, replay
from crutchenv.solution import Solution, SolutionError
from optimize.solve import Optimizer, SolveOptions
from optimize.validate import (DEFAULT_TOLERANCES, format_refine, format_report, refine,
                               solution_events, validate)

SMALL_SLIP = 0.05   # m/s: the small low-SCI test problems hold the stance contacts (conftest)

REQUIRED_KEYS = ("dynamics_residual", "rms_mm", "rms_deg", "max_mm", "max_deg",
                 "rms_per_coordinate", "max_per_coordinate", "activation",
                 "grf_foot_rms_N", "grf_foot_max_N", "grf_tip_rms_N", "grf_tip_max_N",
                 "events", "crutch_stance_fraction_solution",
                 "crutch_stance_fraction_replay", "periodicity_residual", "time_to_fall_s",
                 "model_integration", "local", "checks", "passed")


@pytest.fixture(scope="session")
def optimizer():
    return Optimizer(print_every=0, printer=lambda s: None)


@pytest.fixture(scope="session")
def gait(optimizer) -> Solution:
    """Low SCI, 0.5 m/s (the default speed), 40 trapezoidal intervals, solved cold."""
    sol = optimizer.solve(SolveOptions(nodes=40, max_slip=SMALL_SLIP))
    assert sol.success, sol.status
    return sol


@pytest.fixture(scope="session")
def gait_file(gait, tmp_path_factory):
    return gait.save(tmp_path_factory.mktemp("validate") / "gait40.npz")


@pytest.fixture(scope="session")
def report(gait):
    return validate(gait, cycles=2)


# ----------------------------------------------------------------------------- the worlds agree

def test_dynamics_residual_is_round_off(report):
    assert report["dynamics_residual"] <= 1e-8
    assert report["dynamics_points"] == 41
    assert report["grf_model_residual_N"] <= 1e-6


def test_mujoco_replay_matches_casadi_integration(report):
    """Same steps, same controls, same x(0): MuJoCo's RK4 and the CasADi RK4 of
    the optimizer's own xdot agree far below the mesh error."""
    mi = report["model_integration"]
    assert mi["difference_max_mm"] <= 0.1 and mi["difference_max_deg"] <= 0.01
    assert report["checks"]["model_integration_mm"]["passed"]


def test_replay_starts_from_the_full_state(gait):
    model = load_model(second_order=False)
    timestep = model.opt.timestep
    rep = replay(gait, model, dt=2e-4)
    assert model.opt.timestep == timestep            # the caller's model is untouched
    np.testing.assert_array_equal(rep.x[0], gait.x[0])   # qpos, qvel and act
    nodes, samples = rep.nodes_reached(0)
    np.testing.assert_allclose(rep.t[samples], gait.t[nodes], rtol=0, atol=1e-12)
    assert np.diff(rep.t).max() <= 2e-4 * (1 + 1e-9)
    assert rep.grf_foot.shape == rep.grf_tip.shape == rep.heights.shape == (rep.t.size, 2)
    # the first nodes are reached within the mesh error of 40 intervals (mm, mrad)
    assert np.abs(rep.x[samples[:3], :5] - gait.x[:3, :5]).max() < 5e-3


def test_control_interpolation_follows_the_transcription(gait):
    sched = control_schedule(gait, dt=1e-3)
    ns = sched.node_sample
    for k in (3, 17):
        s = (np.arange(ns[k + 1] - ns[k]) + 0.5) / (ns[k + 1] - ns[k])
        line = np.polyfit(s, sched.ctrl[ns[k]:ns[k + 1]], 1)
        np.testing.assert_allclose(line[1], gait.u[k], atol=1e-12)              # s = 0
        np.testing.assert_allclose(line[0] + line[1], gait.u[k + 1], atol=1e-12)  # s = 1
    # Hermite-Simpson: the quadratic through u_k, u_mid and u_k+1
    u_mid = np.clip(0.5 * (gait.u[:-1] + gait.u[1:]) + 0.05, 0, 1)
    hs = dataclasses.replace(gait, options={**gait.options, "method": "hermite-simpson"},
                             extra={**gait.extra, "u_mid": u_mid})
    sched = control_schedule(hs, dt=1e-3)
    ns = sched.node_sample
    k = 17
    s = (np.arange(ns[k + 1] - ns[k]) + 0.5) / (ns[k + 1] - ns[k])
    quad = np.polyfit(s, sched.ctrl[ns[k]:ns[k + 1]], 2)
    for at, want in ((0.0, gait.u[k]), (0.5, u_mid[k]), (1.0, gait.u[k + 1])):
        got = quad[0] * at ** 2 + quad[1] * at + quad[2]
        np.testing.assert_allclose(got, np.clip(want, 0, 1), atol=1e-9)
    no_mid = dataclasses.replace(hs, extra={"qdd": gait.extra["qdd"]})
    with pytest.raises(SolutionError, match="u_mid"):
        control_schedule(no_mid)


def test_hermite_simpson_path(gait):
    """The Hermite-Simpson code path (midpoint states and controls) on the 40-interval
    gait's arrays with averaged midpoints: a cheap stand-in for a Hermite-Simpson
    solve (which needs ~1000 warm iterations from a trapezoidal guess)."""
    x_mid = 0.5 * (gait.x[:-1] + gait.x[1:])
    u_mid = 0.5 * (gait.u[:-1] + gait.u[1:])
    hs = dataclasses.replace(gait, options={**gait.options, "method": "hermite-simpson"},
                             extra={**gait.extra, "x_mid": x_mid, "u_mid": u_mid})
    rep = validate(hs, cycles=1, local=False)
    assert rep["solution"]["method"] == "hermite-simpson"
    assert rep["dynamics_points"] == 2 * hs.n_nodes - 1    # nodes and midpoints
    assert rep["dynamics_residual"] <= 1e-8
    assert rep["model_integration"]["difference_max_mm"] <= 0.1


# ----------------------------------------------------------------------------- mesh refinement

def test_replay_error_shrinks_with_the_mesh(gait, optimizer):
    result = refine(gait, nodes=(20, 40, 80), methods=("trapezoidal",), optimizer=optimizer,
                    printer=None)
    rows = result["rows"]
    assert [r["nodes"] for r in rows] == [20, 40, 80] and all(r["success"] for r in rows)
    local = [r["local_max_mm"] for r in rows]
    assert local[0] > local[1] > local[2], local
    deg = [r["local_max_deg"] for r in rows]
    assert deg[0] > deg[2], deg
    order = result["order"]["trapezoidal"]["local_max_mm"]
    assert order > 1.5, order
    assert "order of convergence" in format_refine(result)


# ----------------------------------------------------------------------------- model mismatch

def test_replay_on_another_model_is_refused(gait):
    heavy = load_model(mass=80, second_order=False)
    with pytest.raises(SolutionError, match="mass"):
        replay(gait, heavy)
    with pytest.raises(SolutionError, match="different model"):
        validate(gait, model=heavy, cycles=1)
    with pytest.warns(UserWarning, match="different model"):
        rep = replay(gait, heavy, allow_mismatch=True)
    assert any("mass" in d for d in rep.model_differences)


def test_cli_refuses_a_solution_of_another_model(gait, tmp_path, capsys):
    params = json.loads(json.dumps(gait.model_params))
    params["bodies"]["trunk"]["mass"] *= 1.1
    other = dataclasses.replace(gait, model_params=params)
    path = other.save(tmp_path / "other.npz")
    assert cli.main(["validate", str(path), "--cycles", "1"]) == 2
    assert "different model" in capsys.readouterr().err


# ----------------------------------------------------------------------------- report and CLI

def test_report_keys_and_phase_timing(report, gait):
    for key in REQUIRED_KEYS:
        assert key in report, key
    assert set(report["rms_per_coordinate"]) == {"root_x", "root_z", "trunk", "hip", "shoulder"}
    # the solution's events, from the phase table's boundary times (cumulated
    # durations: 4 phases double support, crutch stance, double support, foot stance)
    assert gait.phase_contacts == [(True, True), (True, False), (True, True), (False, True)]
    bounds = np.concatenate([[0.0], np.cumsum(gait.phase_durations)])
    events = solution_events(gait)
    want = {"foot_lift_off": bounds[1], "foot_strike": bounds[2],
            "crutch_lift_off": bounds[3], "crutch_strike": bounds[4]}
    assert set(events) == set(want) == set(report["events"])
    for name, t in want.items():
        assert events[name] == pytest.approx(t, abs=1e-12), name
        assert report["events"][name]["solution_s"] == pytest.approx(t, abs=1e-12), name
    # ... and from the physics: at each event node the contact point is at the
    # ground (the transcription's boundary condition), below it (compliant
    # contact) while in stance and never below it in swing (at the nodes)
    model = load_model(gait.body)
    forces = contact_outputs(model, gait.x, gait.u)
    heights = np.column_stack([forces["height_foot"], forces["height_crutch_tip"]])
    node = dict(zip(want, gait.phase_start_nodes[1:]))
    for name, col in (("foot_lift_off", 0), ("foot_strike", 0), ("crutch_lift_off", 1),
                      ("crutch_strike", 1)):
        assert abs(heights[node[name], col]) < 1e-6, (name, heights[node[name], col])
    for k, contacts in enumerate(gait.phase_contacts):
        inner = heights[gait.phase_nodes(k)][1:-1]          # interior nodes of phase k
        for col, on in ((0, contacts[1]), (1, contacts[0])):  # foot, tip
            if on:
                assert inner[:, col].max() < 1e-6, (k, col)
            else:
                assert inner[:, col].min() > -1e-6, (k, col)
    # the replay's events: the first one (foot lift-off, 0.07 s) comes before the
    # open-loop drift builds up (measured 0.65 ms off); the crutch lift-off after
    # a second of drift (measured 62 ms).  The foot "strike" of the replay is the
    # swinging foot grazing the ground mid-swing (the optimum touches it at
    # nodes, above), and the crutch strike comes after the drift, so those two
    # are only checked for consistency.
    ev = report["events"]
    assert ev["foot_lift_off"]["replay_s"] == pytest.approx(bounds[1], abs=0.005)
    assert ev["crutch_lift_off"]["replay_s"] == pytest.approx(bounds[3], abs=0.15)
    for name, e in ev.items():
        assert 0 < e["replay_s"] <= 2 * gait.cycle_time, name
        assert e["difference_s"] == pytest.approx(e["replay_s"] - e["solution_s"]), name
    # crutch-stance fraction: the tip is down from the crutch strike (t = 0) to
    # the crutch lift-off
    assert report["crutch_stance_fraction_solution"] == pytest.approx(
        bounds[3] / bounds[4], abs=1e-12)
    lift, strike = ev["crutch_lift_off"]["replay_s"], ev["crutch_strike"]["replay_s"]
    assert report["crutch_stance_fraction_replay"] == pytest.approx(lift / strike)
    assert report["periodicity_residual"] <= 1e-6
    # slow gaits are open-loop unstable (module docstring of optimize.validate):
    # this one falls in its second cycle (measured 2.87 s of a 2.04 s cycle)
    fall = report["time_to_fall_s"]
    assert fall is not None and gait.cycle_time < fall <= 2 * gait.cycle_time, fall
    assert report["fall_reason"]
    # the verdict: the agreement checks pass (values measured: residual 3e-13,
    # MuJoCo vs CasADi 1e-4 mm / 3e-4 deg); the one-interval errors of so coarse
    # a mesh (40 intervals of ~50 ms; measured 6.3 mm, 0.97 deg) exceed the
    # default 1 mm / 0.5 deg, so the report fails on exactly those
    checks = report["checks"]
    for name in ("dynamics_residual", "model_integration_mm", "model_integration_deg",
                 "converged"):
        assert checks[name]["passed"], (name, checks[name])
    for name, c in checks.items():
        if name != "converged":
            assert c["passed"] == (c["value"] <= c["tolerance"]), name
    assert {n for n, c in checks.items() if not c["passed"]} == {"local_mm", "local_deg"}
    assert report["local"]["local_max_mm"] < 15 and report["local"]["local_max_deg"] < 2.5
    assert report["passed"] is False
    text = format_report(report)
    assert "dynamics residual" in text and text.splitlines()[-1].startswith("FAILED: ")
    # ... and advises the finer mesh, on the line before the verdict
    assert len(report["advice"]) == 1 and "--nodes 80" in report["advice"][0]
    assert text.splitlines()[-2] == "advice: " + report["advice"][0]
    assert sum(line.rstrip().endswith("FAIL") for line in text.splitlines()) == 2
    # the same gait with one-interval tolerances above the measured errors passes
    loose = validate(gait, cycles=1, integrate=False,
                     tolerances={"local_mm": 15.0, "local_deg": 2.5})
    assert loose["passed"] is True and loose["advice"] == []
    assert format_report(loose).splitlines()[-1].startswith("PASSED: open-loop consistency")
    assert "closed loop: not checked" in format_report(loose).splitlines()[-1]


def test_replay_stops_at_a_fall(gait):
    rep = replay(gait, cycles=2, fall=FallCriteria(min_hip_height=5.0))
    assert rep.fall_time == 0.0 and "hip height" in rep.fall_reason
    assert rep.t.size == 1 and rep.cycles_done == 0


def test_cli_exit_codes_and_json(gait_file, tmp_path, capsys):
    out = tmp_path / "report.json"
    # one-interval errors of the 40-interval gait: measured 6.3 mm and 0.97 deg
    # (test_report_keys_and_phase_timing); tolerances ~2.5 times above them
    loose = ["--tol-local-mm", "15", "--tol-local-deg", "2.5"]
    rc = cli.main(["validate", str(gait_file), "--cycles", "1", "--json", str(out)] + loose)
    assert rc == 0
    data = json.loads(out.read_text())
    for key in REQUIRED_KEYS:
        assert key in data, key
    assert data["passed"] is True
    assert data["tolerances"]["local_mm"] == 15 and data["tolerances"]["local_deg"] == 2.5
    # the figures (measured: residual 3e-13 relative, GRF 1e-10 N; MuJoCo vs
    # CasADi RK4 1.3e-4 mm, 3.0e-4 deg; one interval 6.3 mm, 0.97 deg)
    assert data["dynamics_residual"] <= 1e-11 and data["grf_model_residual_N"] <= 1e-7
    mi = data["model_integration"]
    assert mi["difference_max_mm"] <= 1e-2 and mi["difference_max_deg"] <= 1e-2
    assert 1.0 < data["local"]["local_max_mm"] < 15
    assert 0.1 < data["local"]["local_max_deg"] < 2.5
    assert data["solution"]["nodes"] == 41 and data["cycles"] == 1
    assert "dynamics residual" in capsys.readouterr().out
    # the one-cycle drift checked with a tolerance no open-loop replay meets:
    # exit 1, and the failing check is the drift (the others pass)
    out1 = tmp_path / "drift.json"
    assert cli.main(["validate", str(gait_file), "--cycles", "1", "--tol-mm", "0.001",
                     "--json", str(out1)] + loose) == 1
    checks = json.loads(out1.read_text())["checks"]
    assert {n for n, c in checks.items() if not c["passed"]} == {"max_mm"}
    verdicts = [line for line in capsys.readouterr().out.splitlines()
                if line.startswith(("PASSED", "FAILED"))]
    assert verdicts and all(v.startswith("FAILED: ") for v in verdicts)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a solution")
    assert cli.main(["validate", str(bad)]) == 2
    assert cli.main(["validate", str(tmp_path / "missing.npz")]) == 2
    assert cli.main(["validate", str(gait_file), "--cycles", "0"]) == 2


def test_default_tolerances_are_documented():
    assert DEFAULT_TOLERANCES["dynamics_residual"] == 1e-8
    assert DEFAULT_TOLERANCES["max_mm"] is None and DEFAULT_TOLERANCES["max_deg"] is None


# ----------------------------------------------------------------------------- native contact

def test_native_contact_replay_is_reported(gait):
    rep = validate(gait, cycles=1, contact="native", local=False, integrate=False)
    native = rep["native"]
    for key in ("rms_mm", "max_mm", "max_deg", "grf_foot_max_N", "events",
                "crutch_stance_fraction_replay", "time_to_fall_s", "vs_plugin_max_mm"):
        assert key in native, key
    assert native["contact"] == "native" and native["model_differences"] == []
    # Measured on the 40-interval gait (one cycle, 2.04 s): native vs the
    # solution max 947 mm / 67 deg, vs the plugin replay 426 mm / 58 deg (the
    # open-loop drift with another contact law), GRF deviations 1.2 kN (foot)
    # and 3.1 kN (tip impacts), foot lift-off 26 ms early, no fall.  Bounds ~2x
    # above, and below: MuJoCo's contacts are another law, so a native replay
    # that equals the plugin one has lost its contacts' switch.
    assert 1.0 < native["vs_plugin_max_mm"] < 1000
    assert 0.1 < native["vs_plugin_max_deg"] < 120
    assert native["max_mm"] < 2000 and native["max_deg"] < 135
    assert 100 < native["grf_foot_max_N"] < 2500 and native["grf_tip_max_N"] < 6500
    lift = native["events"]["foot_lift_off"]
    assert lift["replay_s"] == pytest.approx(lift["solution_s"], abs=0.06)
    # (the 0.5 m/s planted test gait's native replay falls within its cycle, the
    # former 0.6 m/s one did not: the fall and the cycles agree either way)
    fall = native["time_to_fall_s"]
    assert native["cycles_completed"] == (1 if fall is None else 0)
    assert fall is None or 0 < fall < gait.cycle_time
    text = format_report(rep)
    assert "native replay" in text
    assert f"native vs plugin replay (first cycle): max {native['vs_plugin_max_mm']:.3g} mm" \
        in text


def test_native_model_needs_the_native_option(gait):
    native = load_model(contact="native")
    with pytest.raises(SolutionError, match="native_contact"):
        replay(gait, native)                        # contact="plugin" expects the plugin law
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # the known differences are accepted
        rep = replay(gait, native, contact="native")
    assert rep.model_differences == []
    assert np.abs(rep.grf_foot[:, 1]).max() > 100     # MuJoCo's contacts carry the body
