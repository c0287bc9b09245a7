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
    """Low SCI, 0.6 m/s, 40 trapezoidal intervals, solved cold."""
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
    model = load_model()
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
    heavy = load_model(mass=80)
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
    events = solution_events(gait)
    assert set(report["events"]) == {"crutch_strike", "foot_lift_off", "foot_strike",
                                     "crutch_lift_off"}
    starts = gait.t[gait.phase_start_nodes]
    assert events["foot_lift_off"] == pytest.approx(starts[1])
    assert events["crutch_strike"] == pytest.approx(gait.cycle_time)
    lift = report["events"]["foot_lift_off"]["replay_s"]
    assert lift == pytest.approx(starts[1], abs=0.02)     # before the drift builds up
    assert report["crutch_stance_fraction_solution"] == pytest.approx(
        gait.crutch_stance_fraction)
    assert report["periodicity_residual"] <= 1e-6
    fall = report["time_to_fall_s"]
    assert fall is None or 0 < fall <= 2 * gait.cycle_time
    text = format_report(report)
    assert "dynamics residual" in text and ("PASSED" in text or "FAILED" in text)


def test_replay_stops_at_a_fall(gait):
    rep = replay(gait, cycles=2, fall=FallCriteria(min_hip_height=5.0))
    assert rep.fall_time == 0.0 and "hip height" in rep.fall_reason
    assert rep.t.size == 1 and rep.cycles_done == 0


def test_cli_exit_codes_and_json(gait_file, tmp_path, capsys):
    out = tmp_path / "report.json"
    loose = ["--tol-local-mm", "100", "--tol-local-deg", "100"]
    rc = cli.main(["validate", str(gait_file), "--cycles", "1", "--json", str(out)] + loose)
    assert rc == 0
    data = json.loads(out.read_text())
    for key in REQUIRED_KEYS:
        assert key in data, key
    assert data["passed"] is True
    assert "dynamics residual" in capsys.readouterr().out
    # the one-cycle drift checked with a tolerance no open-loop replay meets
    assert cli.main(["validate", str(gait_file), "--cycles", "1", "--tol-mm", "0.001"]
                    + loose) == 1
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a solution")
    assert cli.main(["validate", str(bad)]) == 2
    assert cli.main(["validate", str(tmp_path / "missing.npz")]) == 2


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
    assert native["grf_foot_max_N"] is not None
    assert "native replay" in format_report(rep)


def test_native_model_needs_the_native_option(gait):
    native = load_model(contact="native")
    with pytest.raises(SolutionError, match="native_contact"):
        replay(gait, native)                        # contact="plugin" expects the plugin law
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # the known differences are accepted
        rep = replay(gait, native, contact="native")
    assert rep.model_differences == []
    assert np.abs(rep.grf_foot[:, 1]).max() > 100     # MuJoCo's contacts carry the body
