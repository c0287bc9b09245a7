"""The high-SCI case and the default continuation paths (issue 5).

Real IPOPT solves at small meshes, warm-started from the shipped reference
gaits (crutchenv/data/low.npz and high.npz, both at REFERENCE_SPEED) or cold from the
key-pose guess.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import crutchenv
from crutchenv.body import Body
from crutchenv.references import REFERENCE_SPEED, load_reference
from optimize import model_functions
from optimize.paths import (KNOWN_RANGES, OutsideRangeError, check_range, range_note,
                            solve_default)
from optimize.solve import Optimizer, SolveOptions

NODES = 40


@pytest.fixture(scope="module")
def optimizer():
    return Optimizer(print_every=0, printer=lambda s: None)


def _check_gait(solution, speed):
    """Constraints, periodicity and speed hold; heights respect the phases."""
    assert solution.success, solution.status
    assert solution.diagnostics["constraint_violation"] <= 1e-6
    x = solution.x
    np.testing.assert_allclose(x[-1, 1:], x[0, 1:], atol=1e-6)
    assert (x[-1, 0] - x[0, 0]) / solution.t[-1] == pytest.approx(speed, rel=1e-6)
    model = crutchenv.load_model(sci=solution.options["sci"],
                                 hip_strength=solution.options["hip_strength"])
    heights = np.asarray(model_functions(model).contact_heights.map(len(x))(x[:, :5].T))
    for k, (tip_on, foot_on) in enumerate(solution.phase_contacts):
        nodes = slice(solution.phase_start_nodes[k] + 1, solution.phase_start_nodes[k + 1])
        for row, on in ((0, foot_on), (1, tip_on)):
            h = heights[row, nodes]
            assert np.all(h <= 1e-7) if on else np.all(h >= -1e-7)


def test_high_sci_converges_on_the_default_path(optimizer):
    """At the default speed, from the shipped high gait re-solved on the small mesh."""
    solution = solve_default(SolveOptions(Body(sci="high"), nodes=NODES), optimizer=optimizer)
    _check_gait(solution, REFERENCE_SPEED)
    assert "shipped reference high" in solution.diagnostics["path"][0]
    # exactly zero active hip force: the compiled model has zero strength
    model = crutchenv.load_model(sci="high")
    for muscle in crutchenv.MUSCLES:
        assert crutchenv.model.actuator_parameters(model, muscle)["strength"] == 0.0


def test_the_path_starts_from_the_shipped_gait_on_the_requested_mesh(optimizer):
    """Two shipped high-SCI gaits tie in case, speed and contact bounds: the one on
    the requested mesh is the start, so --nodes 200 re-solves high_200 in place
    (and the demo's high case, on its environment gait's mesh, is that re-solve)."""
    from crutchenv.commands.demo import case_nodes
    assert (case_nodes("low"), case_nodes("high")) == (100, 200)
    solution = solve_default(SolveOptions(Body(sci="high"), nodes=200), optimizer=optimizer)
    assert "shipped reference high_200" in solution.diagnostics["path"][0]
    assert solution.success and solution.iterations == 0
    assert solution.objective == pytest.approx(load_reference("high_200").objective, rel=1e-9)


def test_high_sci_converges_cold_from_the_key_pose_guess(optimizer):
    """No shipped gait at all: the key-pose guess, a feasibility stage, the effort cost."""
    solution = solve_default(SolveOptions(Body(sci="high"), nodes=NODES), optimizer=optimizer,
                             references=())
    _check_gait(solution, REFERENCE_SPEED)
    assert "cold solve of high SCI" in solution.diagnostics["path"][0]


@pytest.mark.parametrize("name", ["low", "high"])
def test_both_reference_cases_pass_the_same_validation(name):
    """High SCI passes every check the low-SCI gait passes (default tolerances):
    dynamics residual, MuJoCo vs the optimizer's own integration, per-interval
    error, convergence; at the same speed."""
    from optimize.validate import validate
    solution = load_reference(name)
    assert solution.speed == pytest.approx(REFERENCE_SPEED)
    report = validate(solution, cycles=1)
    assert report["passed"], {k: c for k, c in report["checks"].items() if not c["passed"]}


def test_shipped_high_reference_has_no_hip_muscle_force():
    solution = load_reference("high")
    model = crutchenv.load_model(sci="high")
    solution.check_model(crutchenv.model_parameters(model))
    f = model_functions(model)
    x = solution.x.T
    forces = np.asarray(f.muscle_forces.map(x.shape[1])(x[:5], x[5:10], x[10:]))
    zero_act = x.copy()
    zero_act[10:14] = 0.0
    passive = np.asarray(f.muscle_forces.map(x.shape[1])(x[:5], x[5:10], zero_act[10:]))
    np.testing.assert_array_equal(forces, passive)


def test_partial_strength_walks_down_from_the_low_reference(optimizer):
    """Strength 0.5 at the reference speed: from the shipped low gait down in strength."""
    solution = solve_default(SolveOptions(Body(hip_strength=0.5), nodes=NODES), optimizer=optimizer)
    _check_gait(solution, REFERENCE_SPEED)
    steps = solution.diagnostics["path"]
    assert "shipped reference low" in steps[0]
    walked = [float(s.split("hip strength ")[1].split(":")[0]) for s in steps
              if "hip strength" in s and "Solve_Succeeded" in s]
    # every corrector between the start (1) and the target, none past it, ending there
    assert walked[-1] == 0.5 and all(0.5 <= w < 1.0 for w in walked), steps
    assert solution.options["hip_strength"] == 0.5


def test_weak_strength_walks_up_from_the_high_reference(optimizer):
    """Strength 0.1 at the reference speed: from the shipped high gait up in strength."""
    solution = solve_default(SolveOptions(Body(hip_strength=0.1), nodes=NODES), optimizer=optimizer)
    _check_gait(solution, REFERENCE_SPEED)
    steps = solution.diagnostics["path"]
    assert "high" in steps[0] and any("hip strength 0.1000" in s for s in steps), steps


@pytest.mark.slow
def test_a_partial_strength_whose_path_stops_starts_again_from_the_other_case(optimizer):
    """Strength 0.25 with a 1.2 s cycle bound and 2 cm clearance (0.5 m/s, 100
    nodes, about 20 s): the nearest start, the high-SCI gait, cannot be re-solved
    under the cycle bound (IPOPT detects infeasibility), so the path starts again
    from low_brisk and walks the strength down; the restart is logged."""
    options = SolveOptions(Body(hip_strength=0.25), max_cycle_time=1.2, min_clearance=0.02)
    solution = solve_default(options, optimizer=optimizer)
    _check_gait(solution, REFERENCE_SPEED)
    steps = solution.diagnostics["path"]
    assert "shipped reference high " in steps[0], steps
    restart = [s for s in steps if "start again from the shipped reference low_brisk" in s]
    assert len(restart) == 1 and "the path from high stopped" in restart[0], steps
    assert solution.diagnostics["path_events"][0]["action"] == "restarted from low_brisk"
    assert solution.options["hip_strength"] == 0.25
    assert solution.cycle_time <= 1.2 + 1e-9


def test_failure_notes_name_the_range_only_where_it_was_mapped():
    """A partial strength's failure says its range is not mapped; a reference
    case's says its mapped range; both name the bounds that differ from the map's."""
    partial = range_note(SolveOptions(Body(hip_strength=0.25), max_cycle_time=1.2), 0.25)
    assert "hip strength 0.25 is not mapped" in partial and "high SCI (" not in partial
    assert "cycle bound differ" in partial
    high = range_note(SolveOptions(Body(sci="high"), speed=0.7), 0.0)
    lo, hi = KNOWN_RANGES["high"]
    assert f"outside the range the speed map walked for high SCI ({lo}-{hi} m/s)" in high
    assert "differ" not in high


@pytest.mark.slow
def test_hip_strength_one_to_zero_along_the_documented_path(optimizer):
    """From the low-SCI reference alone, down the whole strength ladder to 0 at
    the reference speed (0.5 m/s).  At the reference mesh of 100 nodes (about
    65-80 s, one built problem serving every strength above 0); smaller meshes
    were measured slower (at 40 nodes about 7 minutes of halved steps; at 60 it
    stalled at 0.036).  The upward ladder from high converges quickly (test
    above)."""
    solution = solve_default(SolveOptions(Body(sci="high"), nodes=100), optimizer=optimizer,
                             references=("low",))
    _check_gait(solution, REFERENCE_SPEED)
    steps = solution.diagnostics["path"]
    assert "shipped reference low" in steps[0]
    walked = [float(s.split("hip strength ")[1].split(":")[0]) for s in steps
              if "hip strength" in s and "Solve_Succeeded" in s]
    assert walked[-1] == 0.0 and min(walked[:-1]) > 0.0 and len(walked) >= 3, steps


def test_speed_outside_the_range_is_refused():
    lo, hi = KNOWN_RANGES["high"]
    with pytest.raises(OutsideRangeError, match=f"{lo}-{hi} m/s"):
        check_range(SolveOptions(Body(sci="high"), speed=hi + 0.1))
    check_range(SolveOptions(Body(sci="high"), speed=REFERENCE_SPEED))   # inside: no error
    check_range(SolveOptions(Body(sci="low"), speed=REFERENCE_SPEED))
    check_range(SolveOptions(Body(hip_strength=0.5), speed=0.9))         # unmapped: not checked


def test_cli_outside_range_exits_nonzero(tmp_path):
    out = tmp_path / "high.npz"
    lo, hi = KNOWN_RANGES["high"]
    result = subprocess.run([sys.executable, "-m", "crutchenv.cli", "optimize", "--sci", "high",
                             "--speed", str(hi + 0.1), "-o", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert "outside the range" in result.stderr and f"{lo}-{hi}" in result.stderr
    assert "shoulder" in result.stderr                     # and why
    assert not out.exists()


def test_speed_range_walks_to_the_window_bounds(optimizer):
    """optimize.speed_range from its start speed up to the window's end (small
    low-SCI problem; a window narrow enough that the walk ends at the window,
    not at a failure), every point converged and recorded."""
    from optimize.speed_range import map_speed_range
    top = REFERENCE_SPEED + 0.1
    result = map_speed_range(SolveOptions(nodes=NODES), lo=REFERENCE_SPEED, hi=top,
                             optimizer=optimizer, printer=lambda s: None)
    speeds = [r["speed"] for r in result["converged"]]
    assert speeds[0] == REFERENCE_SPEED and speeds[-1] == pytest.approx(top)
    assert len(speeds) >= 3 and speeds == sorted(speeds)
    assert result["limits"] == {"up": None, "down": None}
    assert all(r["J"] > 0 and 0 < r["crutch_stance_fraction"] < 1 for r in result["converged"])
    assert all(r["stride"] == pytest.approx(r["speed"] * r["cycle_time"], rel=1e-6)
               for r in result["converged"])


def test_speed_range_help():
    result = subprocess.run([sys.executable, "-m", "optimize.speed_range", "--help"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "--hip-strength" in result.stdout
