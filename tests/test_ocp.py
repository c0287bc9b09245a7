"""The predictive optimal control problem (optimize.ocp, optimize.solve) with real
IPOPT solves at small meshes.

Every converged solution is re-checked here independently of the NLP, from the
returned arrays and the model rebuilt from the solution's own options:
periodicity, mean speed, root_x(0) = 0, the contact rule of every node of every
phase, crutch strike at node 0, the collocation defects recomputed with the
*explicit* dynamics ``model_functions(model).xdot`` (the NLP uses implicit
dynamics with accelerations as variables), the no-slip bound, bounds on u, a
and the phase durations.

Tolerances (measured values in brackets, 40-80 nodes, this 2-core machine):
- IPOPT's constraint tolerance is 1e-6 on the *scaled* constraints, so
  heights (scaled by 0.01 m) hold to 1e-8 m [<= 1e-11 m], periodicity in
  scaled state units to 1e-6 [0], the speed constraint to 1e-6 m/s [1e-16].
- Defects with explicit xdot: the implicit residual M qdd + c - tau is only
  zero to ~1e-6 body weight, so the explicit qdd differs from the NLP's qdd by
  up to ~4e-5 rad/s^2, which enters the defect times h/2: 1e-5 in scaled
  units [<= 7e-7].
"""

from __future__ import annotations

import numpy as np
import pytest

from crutchenv.body import Body
from crutchenv.model import load_model, model_parameters
from crutchenv.solution import ACT_TOL, Solution, compare_params
from optimize import model_functions
from optimize.solve import Optimizer, SolveOptions


# Scales of the states (docs/model.md sec. 9.7): q, qd, activations.
SCALE_X = np.concatenate([[1.0, 1.0, 0.5, 0.5, 0.5], [1.0, 1.0, 2.0, 4.0, 4.0], np.ones(6)])
DURATION_BOUNDS = (0.02, 2.0)   # s, docs/model.md sec. 9.6
HEIGHT_TOL = 1e-8               # m
PERIOD_TOL = 1e-6               # scaled state units
DEFECT_TOL = 1e-5               # scaled state units
SPEED_TOL = 1e-6                # m/s
FAILED = ("Maximum_Iterations_Exceeded", "Infeasible_Problem_Detected",
          "Restoration_Failed", "Search_Direction_Becomes_Too_Small",
          "Error_In_Step_Computation", "Maximum_CpuTime_Exceeded",
          "Diverging_Iterates", "Not_Enough_Degrees_Of_Freedom",
          "Invalid_Number_Detected", "Solved_To_Acceptable_Level")


def quiet_optimizer() -> Optimizer:
    """An Optimizer that prints only its one-line stage results (to stderr)."""
    return Optimizer(print_every=0)


# --------------------------------------------------------------------------- checks

def rebuilt_model(solution: Solution):
    """The MuJoCo model rebuilt from the solution's saved options."""
    return load_model(SolveOptions.from_dict(solution.options).body)


def state_derivatives(f, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Explicit xdot = [qvel, qacc, adot] at each row of x (n, 16) and u (n, 6)."""
    return np.asarray(f.xdot.map(x.shape[0])(x.T, u.T)).T


def node_rules(solution: Solution) -> list[dict[str, str]]:
    """Contact rule ("on": height <= 0, "off": >= 0, "eq": == 0) of every node
    0..N-1 from the solution's phases; node N is node 0 (periodic)."""
    rules = []
    contacts, starts = solution.phase_contacts, solution.phase_start_nodes
    for k, (tip, foot) in enumerate(contacts):
        prev_tip, prev_foot = contacts[k - 1]
        rules.append({
            "tip": "eq" if tip != prev_tip else ("on" if tip else "off"),
            "foot": "eq" if foot != prev_foot else ("on" if foot else "off"),
        })
        inner = {"tip": "on" if tip else "off", "foot": "on" if foot else "off"}
        rules.extend([inner] * int(starts[k + 1] - starts[k] - 1))
    assert len(rules) == solution.n_nodes - 1
    return rules


def check_converged(solution: Solution) -> None:
    """IPOPT converged at the last (effort) stage and the NLP is feasible."""
    assert solution.status == "Solve_Succeeded", solution.diagnostics.get("stages")
    assert solution.success is True
    assert solution.diagnostics["stages"][-1]["stage"] == "effort"
    assert solution.diagnostics["constraint_violation"] <= 1e-6


def check_contacts(solution: Solution, f) -> None:
    """Heights (m) obey each node's phase rule; crutch strike at node 0; no slip."""
    x, n = solution.x, solution.n_nodes
    heights = np.asarray(f.contact_heights.map(n)(x[:, :5].T))        # rows foot, tip
    row = {name: f.contact_sites.index(site)
           for name, site in (("foot", "foot"), ("tip", "crutch_tip"))}
    rules = node_rules(solution) + [node_rules(solution)[0]]          # node N = node 0
    for node, rule in enumerate(rules):
        for point, kind in rule.items():
            h = heights[row[point], node]
            where = f"{point} at node {node} ({kind}): height {h:.3e} m"
            if kind == "eq":
                assert abs(h) <= HEIGHT_TOL, where
            elif kind == "on":
                assert h <= HEIGHT_TOL, where
            else:
                assert h >= -HEIGHT_TOL, where
    # crutch strike: tip on the ground and moving down (or still) at node 0
    _, vel = f.contact_kinematics(x[0, :5], x[0, 5:10])
    assert abs(heights[row["tip"], 0]) <= HEIGHT_TOL
    assert float(vel[row["tip"], 1]) <= 1e-6
    # no slip of a contact in stance (not at its switching node)
    max_slip = solution.options.get("max_slip")
    if max_slip is not None:
        for node, rule in enumerate(rules[:-1]):
            _, vel = f.contact_kinematics(x[node, :5], x[node, 5:10])
            for point, kind in rule.items():
                if kind == "on":
                    assert abs(float(vel[row[point], 0])) <= max_slip + 1e-6, (point, node)
    # planted contacts: within max_slide of the strike point through each stance
    max_slide = solution.options.get("max_slide")
    if max_slide is not None:
        for point, col in (("foot", 1), ("tip", 0)):
            xs = stance_positions(solution, f, point, col)
            for run in xs:
                assert np.max(np.abs(run - run[0])) <= max_slide + 1e-6, point


def stance_positions(solution: Solution, f, point: str, col: int) -> list[np.ndarray]:
    """Horizontal positions (m) of a contact point through each of its stances,
    from the phases' contacts (independent of the transcription's own rules)."""
    x, starts = solution.x, solution.phase_start_nodes
    N, P = solution.n_nodes - 1, solution.n_phases
    on = [c[col] for c in solution.phase_contacts]
    pos = np.asarray(f.contact_kinematics.map(N + 1)(x[:, :5].T, x[:, 5:10].T)[0])
    site = f.contact_sites.index("foot" if point == "foot" else "crutch_tip")
    px = pos[site, 0::2]
    stride = x[-1, 0] - x[0, 0]
    runs = []
    for j in range(P):
        if on[j] and not on[j - 1]:                      # a strike at the start of phase j
            k, nodes = j, []
            while on[k % P] and len(nodes) <= N:
                lap = k // P
                nodes += [int(starts[k % P]) + lap * N + i
                          for i in range(int(starts[k % P + 1] - starts[k % P]) + 1)]
                k += 1
            runs.append(np.array([px[m % N] + (m // N) * stride for m in sorted(set(nodes))]))
    return runs


def check_defects(solution: Solution, f) -> float:
    """Collocation defects with the explicit dynamics; returns the largest (scaled)."""
    t, x, u = solution.t, solution.x, solution.u
    h = np.diff(t)[:, None]
    fx = state_derivatives(f, x, u)
    if solution.options["method"] == "trapezoidal":
        defects = [x[1:] - x[:-1] - h / 2 * (fx[:-1] + fx[1:])]
    else:
        xm, um = solution.extra["x_mid"], solution.extra["u_mid"]
        fm = state_derivatives(f, xm, um)
        defects = [xm - 0.5 * (x[:-1] + x[1:]) - h / 8 * (fx[:-1] - fx[1:]),
                   x[1:] - x[:-1] - h / 6 * (fx[:-1] + 4 * fm + fx[1:])]
    worst = max(float(np.max(np.abs(d / SCALE_X))) for d in defects)
    assert worst <= DEFECT_TOL
    return worst


def check_midpoints(solution: Solution, f) -> None:
    """Hermite-Simpson: midpoint contact heights obey their interval's phase."""
    xm = solution.extra["x_mid"]
    heights = np.asarray(f.contact_heights.map(xm.shape[0])(xm[:, :5].T))
    row = {"foot": f.contact_sites.index("foot"), "tip": f.contact_sites.index("crutch_tip")}
    for k, (tip, foot) in enumerate(solution.phase_contacts):
        sl = slice(int(solution.phase_start_nodes[k]), int(solution.phase_start_nodes[k + 1]))
        for point, on in (("tip", tip), ("foot", foot)):
            h = heights[row[point], sl]
            assert (h <= HEIGHT_TOL).all() if on else (h >= -HEIGHT_TOL).all(), (k, point)
    assert (solution.extra["u_mid"] >= 0).all() and (solution.extra["u_mid"] <= 1).all()


def check_solution(solution: Solution) -> dict:
    """All independent checks of a converged solution; returns measured figures."""
    check_converged(solution)
    opts = solution.options
    model = rebuilt_model(solution)
    f = model_functions(model)
    t, x, u = solution.t, solution.x, solution.u
    # model: the solution was solved with the model its options describe
    assert compare_params(solution.model_params, model_parameters(model), rtol=0) == []
    # periodicity of all states but root_x (scaled units) and of u
    period = float(np.max(np.abs((x[-1, 1:] - x[0, 1:]) / SCALE_X[1:])))
    assert period <= PERIOD_TOL
    assert np.max(np.abs(u[-1] - u[0])) <= PERIOD_TOL
    # mean speed and root_x(0) = 0
    assert x[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert (x[-1, 0] - x[0, 0]) / t[-1] == pytest.approx(opts["speed"], abs=SPEED_TOL)
    # bounds
    assert (u >= 0).all() and (u <= 1).all()
    # activations are not bounded in the NLP; the dynamics keep them in [0, 1] up to
    # the trapezoidal rule's small undershoot of fast deactivation (ACT_TOL)
    assert (x[:, 10:] >= -ACT_TOL).all() and (x[:, 10:] <= 1 + ACT_TOL).all()
    d = solution.phase_durations
    assert (d >= DURATION_BOUNDS[0] - 1e-9).all() and (d <= DURATION_BOUNDS[1] + 1e-9).all()
    assert d.sum() == pytest.approx(t[-1], rel=1e-12)
    assert np.allclose(t[solution.phase_start_nodes], np.concatenate([[0], np.cumsum(d)]))
    check_contacts(solution, f)
    defect = check_defects(solution, f)
    if opts["method"] == "hermite-simpson":
        check_midpoints(solution, f)
    return {"defect": defect, "period": period}


def switch_heights(solution: Solution) -> np.ndarray:
    """(P, 2) heights (m) of foot and tip at the phase-start nodes."""
    f = model_functions(rebuilt_model(solution))
    q = solution.x[solution.phase_start_nodes[:-1], :5]
    return np.asarray(f.contact_heights.map(q.shape[0])(q.T)).T


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def half_hip(low_solution_40):
    """Hip strength 1 -> 0.75 -> 0.5 by warm-started continuation (40 nodes)."""
    opt = quiet_optimizer()
    steps = []
    guess = low_solution_40
    for strength in (0.75, 0.5):
        guess = opt.solve(SolveOptions(Body(hip_strength=strength), nodes=40), guess=guess)
        steps.append(guess)
    return steps


@pytest.fixture(scope="module")
def trap_and_hs_80(low_solution_40):
    """Trapezoidal at 80 nodes (warm from the 40-node solution), then
    Hermite-Simpson at 80 nodes warm-started from it.  ~12 s."""
    opt = quiet_optimizer()
    trap = opt.solve(SolveOptions(nodes=80), guess=low_solution_40)
    hs = opt.solve(SolveOptions(nodes=80, method="hermite-simpson"), guess=trap)
    return trap, hs


# --------------------------------------------------------------------------- tests

def test_low_sci_converges_cold(low_solution_40):
    """Low SCI, 0.5 m/s, 40 nodes from the key-pose guess: two stages, converged,
    and every constraint re-checked from the arrays."""
    sol = low_solution_40
    figures = check_solution(sol)
    stages = sol.diagnostics["stages"]
    assert [s["stage"] for s in stages] == ["feasibility", "effort"]
    assert all(s["status"] == "Solve_Succeeded" for s in stages)
    assert sol.iterations == sum(s["iterations"] for s in stages)
    assert sol.options["nodes"] == 40 and sol.n_nodes == 41
    assert sol.phase_names == ["double_support_1", "crutch_stance", "double_support_2",
                               "foot_stance"]
    assert 0 < sol.objective < 1
    assert 0 < sol.crutch_stance_fraction < 1
    print(f"\nlow 40: J={sol.objective:.4f} it={sol.iterations} t={sol.solve_time:.1f}s "
          f"durations={np.round(sol.phase_durations, 4)} {figures}")


def test_solution_effort_matches_activations(low_solution_40):
    """The reported objective is (1/tf) * trapezoid of sum a^2 over the nodes."""
    sol = low_solution_40
    effort = np.sum(sol.act ** 2, axis=1)
    integral = np.sum(np.diff(sol.t) * 0.5 * (effort[1:] + effort[:-1]))
    assert sol.objective == pytest.approx(integral / sol.cycle_time, rel=1e-9)


def test_hip_strength_continuation(half_hip, low_solution_40):
    """Hip strength 0.5 by continuation (0.75, then 0.5) converges; weaker hips
    need more effort; the solution carries the weakened model."""
    for sol in half_hip:
        check_solution(sol)
        assert sol.diagnostics["stages"][0]["stage"] == "effort"   # warm: one stage
    half = half_hip[-1]
    assert half.options["hip_strength"] == 0.5
    assert compare_params(half.model_params, low_solution_40.model_params) != []
    objectives = [low_solution_40.objective] + [s.objective for s in half_hip]
    assert objectives == sorted(objectives)
    print(f"\nhip 1/0.75/0.5: J={np.round(objectives, 4)} "
          f"it={[s.iterations for s in half_hip]}")


def test_warm_start_new_speed_is_fast(low_solution_40):
    """0.6 -> 0.65 m/s warm-started: converges, one stage, fewer iterations."""
    warm = quiet_optimizer().solve(SolveOptions(nodes=40, speed=0.65),
                                       guess=low_solution_40)
    check_solution(warm)
    assert warm.speed == pytest.approx(0.65, abs=SPEED_TOL)
    assert [s["stage"] for s in warm.diagnostics["stages"]] == ["effort"]
    assert warm.iterations < low_solution_40.iterations
    print(f"\nwarm 0.65: it={warm.iterations} ({warm.solve_time:.1f} s) vs cold "
          f"it={low_solution_40.iterations} ({low_solution_40.solve_time:.1f} s)")


def test_hermite_simpson_agrees_with_trapezoidal(trap_and_hs_80):
    """At 80 nodes both transcriptions give nearly the same gait.

    Measured: durations within 0.021 s (foot stance 0.765 vs 0.785 s), cycle
    time 0.7 %, J 1.5 %, joint angles within ~2 deg.  Tolerances: 0.05 s per
    phase (docs/model.md sec. 10: the prototype's durations were good to +-0.07 s), 2 %
    cycle time, 5 % J, 5 deg.
    """
    trap, hs = trap_and_hs_80
    check_solution(trap)
    figures = check_solution(hs)
    assert set(hs.extra) >= {"qdd", "x_mid", "u_mid", "qdd_mid"}
    dd = np.abs(trap.phase_durations - hs.phase_durations)
    assert dd.max() <= 0.05
    assert hs.cycle_time == pytest.approx(trap.cycle_time, rel=0.02)
    assert hs.objective == pytest.approx(trap.objective, rel=0.05)
    tau = np.linspace(0, trap.n_phases, 401)
    angles = [np.degrees(s.interpolate(tau)[0][:, 2:5]) for s in (trap, hs)]
    dq = np.max(np.abs(angles[0] - angles[1]), axis=0)      # trunk, hip, shoulder, deg
    assert dq.max() <= 5.0
    print(f"\ntrap/HS 80: J {trap.objective:.4f}/{hs.objective:.4f} "
          f"durations diff {np.round(dd, 4)} angles diff (deg) {np.round(dq, 2)} "
          f"it {trap.iterations}/{hs.iterations} t {trap.solve_time:.1f}/{hs.solve_time:.1f}s "
          f"HS {figures}")


def test_round_trip_of_solved_solutions(low_solution_40, trap_and_hs_80, tmp_path):
    """save/load is exact for real trapezoidal and Hermite-Simpson solutions."""
    for name, sol in (("trap", low_solution_40), ("hs", trap_and_hs_80[1])):
        path = sol.save(tmp_path / f"{name}.npz")
        back = Solution.load(path)
        assert back == sol
        assert set(back.extra) == set(sol.extra)
        for key in sol.extra:
            assert np.array_equal(back.extra[key], sol.extra[key])
        assert back.diagnostics == sol.diagnostics
        assert back.options == sol.options
    assert set(trap_and_hs_80[1].extra) == {"qdd", "x_mid", "u_mid", "qdd_mid", "nlp_w",
                                            "nlp_lam_x", "nlp_lam_g"}


def test_model_params_match_rebuilt_model(low_solution_40, half_hip):
    """model_params equal model_parameters of the model rebuilt from options."""
    for sol in (low_solution_40, half_hip[-1]):
        params = model_parameters(rebuilt_model(sol))
        assert compare_params(sol.model_params, params, rtol=0) == []
        sol.check_model(params)


def test_infeasible_speed_fails_clearly():
    """5 m/s is infeasible: not a silent solution but success False, an IPOPT
    failure status, a large constraint violation, no effort stage run."""
    sol = quiet_optimizer().solve(SolveOptions(nodes=40, speed=5.0, max_iter=1500))
    assert sol.success is False
    assert sol.status != "Solve_Succeeded" and sol.status in FAILED
    stages = sol.diagnostics["stages"]
    assert [s["stage"] for s in stages] == ["feasibility"]
    assert sol.diagnostics["constraint_violation"] > 1e-3
    sol.validate()                        # still a well-formed (failed) record
    print(f"\nspeed 5: {sol.status} after {sol.iterations} it ({sol.solve_time:.1f} s), "
          f"violation {sol.diagnostics['constraint_violation']:.2e}")


def test_tight_max_iter_fails_clearly(low_solution_40):
    """Too few iterations: Maximum_Iterations_Exceeded, cold and warm."""
    opt = quiet_optimizer()
    cold = opt.solve(SolveOptions(nodes=40, max_iter=5))
    assert cold.success is False and cold.status == "Maximum_Iterations_Exceeded"
    assert cold.iterations == 5
    assert [s["stage"] for s in cold.diagnostics["stages"]] == ["feasibility"]
    warm = opt.solve(SolveOptions(nodes=40, speed=0.65, max_iter=3),
                     guess=low_solution_40)
    assert warm.success is False and warm.status == "Maximum_Iterations_Exceeded"
    assert [s["stage"] for s in warm.diagnostics["stages"]] == ["effort"]


def test_paper_two_phase_sequence():
    """The paper's two phases: both contacts switch at once, so both heights
    are 0 at each switch.  Solved cold at 50 nodes, where it converges, and
    required to: a failed solve is a failed test, not an expected failure.
    Measured (feasibility + effort iterations, J): 50 nodes 150 + 57, 0.66,
    about 5 s; 60 nodes 517 + 62, 0.69; 80 nodes 1594 + 79, 1.00; 100 nodes
    1455 + 37, 1.17, about 100 s (each its own local optimum)."""
    sol = quiet_optimizer().solve(SolveOptions(nodes=50, phases="paper"))
    assert sol.success and sol.status == "Solve_Succeeded", sol.status
    check_solution(sol)
    assert sol.phase_names == ["crutch_stance", "foot_stance"]
    assert sol.phase_contacts == [(True, False), (False, True)]
    assert np.max(np.abs(switch_heights(sol))) <= HEIGHT_TOL


def test_min_clearance_lifts_the_swinging_points(low_solution_40):
    """--min-clearance C: through each swing phase the swinging point's height at the
    nodes is at least C * 4 s (1 - s) (the contact plugin's own heights, in MuJoCo),
    the optimum costs more than without it, and the option is recorded."""
    from crutchenv.contacts import contact_outputs
    c = 0.02
    sol = quiet_optimizer().solve(SolveOptions(nodes=40, min_clearance=c),
                                  guess=low_solution_40)
    assert sol.success, sol.status
    assert sol.options["min_clearance"] == c
    assert sol.objective > low_solution_40.objective
    heights = contact_outputs(load_model(sol.body), sol.x, sol.u)
    mids = 0
    for k, (tip_on, foot_on) in enumerate(sol.phase_contacts):
        n0, n1 = int(sol.phase_start_nodes[k]), int(sol.phase_start_nodes[k + 1])
        for key, on in (("height_foot", foot_on), ("height_crutch_tip", tip_on)):
            if on:
                continue
            for node in range(n0 + 1, n1):
                s = (node - n0) / (n1 - n0)
                assert heights[key][node] >= c * 4 * s * (1 - s) - 1e-6, (key, node)
                mids += abs(s - 0.5) < 0.1
    assert mids >= 2                   # both points swing, and the middle was checked
    with pytest.raises(ValueError, match="min_clearance"):
        SolveOptions(min_clearance=-0.01)
