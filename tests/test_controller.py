"""Tests of the periodic LQR gait controller and the perturbation battery (real
plugins, the shipped low-SCI reference gait, no mocks).

The closed-loop rollouts use the faithful simulation (``ACCURATE_PHYSICS``:
Euler at 0.05 ms); at the environment's default 2 ms RK4 the crutch tips slide
(see the physics caveat in crutchenv/env.py).
"""

from __future__ import annotations

import json
import math
import pickle
import time

import numpy as np
import pytest

from crutchenv import cli, model_parameters
from crutchenv.controller import (NS, GaitController, Gains, box_qp, clear_cache,
                                  compute_gains, expm, model_for_reference)
from crutchenv.env import ACCURATE_PHYSICS, CrutchGaitEnv
from crutchenv.perturb import Push, battery_trials, largest_push_survived
from crutchenv.env import default_reference_path
from crutchenv.solution import Solution

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def reference():
    return Solution.load(default_reference_path("low"))   # the env's low-SCI gait


@pytest.fixture(scope="module")
def controller(reference):
    return GaitController(reference)


def walk(env, ctrl, n_steps):
    """Step env with the controller; (steps done, terminated, last info)."""
    info: dict = {}
    for i in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(ctrl.act(env))
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if terminated:
            return i + 1, True, info
    return n_steps, False, info


# ----------------------------------------------------------------------------- pieces

def test_expm_and_box_qp():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    w, v = np.linalg.eig(a)
    np.testing.assert_allclose(expm(a), (v @ np.diag(np.exp(w)) @ np.linalg.inv(v)).real,
                               atol=1e-12)
    assert expm(np.array([[-90.0]]))[0, 0] == pytest.approx(math.exp(-90.0))  # stiff: damped
    S = np.array([[2.0, -0.5], [-0.5, 1.0]])
    lo, hi = np.zeros(2), np.ones(2)
    np.testing.assert_allclose(box_qp(S, np.array([0.3, 0.4]), lo, hi), [0.3, 0.4])
    # the first is held at 0; the second makes up for it along S's coupling:
    # v2 = 0.2 - S12 / S22 * (0 - (-0.5)) = 0.45 (clipping alone would give 0.2)
    np.testing.assert_allclose(box_qp(S, np.array([-0.5, 0.2]), lo, hi), [0.0, 0.45])
    np.testing.assert_allclose(box_qp(S, np.array([2.0, -1.0]), lo, hi), [1.0, 0.0])


def test_gains_fast_stable_and_cached(reference, tmp_path):
    clear_cache()
    t0 = time.perf_counter()
    gains = compute_gains(reference, cache_dir=tmp_path)     # computed, then saved
    elapsed = time.perf_counter() - t0
    print(f"\ngains: {gains.compute_time:.2f} s compute, {elapsed:.2f} s with the model; "
          f"{len(gains.t)} knots, {gains.sweeps} Riccati sweeps, one-cycle growth "
          f"{gains.open_loop_rho:.3g} open loop, {gains.closed_loop_rho:.3g} closed loop")
    assert elapsed < 10.0
    n = int(round(reference.cycle_time / 0.01))
    assert gains.K.shape == (n, 6, NS) and gains.S.shape == (n, 6, 6)
    assert gains.open_loop_rho > 1.0 > 0.1 > gains.closed_loop_rho   # unstable -> stable
    assert np.nanmin(gains.swing_heights[:, 0]) > 0.0   # the swinging foot clears the ground
    t0 = time.perf_counter()
    assert compute_gains(reference) is gains             # the in-memory cache
    assert time.perf_counter() - t0 < 0.5
    files = list(tmp_path.glob("gains_*.npz"))
    assert len(files) == 1 and gains.key in files[0].name
    again = Gains.load(files[0])
    np.testing.assert_array_equal(again.K, gains.K)
    assert again.closed_loop_rho == gains.closed_loop_rho and again.key == gains.key
    clear_cache()
    t0 = time.perf_counter()
    from_disk = compute_gains(reference, cache_dir=tmp_path)    # read back, not computed
    assert time.perf_counter() - t0 < 0.5 + elapsed / 2
    np.testing.assert_array_equal(from_disk.S, gains.S)
    # other settings, another key
    other = compute_gains(reference, cocontraction=0.0, clearance_iterations=0)
    assert other.key != gains.key


def test_model_for_reference_is_the_solved_body(reference):
    reference.check_model(model_parameters(model_for_reference(reference)))   # no raise
    weak = model_for_reference(reference, hip_strength=0.5)
    assert model_parameters(weak)["actuators"]["glutei"]["strength"] == 0.5


# ----------------------------------------------------------------------------- walking

def test_controller_walks_20_cycles_unperturbed(reference, controller):
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, **ACCURATE_PHYSICS)
    assert env.dt == controller.gains.dt
    env.reset(seed=0)
    T = env.cycle_time
    n = int(math.ceil(20 * T / env.dt))
    wraps, last_phase = 0, env.phase
    t0 = time.perf_counter()
    for i in range(n):
        _, _, terminated, _, info = env.step(controller.act(env))
        assert not terminated, f"fell after {env.gait_time / T:.2f} cycles"
        wraps += info["phase"] < last_phase
        last_phase = info["phase"]
    wall = time.perf_counter() - t0
    strides = info["x_position"] / reference.stride_length
    print(f"\n20 cycles ({n} steps) in {wall:.1f} s; {strides:.2f} strides walked")
    assert wraps == 19 or wraps == 20
    assert strides > 19.0                                  # it walks, not stands
    assert abs(info["trunk_angle"] - reference.x[:, 2].mean()) < 0.3


def test_policy_from_observation_equals_act_on_flat_ground(reference, controller):
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, **ACCURATE_PHYSICS)
    a, b = pickle.loads(pickle.dumps(controller)), pickle.loads(pickle.dumps(controller))
    np.testing.assert_array_equal(a.gains.K, controller.gains.K)
    obs, _ = env.reset(seed=0)
    for _ in range(60):
        u_act, u_obs = a.act(env), b.policy(obs)
        np.testing.assert_allclose(u_obs, u_act, atol=1e-9)
        assert u_act.shape == (6,) and np.all((0 <= u_act) & (u_act <= 1))
        obs, *_ = env.step(u_act)
    with pytest.raises(ValueError, match="observation"):
        a.policy(np.zeros(15))


def test_large_push_falls_and_terminates_without_nan(reference, controller):
    push = Push(impulse=(-150.0, 0.0), phase=0.3, duration=0.1)
    env = CrutchGaitEnv(reference=reference, reset_noise_scale=0.0, pushes=[push],
                        **ACCURATE_PHYSICS)
    controller.reset()
    env.reset(seed=0)
    steps, terminated, info = walk(env, controller, int(3 * env.cycle_time / env.dt))
    assert terminated and info["finite"]
    assert steps * env.dt < 0.3 * env.cycle_time + 1.5          # soon after the push
    assert not env.is_healthy
    assert all(np.all(np.isfinite(v)) for v in info.values()
               if isinstance(v, (float, np.ndarray)))


# ----------------------------------------------------------------------------- battery

def test_battery_trials_and_largest_push(reference):
    trials = battery_trials(reference)
    kinds = [t.kind for t in trials]
    assert kinds.count("baseline") == 1 and kinds.count("push") == 2 * 5 * 4
    assert kinds.count("step") == 4 and kinds.count("weakness") == 3
    assert len({t.name for t in trials}) == len(trials)
    assert len(battery_trials(reference, quick=True)) == 3
    res = [{"kind": "push", "direction": "forward", "phase_name": "p", "impulse_Ns": j,
            "survived": ok} for j, ok in ((5, True), (10, True), (20, False), (40, True))]
    assert largest_push_survived(res) == {("forward", "p"): 10}


def test_perturb_command_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "perturb.json"
    code = cli.main(["perturb", str(default_reference_path("low")), "--quick", "--workers", "2",
                     "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    trials = doc["solutions"][default_reference_path("low").stem]["trials"]
    assert len(trials) == 3 and all(isinstance(t["survived"], bool) for t in trials)
    by_name = {t["name"]: t for t in trials}
    assert by_name["baseline"]["survived"]
    assert by_name["push -80 N s @ crutch_stance"]["fell"]
    summary = doc["solutions"][default_reference_path("low").stem]["summary"]
    assert summary["baseline_survived"] and summary["trials"] == 3
    printed = capsys.readouterr()
    assert "largest push survived" in printed.out and "[3/3]" in printed.err


def test_perturb_command_bad_input(tmp_path):
    assert cli.main(["perturb", str(tmp_path / "missing.npz"), "--quick"]) == 2
    assert cli.main(["perturb", str(default_reference_path("low")), "--workers", "0"]) == 2
