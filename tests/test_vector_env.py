"""CrutchGait-v0 as vector environments (gymnasium.make_vec, sync and async),
with the symmetric action space that many RL libraries expect.  Real MuJoCo with
the C plugins in every sub-environment (async: in worker processes)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction

import crutchenv  # noqa: F401  (registers CrutchGait-v0)

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
N_ENVS = 2
# the fast physics (2 ms RK4) keeps these tests short; the API is the same
FAST = {"timestep": 2e-3, "integrator": "RK4"}


def rollout(envs, actions, seed=0):
    """Reset with ``seed`` and step ``actions`` (T, n, 6); the stacked observations,
    rewards, terminations and truncations."""
    obs, _ = envs.reset(seed=seed)
    out = {"obs": [obs], "reward": [], "terminated": [], "truncated": []}
    for a in actions:
        obs, reward, terminated, truncated, _ = envs.step(a)
        for k, v in zip(out, (obs, reward, terminated, truncated)):
            out[k].append(v)
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def falling_actions():
    """Excitations that make the body fall within the episode (all extensors on,
    flexors off): every sub-environment terminates and is reset."""
    a = np.zeros((120, N_ENVS, 6), dtype=np.float32)
    a[:, :, [1, 2, 5]] = 1.0
    return a


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_steps_and_resets(mode, falling_actions):
    envs = gym.make_vec("CrutchGait-v0", num_envs=N_ENVS, vectorization_mode=mode, **FAST)
    try:
        assert envs.num_envs == N_ENVS
        assert envs.single_action_space == gym.spaces.Box(0, 1, (6,), np.float32)
        assert envs.action_space.shape == (N_ENVS, 6)
        assert envs.observation_space.shape == (N_ENVS, 17)
        out = rollout(envs, falling_actions)
        assert np.isfinite(out["obs"]).all() and np.isfinite(out["reward"]).all()
        assert out["terminated"].any(axis=0).all()     # each sub-env fell ...
        # ... and was reset on the next step (autoreset "next step"): the hip is
        # back at the reference's starting height
        t = int(np.argmax(out["terminated"][:, 0]))
        start_height = out["obs"][0, 0, 0]
        assert abs(out["obs"][t + 2, 0, 0] - start_height) < 0.02
    finally:
        envs.close()


def test_sync_and_async_agree(falling_actions):
    """Same seeds, same actions: the worker processes run the same physics."""
    results = []
    for mode in ("sync", "async"):
        envs = gym.make_vec("CrutchGait-v0", num_envs=N_ENVS, vectorization_mode=mode, **FAST)
        try:
            results.append(rollout(envs, falling_actions[:40], seed=3))
        finally:
            envs.close()
    for key in results[0]:
        np.testing.assert_array_equal(results[0][key], results[1][key])


def test_symmetric_action_space():
    """RescaleAction on each sub-environment: actions in [-1, 1], -1 -> excitation
    0, +1 -> excitation 1."""
    envs = gym.make_vec("CrutchGait-v0", num_envs=N_ENVS, vectorization_mode="sync",
                        wrappers=[lambda env: RescaleAction(env, -1.0, 1.0)], **FAST)
    try:
        assert envs.single_action_space == gym.spaces.Box(-1, 1, (6,), np.float32)
        envs.reset(seed=0)
        _, _, _, _, info = envs.step(np.tile([-1, 1, -1, 1, 0, 0], (N_ENVS, 1)))
        # the activations moved toward the commanded excitations 0, 1, 0, 1, 0.5, 0.5
        act = info["activations"][0]
        assert act[1] > act[0] and act[3] > act[2]
        # the six excitations (ctrl[6:] are the friction helpers the contact plugin sets)
        assert envs.envs[0].unwrapped.data.ctrl[:6].tolist() == [0, 1, 0, 1, 0.5, 0.5]
    finally:
        envs.close()
