"""The model's state layout, its get/set on MjData and the gait clock: defined
once, used by the solution file, the environment, the controller, the
renderer, the features and the replay (ground forces at many states are
:mod:`crutchenv.contacts`').  Only numpy: importable anywhere.

State.  ``x = [qpos (5), qvel (5), act (6)]`` (16,): qpos = [root_x (m),
root_z (m), trunk, hip, shoulder (rad)], qvel their rates (m/s, rad/s), act
the six actuators' activations 0..1 in :data:`crutchenv.model.ACTUATORS`
order (the order of ``MjData.act``).  Sign conventions are docs/model.md
sec. 1's.  Arrays of states keep the state on the last axis.

Gait clock.  A gait is given at node times ``t_nodes`` (s, increasing) over
one cycle; values between nodes are linear in time (:func:`interp`).  Over
many cycles a gait is periodic in everything but root_x, which advances one
stride per cycle (:meth:`crutchenv.solution.Solution.state_at`).
"""

from __future__ import annotations

import numpy as np

NQ, NV, NA, NU = 5, 5, 6, 6      # coordinates, velocities, activations, excitations
NX = NQ + NV + NA
QPOS = slice(0, NQ)
QVEL = slice(NQ, NQ + NV)
ACT = slice(NQ + NV, NX)


# ----------------------------------------------------------------------------- layout

def split(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos, qvel, act) views of states ``x`` (..., 16)."""
    x = np.asarray(x)
    return x[..., QPOS], x[..., QVEL], x[..., ACT]


def join(qpos, qvel, act) -> np.ndarray:
    """States (..., 16) from their parts."""
    return np.concatenate([np.asarray(qpos, float), np.asarray(qvel, float),
                           np.asarray(act, float)], axis=-1)


def get_state(data) -> np.ndarray:
    """The state [qpos, qvel, act] (16,) of ``data``, a copy."""
    return np.concatenate([data.qpos, data.qvel, data.act])


def set_state(data, x) -> None:
    """Write state ``x`` (16,) into ``data``'s (an MjData) qpos, qvel and act
    (Gymnasium's ``MujocoEnv.set_state`` leaves ``act`` alone; this does not)."""
    data.qpos[:], data.qvel[:], data.act[:] = split(x)


# ----------------------------------------------------------------------------- gait clock

def locate(t_nodes: np.ndarray, t) -> tuple[np.ndarray, np.ndarray]:
    """Left node index j and weight w in [0, 1] of times ``t`` (s) on the node
    times ``t_nodes``: a time lies between nodes j and j+1, at fraction w;
    times outside the nodes are clamped to the first or last interval's end."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    j = np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, len(t_nodes) - 2)
    w = np.clip((t - t_nodes[j]) / (t_nodes[j + 1] - t_nodes[j]), 0.0, 1.0)
    return j, w


def interp(t_nodes: np.ndarray, values: np.ndarray, t) -> np.ndarray:
    """Rows of ``values`` (N, k), linear in time between the nodes, at times
    ``t`` (M,) (s): an (M, k) array."""
    j, w = locate(t_nodes, t)
    return (1.0 - w[:, None]) * values[j] + w[:, None] * values[j + 1]


def slope(t_nodes: np.ndarray, values: np.ndarray, t) -> np.ndarray:
    """Rate of change (per s) of :func:`interp`'s interpolation at ``t``."""
    j, _ = locate(t_nodes, t)
    return (values[j + 1] - values[j]) / (t_nodes[j + 1] - t_nodes[j])[:, None]


def cycles(t, cycle_time: float) -> tuple[np.ndarray, np.ndarray]:
    """(cycle number, time within the cycle) of times ``t`` (s) on a periodic clock."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    n = np.floor(t / cycle_time + 1e-12)
    return n.astype(int), np.clip(t - n * cycle_time, 0.0, cycle_time)
