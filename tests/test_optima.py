"""Trustworthy optima: warm starts that keep the multipliers, continuation that
stays on its branch, multistart (issue 13).

Real IPOPT solves: re-solves and steps of the shipped 100-node reference gaits
(cheap with their saved primal-dual points), small meshes for multistart.
"""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from crutchenv.model import load_model, model_parameters
from crutchenv.references import NAMES, load_reference
from crutchenv.solution import compare_params
from crutchenv.solution import Solution
from optimize import paths
from optimize.dynamics import actuator_strengths
from optimize.multistart import multistart, start_variants
from optimize.paths import Continuation, SPEED_STEPS
from optimize.solve import Optimizer, SolveOptions, same_layout, warm_start


@pytest.fixture(scope="module")
def optimizer():
    return Optimizer(print_every=0, printer=lambda s: None)


@pytest.mark.parametrize("name", NAMES)
def test_shipped_gaits_keep_their_primal_dual_point(name):
    solution = load_reference(name)
    for key in ("nlp_w", "nlp_lam_x", "nlp_lam_g"):
        assert key in solution.extra and np.all(np.isfinite(solution.extra[key]))
    assert solution.diagnostics["nlp_layout"]["nw"] == solution.extra["nlp_w"].size


@pytest.mark.parametrize("name", NAMES)
def test_resolve_of_a_shipped_gait_stays_put(optimizer, name):
    """A re-solve at the gait's own settings: <= 10 iterations, J to 1e-6 relative."""
    ref = load_reference(name)
    options = SolveOptions.from_dict(ref.options)
    again = optimizer.solve(options, guess=ref)
    assert again.success, again.status
    assert again.iterations <= 10
    assert again.objective == pytest.approx(ref.objective, rel=1e-6)
    assert again.diagnostics["stages"][0]["start"] == "primal-dual point of the same layout"


def test_speed_step_from_a_shipped_gait(optimizer):
    """0.05 m/s from the shipped low-SCI gait: <= 60 iterations."""
    ref = load_reference("low")
    options = SolveOptions.from_dict(ref.options)
    step = optimizer.solve(options.replace(speed=options.speed + 0.05), guess=ref)
    assert step.success, step.status
    assert step.iterations <= 60
    assert step.speed == pytest.approx(options.speed + 0.05, rel=1e-6)


def test_one_built_problem_serves_every_hip_strength(optimizer):
    """A hip strength above 0 is an NLP parameter (GaitProblem.parameters), not
    structure: a strength step from the shipped low-SCI gait reuses the built
    problem, costs more, records the weaker body's model, and gives bit for bit
    what a freshly built problem gives (the cache carries nothing of the former
    strength).  High SCI (strength 0, absent muscles) is a problem of its own."""
    ref = load_reference("low")
    options = SolveOptions.from_dict(ref.options)
    problem = optimizer.problem(options)
    weaker = paths.with_strength(options, 0.9)
    assert optimizer.problem(weaker) is problem
    assert optimizer.problem(paths.with_strength(options, 0.2)) is problem
    high = paths.with_strength(options, 0.0)
    assert optimizer.problem(high) is not problem
    with pytest.raises(ValueError, match="absent"):
        problem.parameters(0.5, 1.0, 0.0, actuator_strengths(load_model(high.body)))
    step = optimizer.solve(weaker, guess=ref)
    assert step.success, step.status
    assert step.objective > ref.objective
    assert compare_params(step.model_params, model_parameters(load_model(weaker.body)),
                          rtol=0) == []
    fresh = Optimizer(print_every=0).solve(weaker, guess=ref)
    assert fresh.iterations == step.iterations
    assert np.array_equal(fresh.x, step.x) and np.array_equal(fresh.u, step.u)


def test_warm_start_of_another_mesh_interpolates(optimizer):
    """Another mesh has another layout: the primal point is interpolated, and the
    solve converges (multipliers left to IPOPT)."""
    ref = load_reference("low")
    options = SolveOptions.from_dict(ref.options).replace(nodes=60)
    problem = optimizer.problem(options)
    assert not same_layout(problem, ref)
    start = warm_start(problem, ref, options.speed)
    assert start.lam_x is None and start.how == "interpolated primal point"
    solution = optimizer.solve(options, guess=ref)
    assert solution.success, solution.status
    assert solution.n_nodes == 61


def test_continuation_stays_on_its_branch(optimizer):
    """On a speed walk, every point re-solved from its neighbour with half the
    step (two half steps) gives the same J within 1%."""
    ref = load_reference("low")
    options = SolveOptions.from_dict(ref.options)
    walk = Continuation(optimizer, lambda s: None)
    points = [(options.speed, ref)]
    for target in (options.speed + 0.05, options.speed + 0.1):
        end = walk.walk(points[-1][1], lambda v: options.replace(speed=v), points[-1][0],
                        target, "speed", SPEED_STEPS)
        assert end.success
        points.append((target, end))
    for (v0, a), (v1, b) in zip(points, points[1:]):
        half = optimizer.solve(options.replace(speed=(v0 + v1) / 2), guess=a)
        again = optimizer.solve(options.replace(speed=v1), guess=half)
        assert again.success
        assert again.objective == pytest.approx(b.objective, rel=0.01)


def test_failed_steps_are_shrunk_and_logged(optimizer, monkeypatch):
    """With too few iterations allowed per step, each step fails, is halved down
    to the smallest step, and the walk stops there with the reason logged."""
    ref = load_reference("low")
    options = SolveOptions.from_dict(ref.options)
    monkeypatch.setattr(paths, "STEP_MAX_ITER", 2)
    walk = Continuation(optimizer, lambda s: None)
    end = walk.walk(ref, lambda v: options.replace(speed=v), options.speed,
                    options.speed + 0.4, "speed", (0.4, 0.4, 0.1))
    assert not end.success
    actions = [e["action"] for e in walk.events]
    assert actions[:2] == ["shrunk", "shrunk"] and actions[-1].startswith("stopped")
    assert all("failed" in e["why"] for e in walk.events)
    v = options.speed
    assert [round(e["value"], 3) for e in walk.events] == [round(v + d, 3) for d in (0.4, 0.2, 0.1)]


class _Point:
    def __init__(self, J):
        self.objective = J


def test_jump_rule():
    """The J-jump rule: a J above the secant prediction by more than the step
    explains is a jump; a J below it is a cheaper branch (accepted, logged)."""
    walk = Continuation(None, lambda s: None)
    pts = [(0.6, _Point(0.10)), (0.65, _Point(0.11))]      # slope 0.2 per m/s
    assert walk._prediction(pts, 0.7) == pytest.approx((0.12, 0.03 * 0.11 + 0.005))
    assert walk._jump(pts, 0.7, 0.125, "speed") is None    # within the allowance
    assert "above" in walk._jump(pts, 0.7, 0.36, "speed")   # the measured 0.10 -> 0.36
    assert walk._jump(pts, 0.7, 0.05, "speed") is None      # cheaper: accepted ...
    assert walk.events[-1]["action"] == "accepted: a cheaper branch"   # ... and logged
    first = [(0.6, _Point(0.10))]
    assert walk._jump(first, 0.65, 0.124, "speed") is None   # 25% allowed on a first step
    assert walk._jump(first, 0.65, 0.13, "speed") is not None


def test_start_variants_are_deterministic_and_diverse():
    a, b = start_variants(6, seed=3), start_variants(6, seed=3)
    assert a == b and a != start_variants(6, seed=4)
    assert a[0].shares is None and a[0].noise == 0.0         # start 0: the guess itself
    assert len({v.cycle_scale for v in a}) == 6
    assert all(abs(sum(v.shares) - 1) < 1e-5 for v in a[1:])


def test_multistart_returns_the_best_and_is_reproducible(tmp_path):
    """K = 3 starts at a small mesh: the best converged start is returned, the
    table lists every start, a second run with the same seed gives the same gait,
    and a rerun in the same folder solves nothing again."""
    options = SolveOptions(nodes=40)
    runs = []
    for name in ("a", "b"):
        runs.append(multistart(options, starts=3, seed=0, folder=tmp_path / name,
                               references=(), workers=2, printer=lambda s: None))
    first, second = runs
    assert first.best is not None and first.best.success
    converged = [r["J"] for r in first.rows if r["success"]]
    assert first.best.objective == min(converged)
    with open(first.table) as f:
        table = list(csv.DictReader(f))
    assert [int(r["start"]) for r in table] == [0, 1, 2]
    assert sum(r["best"] == "True" for r in table) == 1
    # 40 nodes is no finer than the default start mesh: every start on it, none refined
    assert all(r["nodes"] == "40" and r["refined_J"] == "" for r in table)
    np.testing.assert_array_equal(first.best.x, second.best.x)
    assert [r["status"] for r in first.rows] == [r["status"] for r in second.rows]
    lines = []
    again = multistart(options, starts=3, seed=0, folder=tmp_path / "a", references=(),
                       workers=2, printer=lines.append)
    assert "(3 already solved)" in lines[0]
    assert again.best.objective == first.best.objective


def test_coarse_start_multistart_refines_its_best_starts(tmp_path, monkeypatch):
    """Starts on a coarser mesh (the default when options.nodes is finer than
    START_NODES): the `refine` best (by their coarse J) are re-solved on the
    requested mesh, the lowest refined J is returned (a solution on
    options.nodes), and the table has both Js.  With `validated`, when none of
    those passes, the next ranked starts are refined until one does."""
    import optimize.multistart as ms
    monkeypatch.setattr(ms, "START_NODES", 30)    # the default start mesh, CI-sized
    options = SolveOptions(nodes=40)
    result = multistart(options, starts=3, seed=0, refine=2, folder=tmp_path,
                        references=(), workers=2, printer=lambda s: None)
    best = result.best
    assert best is not None and best.success
    assert best.n_nodes == 41 and best.options["nodes"] == 40
    converged = sorted((r for r in result.rows if r["success"]), key=lambda r: r["J"])
    assert len(converged) >= 2
    refined = [r for r in result.rows if r.get("refined_iterations") is not None]
    assert [r["start"] for r in refined] == sorted(r["start"] for r in converged[:2])
    assert best.objective == min(r["refined_J"] for r in refined
                                 if isinstance(r["refined_J"], float))
    with open(result.table) as f:
        table = list(csv.DictReader(f))
    assert all(r["nodes"] == "30" for r in table)
    mark = {int(r["start"]): r for r in table}
    assert all(mark[r["start"]]["refined_J"] != "" for r in refined)
    assert mark[best.diagnostics["multistart"]["best_start"]]["best"] == "True"
    summary = best.diagnostics["multistart"]
    assert (summary["start_nodes"], summary["nodes"], summary["J"]) == (30, 40, best.objective)

    last = converged[-1]["start"]                 # only the worst converged start "passes"
    monkeypatch.setattr(ms, "_passes_validation",
                        lambda solution, row, printer: row["start"] == last)
    again = multistart(options, starts=3, seed=0, refine=1, start_nodes=30, folder=tmp_path,
                       references=(), workers=2, validated=True, printer=lambda s: None)
    assert again.best is not None and again.best.n_nodes == 41
    assert again.best.diagnostics["multistart"]["best_start"] == last
    assert all(r.get("refined_iterations") is not None for r in again.rows if r["success"])


def test_cli_multistart_writes_the_table_beside_the_output(tmp_path):
    out = tmp_path / "ms.npz"
    result = subprocess.run([sys.executable, "-m", "crutchenv.cli", "optimize", "--starts", "2",
                             "--nodes", "40", "--workers", "2", "--print-every", "0",
                             "-o", str(out)], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "best of" in result.stdout
    solution = Solution.load(out)
    assert solution.diagnostics["multistart"]["starts"] >= 2
    rows = list(csv.DictReader(open(tmp_path / "ms.starts.csv")))
    assert len(rows) == solution.diagnostics["multistart"]["starts"]


def test_cli_multistart_refuses_cold_or_guess(tmp_path):
    result = subprocess.run([sys.executable, "-m", "crutchenv.cli", "optimize", "--starts", "2",
                             "--cold", "-o", str(tmp_path / "x.npz")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--starts" in result.stderr


def test_activation_ceiling_leaves_a_control_reserve(optimizer):
    """A continuation of the shipped high gait to a ceiling of 0.95 holds every
    excitation and activation below it, at a higher effort; a bad ceiling is refused."""
    ref = load_reference("high")
    options = SolveOptions.from_dict(ref.options)
    walk = Continuation(optimizer, lambda s: None)
    reserved = walk.walk(ref, lambda c: options.replace(activation_ceiling=c), 1.0, 0.95,
                         "activation ceiling", (0.05, 0.05, 0.01))
    assert reserved.success and reserved.options["activation_ceiling"] == 0.95
    assert ref.act.max() > 0.99 and ref.u.max() > 0.99          # the shoulders saturate
    assert reserved.act.max() <= 0.95 + 1e-6 and reserved.u.max() <= 0.95 + 1e-6
    assert reserved.objective > ref.objective
    with pytest.raises(ValueError, match="activation_ceiling"):
        SolveOptions(activation_ceiling=1.5)


def test_max_cycle_time_bounds_the_cadence(optimizer):
    """From the shipped low gait (a 2.5 s cycle), a cadence bound of 2.0 s gives
    a cycle of at most 2.0 s at the same speed and a higher effort; the bound is a
    constraint group of its own and a bad bound is refused."""
    ref = load_reference("low")
    assert ref.cycle_time > 2.2
    options = SolveOptions.from_dict(ref.options).replace(max_cycle_time=2.0)
    brisk = optimizer.solve(options, guess=ref)
    assert brisk.success, brisk.status
    assert brisk.options["max_cycle_time"] == 2.0
    assert brisk.cycle_time <= 2.0 + 1e-6
    assert brisk.speed == pytest.approx(ref.speed, rel=1e-6)
    assert brisk.objective > ref.objective
    assert brisk.diagnostics["nlp_layout"]["groups"]["cycle time"] == 1
    with pytest.raises(ValueError, match="max_cycle_time"):
        SolveOptions(max_cycle_time=0.0)
