r"""A stabilizing feedback controller for a reference gait: periodic time-varying LQR.

The optimized gaits are open-loop unstable (replayed with their own
excitations, the 0.6 m/s low-SCI gait falls within a cycle), so anything that
walks a reference gait in the MuJoCo world for more than a step needs
feedback.  :class:`GaitController` is that feedback: a discrete, periodic,
time-varying linear-quadratic regulator on MuJoCo's own dynamics, linearized
along the reference::

    u(t) = clip(u_ref(t + dt/2) + k_ff(t) - K(t) (s - s_ref(t)), 0, 1)

with ``s`` the state without the forward position,
``s = [root_z, trunk, hip, shoulder, qvel (5), act (6)]`` (15; the dynamics do
not depend on root_x on flat ground, and the gait clock, not the distance
walked, says where in the cycle the body should be), ``s_ref(t)`` the
reference state at the gait time ``t`` (modulo the cycle time), ``K(t)`` the
(6, 15) feedback gains and ``k_ff(t)`` a feedforward correction of the
excitations (see below).  Excitations are held for one control step
``dt = frame_skip * timestep`` (the environment's), so the feedforward is the
reference excitation in the middle of the step.

How the gains are computed (:func:`compute_gains`):

1. The cycle of duration ``T`` is cut into ``K = round(T / dt)`` knots
   ``t_k = k T / K`` (about 10 ms apart).
2. At every knot, the control step -- ``frame_skip`` RK4 steps of the model
   with the excitations held -- is finite-differenced around the reference
   (central differences in the state; one-sided in each excitation, inward
   from the bounds 0 and 1, since the plugins clamp excitations to 0..1):
   ``s_{k+1} ~ A_k s_k + B_k u_k + c_k``.  (``mjd_transitionFD`` refuses
   RK4.)  The contact law is smooth, so the linearization is valid across
   the contact switches of the hybrid gait, close to the reference.
3. The reference is a collocation solution, not an exact trajectory of the
   simulator: the step from ``s_ref(t_k)`` lands a little off
   ``s_ref(t_{k+1})``.  That defect ``d_k`` enters the linear model as a
   known disturbance, ``e_{k+1} = A_k e_k + B_k v_k + d_k``.
4. The periodic Riccati recursion for the cost ``sum e'Qe + v'Rv`` runs
   backward over the cycle, wrapping at the cycle boundary, until the gains
   of two successive sweeps agree (``tol``); the affine part of the value
   function gives ``k_ff``, the excitation change that cancels the defects
   on average.

Weights: ``Q = diag(1 / scale^2)`` with the ``state_scale`` (m, rad, m/s,
rad/s, activation: the errors considered large) and ``R = diag(1 /
control_scale^2)`` (excitation).  The controller feeds the hip height back
relative to the ground under the hip when it has the environment
(:meth:`GaitController.act`; on a step or slope the body should follow the
ground), and the absolute hip height from the observation
(:meth:`GaitController.policy`: it assumes flat ground at 0).

Gains depend only on the model, the reference, the control step and the
weights: :func:`compute_gains` caches them in memory (and in ``cache_dir``
if given, as ``gains_<hash>.npz``: point it at a results folder, never at the
package).  The controller is picklable (process pools get the gains with it).

Example::

    import gymnasium as gym, crutchenv
    from crutchenv.controller import GaitController
    env = gym.make("CrutchGait-v0", max_episode_steps=4000)   # the low-SCI reference
    ctrl = GaitController.for_env(env)
    obs, info = env.reset(seed=0)
    for _ in range(4000):
        obs, reward, terminated, truncated, info = env.step(ctrl.act(env))
        if terminated or truncated:
            break

``ctrl.policy(obs)`` is the same controller as a function of the 17-element
observation alone (the phase comes from its sin/cos clock); ``ctrl.act(env)``
reads the gait time and the ground from the environment.

Units: SI (m, s, rad); excitations and activations 0..1.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from . import model as _model
from .solution import Solution

__all__ = ["GaitController", "Gains", "compute_gains", "jacobians", "linearize_step", "expm",
           "model_for_reference",
           "DEFAULT_STATE_SCALE", "DEFAULT_CONTROL_SCALE", "NS", "NU"]

NQ, NV, NA = 5, 5, 6
NS = NQ - 1 + NV + NA        # controlled state: qpos without root_x, qvel, act
NU = 6

# errors considered large (the LQR weights are 1/scale^2): root_z (m), trunk, hip,
# shoulder (rad), velocities of root_x, root_z (m/s), trunk, hip, shoulder (rad/s),
# the six activations
DEFAULT_STATE_SCALE = (0.02, 0.05, 0.05, 0.05,
                       0.2, 0.2, 0.5, 0.5, 0.5,
                       1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
DEFAULT_CONTROL_SCALE = 0.3       # excitation

_CACHE: dict[str, "Gains"] = {}


# ----------------------------------------------------------------------------- reference

def model_for_reference(reference: Solution, **overrides) -> mujoco.MjModel:
    """The model the reference was solved with, from its ``options`` (sci,
    hip_strength, mass, height, crutch_length), with ``overrides`` (arguments of
    :func:`crutchenv.load_model`) on top."""
    opts = reference.options or {}
    kwargs = {"sci": opts.get("sci", "low"), "hip_strength": opts.get("hip_strength"),
              "mass": opts.get("mass", _model.REFERENCE_MASS),
              "height": opts.get("height", _model.REFERENCE_HEIGHT),
              "crutch_length": opts.get("crutch_length")}
    kwargs.update(overrides)
    return _model.load_model(**kwargs)


def _interp(t_nodes: np.ndarray, values: np.ndarray, tc) -> np.ndarray:
    """Values (rows) linear in time between the nodes at in-cycle times ``tc`` (s)."""
    tc = np.atleast_1d(np.asarray(tc, dtype=float))
    j = np.clip(np.searchsorted(t_nodes, tc, side="right") - 1, 0, len(t_nodes) - 2)
    w = np.clip((tc - t_nodes[j]) / (t_nodes[j + 1] - t_nodes[j]), 0.0, 1.0)[:, None]
    return (1.0 - w) * values[j] + w * values[j + 1]


def _slope(t_nodes: np.ndarray, values: np.ndarray, tc) -> np.ndarray:
    """Rate of change (per s) of the piecewise-linear interpolation at ``tc``."""
    tc = np.atleast_1d(np.asarray(tc, dtype=float))
    j = np.clip(np.searchsorted(t_nodes, tc, side="right") - 1, 0, len(t_nodes) - 2)
    return (values[j + 1] - values[j]) / (t_nodes[j + 1] - t_nodes[j])[:, None]


def _fingerprint(reference: Solution, m: mujoco.MjModel, frame_skip: int,
                 state_scale: np.ndarray, control_scale: np.ndarray) -> str:
    """A hash of everything the gains depend on."""
    h = hashlib.sha256()
    for arr in (reference.t, reference.x, reference.u, state_scale, control_scale):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    params = _model.model_parameters(m)
    params["timestep"] = float(m.opt.timestep)
    params["integrator"] = int(m.opt.integrator)
    h.update(json.dumps(params, sort_keys=True).encode())
    h.update(f"frame_skip={frame_skip};v2".encode())
    return h.hexdigest()[:20]


# ----------------------------------------------------------------------------- linearization

def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring with a (6, 6) Pade approximant
    (the scaled matrix has 1-norm <= 0.5, error < 1e-15 relative)."""
    norm = float(np.abs(a).sum(axis=0).max())
    n_sq = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0 ** n_sq)
    q = 6
    c = 1.0
    eye = np.eye(len(a))
    num, den, power = eye.copy(), eye.copy(), eye.copy()
    for j in range(1, q + 1):
        c *= (q - j + 1) / (j * (2 * q - j + 1))
        power = power @ x
        num += c * power
        den += (-c if j % 2 else c) * power
    out = np.linalg.solve(den, num)
    for _ in range(n_sq):
        out = out @ out
    return out


class _Dynamics:
    """The continuous dynamics ds/dt = f(s, u) of the controlled state
    (root_x fixed at 0: it does not enter on flat ground) through mj_forward."""

    def __init__(self, m: mujoco.MjModel):
        self.m, self.d = m, mujoco.MjData(m)

    def __call__(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        d = self.d
        d.qpos[0] = 0.0
        d.qpos[1:] = s[:NQ - 1]
        d.qvel[:] = s[NQ - 1:NQ - 1 + NV]
        d.act[:] = s[NQ - 1 + NV:]
        d.ctrl[:] = u
        mujoco.mj_forward(self.m, d)
        return np.concatenate([d.qvel[1:], d.qacc, d.act_dot])


def jacobians(m: mujoco.MjModel, s: np.ndarray, u: np.ndarray, eps_state: float = 1e-7,
              eps_control: float = 1e-6, dynamics: _Dynamics | None = None):
    """Finite-difference Jacobians of the continuous dynamics at (s, u).

    Args:
        m: the model.
        s: controlled state (15): [root_z, trunk, hip, shoulder, qvel (5), act (6)].
        u: excitations (6), 0..1.

    Returns:
        ``(f, J, Bc)``: ds/dt (15), d f / d s (15, 15) by central differences,
        d f / d u (15, 6) by one-sided differences pointing into 0..1 (the
        plugins clamp excitations to 0..1, so the outward derivative is 0).
    """
    f = dynamics or _Dynamics(m)
    f0 = f(s, u)
    J = np.empty((NS, NS))
    for i in range(NS):
        sp, sm = s.copy(), s.copy()
        sp[i] += eps_state
        sm[i] -= eps_state
        J[:, i] = (f(sp, u) - f(sm, u)) / (2.0 * eps_state)
    Bc = np.empty((NS, NU))
    for i in range(NU):
        h = eps_control if u[i] <= 0.5 else -eps_control
        up = u.copy()
        up[i] += h
        Bc[:, i] = (f(s, up) - f0) / h
    return f0, J, Bc


def linearize_step(m: mujoco.MjModel, s_sub: np.ndarray, sdot_sub: np.ndarray,
                   u: np.ndarray, h: float, dynamics: _Dynamics | None = None):
    """Linear model of one control step along a reference, exact in time.

    The step is ``len(s_sub)`` intervals of ``h`` s with the excitations ``u``
    held; ``s_sub`` (n, 15) is the reference state in the middle of each
    interval and ``sdot_sub`` (n, 15) the reference's own rate of change there.
    On each interval the error ``e = s - s_ref`` obeys ``de/dt = J e + Bc v + r``
    (``r = f(s_ref, u) - ds_ref/dt``, the reference's dynamics residual), which
    is integrated exactly with the matrix exponential, so the stiff modes of
    the contact law (the crutch-tip friction has eigenvalues near -4e4 /s)
    are damped out as in the true dynamics.  (Finite differences of the RK4
    simulation step itself are useless here: at 1-2 ms steps that mode is
    outside RK4's stability region, and the simulated tip chatters.)

    Returns:
        ``(A, B, c)``: ``e_next = A e + B v + c`` over the step, (15, 15),
        (15, 6), (15,).
    """
    dyn = dynamics or _Dynamics(m)
    A, B, c = np.eye(NS), np.zeros((NS, NU)), np.zeros(NS)
    aug = np.zeros((NS + NU + 1, NS + NU + 1))
    for s, sdot in zip(s_sub, sdot_sub):
        f0, J, Bc = jacobians(m, s, u, dynamics=dyn)
        aug[:NS, :NS] = J * h
        aug[:NS, NS:NS + NU] = Bc * h
        aug[:NS, -1] = (f0 - sdot) * h
        phi = expm(aug)
        Ai, Gi, ci = phi[:NS, :NS], phi[:NS, NS:NS + NU], phi[:NS, -1]
        A, B, c = Ai @ A, Ai @ B + Gi, Ai @ c + ci
    return A, B, c


# ----------------------------------------------------------------------------- gains

@dataclass
class Gains:
    """Periodic LQR gains over one reference cycle.

    ``t`` (K,) knot times in the cycle (s), ``period`` the cycle time (s),
    ``K`` (K, 6, 15) feedback gains, ``k_ff`` (K, 6) feedforward excitation
    corrections, ``s_ref`` (K, 15) and ``u_ff`` (K, 6) the reference state at
    the knots and the reference excitation in the middle of each step,
    ``defect`` (K, 15) of the linear model, ``closed_loop_rho`` the spectral
    radius of the closed-loop monodromy matrix (< 1: the linearized gait is
    stable), ``open_loop_rho`` that of the open loop, ``sweeps`` the backward
    Riccati sweeps needed, ``compute_time`` (s) and ``key`` the cache key.
    """

    t: np.ndarray
    period: float
    dt: float
    K: np.ndarray
    k_ff: np.ndarray
    s_ref: np.ndarray
    u_ff: np.ndarray
    defect: np.ndarray
    closed_loop_rho: float
    open_loop_rho: float
    sweeps: int
    compute_time: float
    key: str = ""
    info: dict = field(default_factory=dict)

    _ARRAYS = ("t", "K", "k_ff", "s_ref", "u_ff", "defect")
    _SCALARS = ("period", "dt", "closed_loop_rho", "open_loop_rho", "sweeps", "compute_time")

    def save(self, path: str | os.PathLike) -> Path:
        """Write the gains as an ``.npz`` (atomic: temporary file, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        meta = {k: getattr(self, k) for k in self._SCALARS}
        meta.update(key=self.key, info=self.info)
        np.savez(tmp, meta=np.array(json.dumps(meta)),
                 **{k: getattr(self, k) for k in self._ARRAYS})
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Gains":
        """Read gains written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in cls._ARRAYS}
        return cls(**arrays, **{k: meta[k] for k in cls._SCALARS}, key=meta["key"],
                   info=meta.get("info", {}))


def _riccati_step(P, s, A, B, d, Q, R):
    """One backward step of the affine LQR recursion; returns (P, s, K, k_ff)."""
    PB = P @ B
    S = R + B.T @ PB
    K = np.linalg.solve(S, PB.T @ A)
    k_ff = -np.linalg.solve(S, B.T @ (P @ d + s))
    Acl = A - B @ K
    P_new = Q + A.T @ P @ Acl
    P_new = 0.5 * (P_new + P_new.T)
    s_new = -K.T @ (R @ k_ff) + Acl.T @ (P @ (B @ k_ff + d) + s)
    return P_new, s_new, K, k_ff


def _periodic_riccati(A, B, d, Q, R, tol: float, max_sweeps: int):
    """Backward sweeps over the cycle until the gains converge (relative change
    of K below tol between sweeps).  Returns (K, k_ff, sweeps)."""
    n = len(A)
    P, s = Q.copy(), np.zeros(NS)
    K = np.zeros((n, NU, NS))
    k_ff = np.zeros((n, NU))
    K_prev = None
    for sweep in range(1, max_sweeps + 1):
        for k in range(n - 1, -1, -1):
            P, s, K[k], k_ff[k] = _riccati_step(P, s, A[k], B[k], d[k], Q, R)
        if K_prev is not None:
            change = np.abs(K - K_prev).max() / max(np.abs(K).max(), 1e-12)
            if change < tol:
                return K, k_ff, sweep
        K_prev = K.copy()
    raise RuntimeError(f"the periodic Riccati recursion did not converge in {max_sweeps} "
                       f"cycles (is the gait stabilizable with these actuators?); "
                       f"try other weights")


def _monodromy_rho(A, B, K) -> tuple[float, float]:
    """Spectral radii of the open- and closed-loop one-cycle maps."""
    Mo, Mc = np.eye(NS), np.eye(NS)
    for k in range(len(A)):
        Mo = A[k] @ Mo
        Mc = (A[k] - B[k] @ K[k]) @ Mc
    return (float(np.abs(np.linalg.eigvals(Mo)).max()),
            float(np.abs(np.linalg.eigvals(Mc)).max()))


def compute_gains(reference: Solution, m: mujoco.MjModel | None = None, frame_skip: int = 5,
                  state_scale=DEFAULT_STATE_SCALE, control_scale=DEFAULT_CONTROL_SCALE,
                  cache_dir: str | os.PathLike | None = None, tol: float = 1e-6,
                  max_sweeps: int = 60) -> Gains:
    """Periodic LQR gains for a reference gait (see the module docstring).

    Args:
        reference: the gait (one cycle).
        m: the model to linearize (default: the reference's own,
            :func:`model_for_reference`); its timestep and integrator are the
            simulation's.
        frame_skip: simulation steps per control step (the env's).
        state_scale: 15 errors considered large (m, rad, m/s, rad/s, 0..1).
        control_scale: excitation change considered large (a number or 6).
        cache_dir: folder for an on-disk cache (``gains_<key>.npz``), or None.
        tol: convergence tolerance of the gains between Riccati sweeps.
        max_sweeps: most backward sweeps over the cycle.

    Returns:
        The :class:`Gains`; computed once per (model, reference, frame_skip,
        weights) in a process, and read from ``cache_dir`` if it has them.
    """
    if m is None:
        m = model_for_reference(reference)
    frame_skip = int(frame_skip)
    qs = np.broadcast_to(np.asarray(state_scale, dtype=float), (NS,)).copy()
    rs = np.broadcast_to(np.asarray(control_scale, dtype=float), (NU,)).copy()
    if not (np.all(qs > 0) and np.all(rs > 0)):
        raise ValueError("state_scale and control_scale must be > 0")
    key = _fingerprint(reference, m, frame_skip, qs, rs)
    if key in _CACHE:
        return _CACHE[key]
    path = Path(cache_dir) / f"gains_{key}.npz" if cache_dir is not None else None
    if path is not None and path.is_file():
        gains = Gains.load(path)
        _CACHE[key] = gains
        return gains

    t_start = time.perf_counter()
    T = float(reference.cycle_time)
    h = float(m.opt.timestep)
    dt = frame_skip * h
    n = max(4, int(round(T / dt)))
    t = np.arange(n) * (T / n)
    s_ref = _interp(reference.t, reference.x, t)[:, 1:]
    u_ff = np.clip(_interp(reference.t, reference.u, (t + 0.5 * dt) % T), 0.0, 1.0)
    t_sub = (t[:, None] + (np.arange(frame_skip) + 0.5) * h) % T          # (n, fs)
    s_sub = _interp(reference.t, reference.x, t_sub.ravel())[:, 1:].reshape(n, frame_skip, NS)
    sdot_sub = _slope(reference.t, reference.x, t_sub.ravel())[:, 1:].reshape(
        n, frame_skip, NS)
    dyn = _Dynamics(m)
    A = np.empty((n, NS, NS))
    B = np.empty((n, NS, NU))
    defect = np.empty((n, NS))
    for k in range(n):
        A[k], B[k], defect[k] = linearize_step(m, s_sub[k], sdot_sub[k], u_ff[k], h, dyn)
    Q = np.diag(1.0 / qs ** 2)
    R = np.diag(1.0 / rs ** 2)
    K, k_ff, sweeps = _periodic_riccati(A, B, defect, Q, R, tol, max_sweeps)
    rho_open, rho_closed = _monodromy_rho(A, B, K)
    gains = Gains(t=t, period=T, dt=dt, K=K, k_ff=k_ff, s_ref=s_ref, u_ff=u_ff,
                  defect=defect, closed_loop_rho=rho_closed, open_loop_rho=rho_open,
                  sweeps=sweeps, compute_time=time.perf_counter() - t_start, key=key,
                  info={"knots": n, "frame_skip": frame_skip,
                        "timestep": float(m.opt.timestep),
                        "state_scale": qs.tolist(), "control_scale": rs.tolist()})
    _CACHE[key] = gains
    if path is not None:
        gains.save(path)
    return gains


# ----------------------------------------------------------------------------- controller

class GaitController:
    """Periodic LQR tracking of a reference gait (see the module docstring).

    Args:
        reference: the gait to walk (a Solution or a path to one).
        model: the model the gains are computed for (default: the reference's
            own).  Pass the environment's model to design for a weakened or
            resized body; with the default, such a body is an unmodelled
            perturbation.
        frame_skip: simulation steps per control step (the environment's, 5).
        state_scale, control_scale, cache_dir: see :func:`compute_gains`.
        use_feedforward: add the defect-cancelling ``k_ff`` (default True).

    ``policy(obs)`` and ``act(env)`` return excitations (6,) in 0..1.
    """

    def __init__(self, reference, model: mujoco.MjModel | None = None, frame_skip: int = 5,
                 state_scale=DEFAULT_STATE_SCALE, control_scale=DEFAULT_CONTROL_SCALE,
                 cache_dir=None, use_feedforward: bool = True):
        if not isinstance(reference, Solution):
            reference = Solution.load(reference)
        self.reference = reference
        self.gains = compute_gains(reference, model, frame_skip, state_scale, control_scale,
                                   cache_dir=cache_dir)
        self.use_feedforward = bool(use_feedforward)
        self.frame_skip = int(frame_skip)
        self._prepare()

    @classmethod
    def for_env(cls, env, **kwargs) -> "GaitController":
        """The controller of an environment's reference gait, for its control
        step; ``kwargs`` as the constructor's (``model`` defaults to the
        reference's own model, not the environment's)."""
        base = env.unwrapped
        if base.reference is None:
            raise ValueError("the environment has no reference gait to stabilize "
                             "(reference='stand' or no shipped gait for this sci)")
        return cls(base.reference, frame_skip=base.frame_skip, **kwargs)

    def _prepare(self) -> None:
        """Per-knot arrays, padded with the first knot at t = T for interpolation."""
        g = self.gains
        ff = g.u_ff + (g.k_ff if self.use_feedforward else 0.0)
        self._t = np.append(g.t, g.period)
        self._K = np.concatenate([g.K, g.K[:1]])
        self._u0 = np.concatenate([ff, ff[:1]])
        self._s_ref = np.concatenate([g.s_ref, g.s_ref[:1]])
        self._h = g.period / len(g.t)

    def __getstate__(self):
        return {"reference": self.reference, "gains": self.gains,
                "use_feedforward": self.use_feedforward, "frame_skip": self.frame_skip}

    def __setstate__(self, state):
        self.__dict__.update(state)
        _CACHE.setdefault(self.gains.key, self.gains)
        self._prepare()

    @property
    def cycle_time(self) -> float:
        """The reference's cycle time (s)."""
        return self.gains.period

    def control(self, gait_time: float, s: np.ndarray) -> np.ndarray:
        """Excitations (6,) in 0..1 for the controlled state ``s`` (15: root_z,
        trunk, hip, shoulder, qvel, act; root_z above the ground) at gait time
        ``gait_time`` (s; any number of cycles)."""
        tc = gait_time % self.gains.period
        x = tc / self._h
        k = min(int(x), len(self._t) - 2)
        w = x - k
        K = (1.0 - w) * self._K[k] + w * self._K[k + 1]
        err = s - ((1.0 - w) * self._s_ref[k] + w * self._s_ref[k + 1])
        u = (1.0 - w) * self._u0[k] + w * self._u0[k + 1] - K @ err
        return np.clip(u, 0.0, 1.0)

    def reference_state(self, gait_time: float) -> np.ndarray:
        """The controlled reference state (15) at gait time ``gait_time`` (s)."""
        tc = gait_time % self.gains.period
        return _interp(self.reference.t, self.reference.x, tc)[0, 1:]

    def policy(self, obs) -> np.ndarray:
        """Excitations from the environment's 17-element observation (with a
        reference: [root_z, trunk, hip, shoulder, qvel, act, sin, cos]); the
        phase comes from the sin/cos clock, the ground is taken flat at 0."""
        obs = np.asarray(obs, dtype=float)
        if obs.shape != (NS + 2,):
            raise ValueError(f"policy(obs) needs the {NS + 2}-element observation of an "
                             f"environment with a reference gait, got shape {obs.shape}")
        phase = (math.atan2(obs[NS], obs[NS + 1]) / (2.0 * math.pi)) % 1.0
        return self.control(phase * self.gains.period, obs[:NS])

    __call__ = policy

    def act(self, env) -> np.ndarray:
        """Excitations for an environment's current state at its gait time, with
        the hip height taken above the ground under the hip."""
        base = env.unwrapped
        d = base.data
        s = np.concatenate([d.qpos[1:], d.qvel, d.act])
        s[0] = base.hip_height
        return self.control(base.gait_time, s)
