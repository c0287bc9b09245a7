"""Ground reaction forces, contact heights and contact-point velocities at many
states of the model, as MuJoCo computes them.

:func:`contact_outputs` evaluates the contact plugin at a batch of states
(:mod:`crutchenv.state` layout) in one ``mujoco.rollout`` call:
``grf_<site>`` [Fx, Fy] (N, on the body, forward +, up +) and
``height_<site>`` (m above the ground, negative = penetration) for the foot
and the crutch tip.  With MuJoCo's native contacts (``contact="native"``) the
forces are MuJoCo's contact forces on the foot and tip spheres.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
from mujoco import rollout as _rollout

from .model import (CONTACT_INSTANCE, CONTACT_NSTATE, SITES, contact_parameters,
                    full_controls, plugin_state_layout)
from .state import NU, NX, set_state

_FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


def contact_geoms(m: mujoco.MjModel) -> list[list[int]]:
    """Geom ids of the native contact spheres of each contact site (foot, tip)."""
    out = []
    for site in contact_parameters(m)["sites"]:
        body = int(m.site_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)])
        out.append([g for g in range(m.ngeom) if m.geom_bodyid[g] == body
                    and (m.geom_contype[g] or m.geom_conaffinity[g])])
    return out


class ContactReader:
    """Ground reaction forces and heights at one state, read after ``mj_forward``."""

    def __init__(self, m: mujoco.MjModel):
        inst = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_PLUGIN, CONTACT_INSTANCE)
        if inst < 0:
            raise ValueError(f"the model has no {CONTACT_INSTANCE!r} plugin instance")
        self.adr = int(m.plugin_stateadr[inst])
        self.nsite = len(contact_parameters(m)["sites"])
        self.native = bool(m.geom_contype.any() or m.geom_conaffinity.any())
        self.geoms = contact_geoms(m) if self.native else None
        self._f6 = np.zeros(6)

    def read(self, m, d, grf: np.ndarray, heights: np.ndarray) -> None:
        """Fill ``grf`` (nsite, 2) [Fx, Fy] and ``heights`` (nsite,) from ``d``."""
        state = d.plugin_state[self.adr:self.adr + CONTACT_NSTATE * self.nsite].reshape(
            self.nsite, CONTACT_NSTATE)
        heights[:] = state[:, 2]
        grf[:] = state[:, :2]
        if self.native:
            for i in range(d.ncon):
                c = d.contact[i]
                for s, geoms in enumerate(self.geoms):
                    if c.geom1 in geoms or c.geom2 in geoms:
                        mujoco.mj_contactForce(m, d, i, self._f6)
                        world = c.frame.reshape(3, 3).T @ self._f6[:3]   # on geom2
                        if c.geom1 in geoms:
                            world = -world
                        grf[s, 0] += world[0]
                        grf[s, 1] += world[2]


class StepFriction:
    """The ground friction the last ``mj_step`` applied, as the contact plugin
    records it (``plugin_state``: ``step_friction_<site>`` of
    :func:`crutchenv.model.plugin_state_layout`).

    At a state the friction ``-mu Fy tanh(v / 2 v0)`` is ill-conditioned under
    load: its slope is ~5e4 N s/m, so a tip velocity off by 0.1 mm/s changes
    it by 5 N.  An implicit step applies the friction at its start state plus
    the slope times the step's change of the contact point's velocity
    (``implicitfast`` gets the slope from the plugin's helper actuators, README
    "Physics step"), and that is the force that moved the body.  Evaluated
    again at the step's end state instead, the friction carries a spurious
    ``slope * dt * (dJ/dt) qvel`` (the contact point's velocity measured with
    the new configuration's Jacobian): 15 N of 72 at the loaded crutch tip of
    the ``low`` gait at 1 ms, first order in the step, a force no step
    applies.  The plugin's advance callback records the applied friction after
    every step (``crutchenv/plugins/contact.c``); ``mj_forward`` leaves it
    alone.  Under Euler it is the start state's friction; under RK4 that of
    its last stage; with the BDF2 step (``load_model(..., second_order=True)``)
    the step's mean friction consistent with its velocity update, which the
    BDF2 plugin writes at the forward pass at the step's end state (the
    environment's, or the next step's; :func:`crutchenv.bdf2.step_friction`).
    (The normal force is well conditioned: at a state it is what the next
    step applies.)

    :meth:`read` gives it per contact site (foot, crutch tip), Fx in N on the
    body, forward +.
    """

    def __init__(self, m: mujoco.MjModel):
        layout = plugin_state_layout(m)
        self._index = np.array([layout[f"step_friction_{site}"] for site in SITES])

    def read(self, m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
        """Friction Fx per site (nsite,) that the last ``mj_step`` applied."""
        return d.plugin_state[self._index]


def step_friction(model: mujoco.MjModel, x, u) -> dict[str, np.ndarray]:
    """The friction each step of a simulated run applied, from its states.

    ``x`` (M, 16): the run's states, one per step of ``model``'s integrator
    (of any lengths); ``u`` (M - 1, 6): the excitations held from ``x[k]`` to
    ``x[k + 1]``.  Returns ``{site: (M - 1,)}`` for the foot and the crutch
    tip: Fx (N) at ``x[k]`` plus the slope the plugin hands the integrator
    there times ``Jx(x[k]) (qvel[k + 1] - qvel[k])``, what the plugin records
    after each step (:class:`StepFriction`; written again here, in Python,
    for runs whose steps are gone, e.g. a replay), to be compared with a
    converged simulation's mean friction over the same interval.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    if len(u) != len(x) - 1:
        raise ValueError(f"u must hold one excitation row per step, {len(x) - 1}, "
                         f"got {len(u)}")
    layout = plugin_state_layout(model)
    fx = [layout[f"grf_{site}"].start for site in SITES]      # the plugin's Fx at a state
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in SITES]
    slopes = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"friction_dv_{s}")
              for s in SITES]
    d = mujoco.MjData(model)
    jac = np.zeros((3, model.nv))
    out = np.zeros((len(u), len(sites)))
    nq, nv = model.nq, model.nv
    for k in range(len(u)):
        set_state(d, x[k])
        d.ctrl[:NU] = u[k]
        mujoco.mj_forward(model, d)       # the step's start: kinematics, forces, slopes
        dv = x[k + 1, nq:nq + nv] - x[k, nq:nq + nv]
        for s, (site, slope) in enumerate(zip(sites, slopes)):
            out[k, s] = d.plugin_state[fx[s]]
            if slope >= 0:
                mujoco.mj_jacSite(model, d, jac, None, site)
                out[k, s] += d.ctrl[slope] * (jac[0] @ dv)
    return {site: out[:, s] for s, site in enumerate(SITES)}


def _plugin_offset(m: mujoco.MjModel) -> int:
    """Index of plugin_state[0] in a FULLPHYSICS state vector (time, qpos, qvel,
    act, ... come first, in the order of their mjtState bits)."""
    below = int(_FULLPHYSICS) & (int(mujoco.mjtState.mjSTATE_PLUGIN) - 1)
    return int(mujoco.mj_stateSize(m, below))


def contact_outputs(model: mujoco.MjModel, x, u=None) -> dict[str, np.ndarray]:
    """Ground forces and contact heights at states ``x`` (M, 16).

    ``u`` (M, 6): the excitations at those states (the friction helpers follow
    them; None: zeros).  Returns ``grf_foot``, ``grf_crutch_tip`` (M, 2) and
    ``height_foot``, ``height_crutch_tip`` (M,) (module docstring).

    Plugin contact: the plugin's own outputs exactly at each state, from one
    batched ``mujoco.rollout`` of a single explicit-Euler step per state (the
    step evaluates ``mj_forward`` at the state and only then advances it, so
    the plugin state it returns holds the outputs *at* the state).  Native
    contact: one ``mj_forward`` per state.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    M = x.shape[0]
    u = np.zeros((M, NU)) if u is None else np.atleast_2d(np.asarray(u, dtype=float))
    reader = ContactReader(model)
    grf = np.zeros((M, reader.nsite, 2))
    heights = np.zeros((M, reader.nsite))
    if M and not reader.native:
        m = copy.deepcopy(model)
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        init = np.zeros((M, mujoco.mj_stateSize(m, _FULLPHYSICS)))
        init[:, 1:1 + NX] = x
        out, _ = _rollout.rollout(m, mujoco.MjData(m), init,
                                  full_controls(m, u)[:, None, :], nstep=1)
        adr = _plugin_offset(m) + reader.adr
        ps = out[:, 0, adr:adr + CONTACT_NSTATE * reader.nsite].reshape(M, reader.nsite,
                                                                         CONTACT_NSTATE)
        grf, heights = ps[:, :, :2].copy(), ps[:, :, 2].copy()
    elif M:
        d = mujoco.MjData(model)
        for i in range(M):
            set_state(d, x[i])
            d.ctrl[:NU] = u[i]
            mujoco.mj_forward(model, d)
            reader.read(model, d, grf[i], heights[i])
    out = {}
    for s, site in enumerate(SITES):
        out[f"grf_{site}"] = grf[:, s]
        out[f"height_{site}"] = heights[:, s]
    return out


def site_velocities(model: mujoco.MjModel, x) -> dict[str, np.ndarray]:
    """Horizontal velocity (m/s, forward +) of the foot and the crutch tip at
    states ``x`` (M, 16): ``{site: (M,)}``."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    d = mujoco.MjData(model)
    jac = np.zeros((3, model.nv))
    ids = {s: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in SITES}
    out = {s: np.zeros(x.shape[0]) for s in SITES}
    for i in range(x.shape[0]):
        set_state(d, x[i])
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        for s, sid in ids.items():
            mujoco.mj_jacSite(model, d, jac, None, sid)
            out[s][i] = float(jac[0] @ d.qvel)
    return out
