r"""Gain synthesis for the gait controller: periodic time-varying LQR along a reference.

The optimized gaits are strongly open-loop unstable (replayed with their own
excitations they fall within about two cycles; README, "Replaying and
validating in MuJoCo", has the measured growth of errors per cycle), so
anything that walks a reference gait in the MuJoCo world needs feedback.  This
module computes that feedback's gains (:func:`compute_gains`);
:class:`crutchenv.controller.GaitController` applies them at run time.  The
gains are those of a discrete periodic linear-quadratic regulator on the
model's dynamics linearized along the reference::

    u = u_nom(t) + v,   v = argmin over u in [0, 1]^6 of the LQR cost-to-go
                          near  k_ff(t) - K(t) (s - s_nom(t))

``s`` is the state without the forward position, ``s = [root_z, trunk, hip,
shoulder, qvel (5), act (6)]`` (15 numbers; on flat ground the dynamics do not
depend on root_x).  ``s_nom``/``u_nom`` are the reference state and excitation
(with the co-contraction below), ``K`` the (6, 15) gains and ``k_ff`` the
feedforward that cancels the reference's drift, all periodic in the gait time
``t``; the excitation of a control step (``dt``, the environment's ``env.dt``,
excitations held) is the reference's in the middle of the step.

How the gains are computed (:func:`compute_gains`; its time per shipped gait
is measured by benchmarks/bench_controller.py):

1. Knots ``t_k = k T / n``, ``n = round(T / dt)``: one per control step.
2. Linearization: the continuous dynamics ``ds/dt = f(s, u)`` (``mj_forward``)
   are finite-differenced at the nominal (central in the state, one-sided in
   each excitation, inward from 0 and 1 where the plugins clamp it) at 5
   points per step, and the error dynamics ``de/dt = J e + B_c v + r`` are
   integrated exactly with a matrix exponential: ``e_{k+1} = A_k e_k + B_k v_k
   + c_k``; ``r`` is the nominal's residual in the model's dynamics (the
   collocation solution is not an exact trajectory).  The contact law is
   smooth, so this holds through the contact switches, near the reference.
   Finite differences of the simulation step itself would tie the gains to
   one integrator and step, and through an explicit step they are useless:
   the ground friction (docs/model.md, sec. 3.1) is a stiff viscous mode near
   rest (sec. 3.3) that an explicit step at milliseconds does not resolve
   (the simulated contact point chatters, the step map has no useful
   derivative); the exponential damps it as the true dynamics do.  (How each
   integrator and step walks: README, "Physics step".)
   The nominal is first moved onto the model's own physics
   (``projection_iterations``, default 8; :func:`_project_nominal`): a
   collocation gait is a trajectory of the model only to its per-interval
   error, and at 100 nodes it misses most where the contacts strike (the
   high-SCI gait's foot force goes 2000 -> 4 -> 2200 N in 0.1 s), so an LQR
   linearized along it is built for states the physics cannot visit.
   Gauss-Newton steps on the periodic tracking problem -- knot states and
   held excitations whose control steps under ``mj_step`` (the model's
   timestep and integrator) join up over the cycle, as near the reference as
   the LQR weights ask -- shrink those joins 280-1900-fold on the shipped
   gaits (to 1e-4-1.3e-3 of ``state_scale``), the knots moving 1.2-3.3 mm and
   0.1-0.4 deg (``Gains.info["projection_*"]``); the gains are
   then linearized along the stepped nominal.  Without it no controller
   setting tried walked the 100-node high-SCI gait for more than 11 cycles
   (README, "Controller").
3. Co-contraction (``cocontraction``, default 0.05): for much of the cycle the
   optimized excitations are 0, where feedback could only raise them.  The
   nominal raises every actuator to at least ``cocontraction`` and balances
   the extra moment with its antagonists (the net hip and shoulder moments of
   the reference are kept; the activations follow their own dynamics); a
   joint without working antagonists (no active hip muscle at high SCI,
   docs/model.md sec. 8) is left alone.
4. Ground clearance: the optimized gait skims the ground with the swinging
   foot (by millimetres), and the linear model does not see a scuff.
   While a contact swings, its height error enters the cost with weight
   ``1 / height_scale^2`` towards the reference height plus ``clearance *
   sin(pi tau)`` (``tau`` the fraction of the phase), and where the linear
   closed loop's periodic orbit still passes below half that target the
   weight is raised (x3, up to ``clearance_iterations`` times) -- while the
   actuators can deliver it: a pass whose bounded orbit has the bounds cut off
   more of the LQR's excitations than the pass before (the *unmet demand*,
   ``Gains.info["unmet_demand"]``, grown by over 10% + 0.005 per knot) is
   dropped and the continuation stops (``info["clearance_stop"]``).  On the
   high-SCI gaits (shoulders only, the flexor at 1 through mid crutch stance,
   where the swinging foot passes the ground) the weight otherwise ran to
   3^10 for 1 mm more height and made the gains 4x and ``k_ff`` 40x larger
   (up to 44 excitations), which the bounds cut off; the low-SCI gaits keep
   every pass (unmet demand 0 and 0.002).
5. The periodic Riccati recursion for ``sum e'Qe - 2q'e + v'Rv`` runs backward
   over the cycle, wrapping at its end, until the gains of two successive
   sweeps agree to ``tol`` (a few sweeps: ``Gains.sweeps``); the affine part
   gives ``k_ff``.
   ``Q = diag(1 / state_scale^2)`` plus the clearance terms, ``R = diag(1 /
   control_scale^2)``.  ``S_k = R + B_k' P_{k+1} B_k`` is kept for the
   controller's bounds (:func:`box_qp`).

Gains depend only on the model, the reference, ``dt`` and the settings, not on
the simulation's integrator or timestep: :func:`compute_gains` caches them in
memory, and in ``cache_dir`` (``gains_<key>.npz``) if one is given -- a
results folder, never the package.
The gains are designed for one body (default: the reference's own); walking a
weakened body with them makes the weakness an unmodelled perturbation.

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
from . import plugins as _plugins
from .atomic import replacing
from .solution import Solution
from .state import NA, NQ, NU, NV, interp, slope

__all__ = ["Gains", "compute_gains", "clear_cache", "cache_gains", "jacobians",
           "linearize_step", "expm", "box_qp",
           "DEFAULT_STATE_SCALE", "DEFAULT_CONTROL_SCALE", "DEFAULT_HEIGHT_SCALE",
           "DEFAULT_CLEARANCE", "DEFAULT_COCONTRACTION", "NS", "NU"]

NS = NQ - 1 + NV + NA        # controlled state: qpos without root_x, qvel, act

# errors considered large (the LQR weights are 1/scale^2): root_z (m), trunk, hip,
# shoulder (rad), velocities of root_x, root_z (m/s), trunk, hip, shoulder (rad/s),
# the six activations
DEFAULT_STATE_SCALE = (0.02, 0.05, 0.05, 0.05,
                       0.2, 0.2, 0.5, 0.5, 0.5,
                       1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
DEFAULT_CONTROL_SCALE = 0.2       # excitation
DEFAULT_HEIGHT_SCALE = 0.005      # m, height error of a swinging contact considered large
DEFAULT_CLEARANCE = (0.01, 0.01)  # m, extra mid-swing clearance of (foot, crutch tip)
DEFAULT_COCONTRACTION = 0.05      # least excitation of the nominal (balanced by antagonists)
SWING_SITES = ("foot", "crutch_tip")
# the clearance continuation keeps a re-weighting pass only while the bounded
# linear loop's unmet demand (excitation per knot cut off by the bounds) grows by
# at most this factor plus this slack
UNMET_GROWTH, UNMET_SLACK = 1.1, 0.005
# the nominal's projection onto the model's physics: most Gauss-Newton steps, and the
# largest knot-to-knot defect (in units of state_scale) at which it stops
DEFAULT_PROJECTION_ITERATIONS = 8
PROJECTION_TOL = 1e-4

_CACHE: dict[str, "Gains"] = {}


def clear_cache() -> None:
    """Forget the gains cached in memory (the on-disk cache is kept)."""
    _CACHE.clear()


def cache_gains(gains: "Gains") -> None:
    """Keep ``gains`` in the in-memory cache under their key, unless gains are
    there already (an unpickled controller's: :func:`compute_gains` then finds
    them without recomputing)."""
    _CACHE.setdefault(gains.key, gains)


# ----------------------------------------------------------------------------- linearization

# Hand-written rather than scipy.linalg.expm (scipy is not a dependency).  Measured by
# benchmarks/bench_controller.py on the synthesis's own matrices (the low gait: 1255 of
# 22 x 22, 1-norm 20-162) against a long-double reference: largest error 1.6e-13 here,
# 4.3e-15 scipy's; with scipy's the gains move by 1.2e-11 (relative) and the closed-loop
# rho not in its 6th digit: both far below the round-off of the central-difference
# Jacobians they exponentiate (~1e-9 at 1e-7 steps).  Alone scipy's call is faster (32-35
# us against 53-88 us), but scipy brings its own OpenBLAS beside numpy's, whose threads
# compete with the main one: on 2 cores the cold synthesis took 4.0-5.6 s against 0.7-1.0 s
# (alike, ~1 s, only with OPENBLAS_NUM_THREADS=1).  Not worth a 143 MB (installed)
# dependency for this one call.
def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring with a (6, 6) Pade approximant
    (the scaled matrix has 1-norm <= 0.5, where the approximant's truncation
    error is below round-off)."""
    norm = float(np.abs(a).sum(axis=0).max())
    n_sq = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0 ** n_sq)
    q, c = 6, 1.0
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


def _write(d: mujoco.MjData, s: np.ndarray, u: np.ndarray) -> None:
    """Write the controlled state ``s`` (root_x at 0) and the excitations ``u``
    into ``d`` (the contact plugin sets the friction helpers' ctrl[NU:])."""
    d.qpos[0] = 0.0
    d.qpos[1:] = s[:NQ - 1]
    d.qvel[:] = s[NQ - 1:NQ - 1 + NV]
    d.act[:] = s[NQ - 1 + NV:]
    d.ctrl[:NU] = u


class _Dynamics:
    """ds/dt = f(s, u) of the controlled state through ``mj_forward`` (root_x
    held at 0), and the contact heights (m) of the last evaluation."""

    def __init__(self, m: mujoco.MjModel):
        self.m, self.d = m, mujoco.MjData(m)
        layout = _model.plugin_state_layout(m)
        self._heights = [layout[f"height_{site}"] for site in SWING_SITES]

    def set(self, s: np.ndarray, u: np.ndarray) -> None:
        _write(self.d, s, u)
        mujoco.mj_forward(self.m, self.d)

    def __call__(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        self.set(s, u)
        d = self.d
        return np.concatenate([d.qvel[1:], d.qacc, d.act_dot])

    def heights(self, s: np.ndarray) -> np.ndarray:
        """Heights of the foot and the crutch tip above the ground (m) at s."""
        self.set(s, np.zeros(NU))
        return self.d.plugin_state[self._heights].copy()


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
    (``r = f(s_ref, u) - ds_ref/dt``), integrated exactly with the matrix
    exponential of the augmented matrix ``[[J, Bc, r], [0, 0, 0]] h``.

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


def _height_jacobian(dyn: _Dynamics, s: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """d(heights of foot, tip)/ds (2, 15): only the positions enter."""
    C = np.zeros((len(SWING_SITES), NS))
    for i in range(NQ - 1):
        sp, sm = s.copy(), s.copy()
        sp[i] += eps
        sm[i] -= eps
        C[:, i] = (dyn.heights(sp) - dyn.heights(sm)) / (2.0 * eps)
    return C


def _swing_geometry(reference: Solution, t: np.ndarray, dyn: _Dynamics, s_ref: np.ndarray,
                    clearance: np.ndarray):
    """Swinging contacts at the knots: ``swing`` (n, 2) True where the foot /
    the crutch tip is off the ground in the reference's phase, their heights
    ``H`` (n, 2, m) and height Jacobians ``C`` (n, 2, 15) at the reference, and
    the target heights ``H_target`` (n, 2): the reference height (at least 0)
    plus ``clearance * sin(pi tau)``, tau the fraction of the phase done."""
    n = len(t)
    phase = reference.phase_of_time(t)
    bounds = reference.t[reference.phase_start_nodes]
    tau = (t - bounds[phase]) / (bounds[phase + 1] - bounds[phase])
    # phase_contacts are (tip_on, foot_on); SWING_SITES are (foot, crutch_tip)
    on = np.array([[c[1], c[0]] for c in reference.phase_contacts], dtype=bool)
    swing = ~on[phase]
    H = np.array([dyn.heights(s) for s in s_ref])
    C = np.zeros((n, len(SWING_SITES), NS))
    for k in np.flatnonzero(swing.any(axis=1)):
        C[k] = _height_jacobian(dyn, s_ref[k])
    H_target = np.maximum(H, 0.0) + clearance[None, :] * np.sin(np.pi * tau)[:, None]
    return swing, H, C, H_target


def _stage_costs(Q0: np.ndarray, swing, H, C, H_target, W):
    """Stage weights Q_k (n, 15, 15) and linear terms q_k (n, 15) of the cost
    ``e'Q0e + sum_j W_kj (H_kj + C_kj e - H_target_kj)^2`` (up to a constant:
    ``e'Q_k e - 2 q_k'e``)."""
    n = len(H)
    Qs = np.repeat(Q0[None], n, axis=0)
    q = np.zeros((n, NS))
    for k, j in zip(*np.nonzero(swing)):
        Qs[k] += W[k, j] * np.outer(C[k, j], C[k, j])
        q[k] += W[k, j] * (H_target[k, j] - H[k, j]) * C[k, j]
    return Qs, q


class _Stepper:
    """One control step of the model's own physics (``mj_step`` at its timestep
    and integrator, the excitations held) from a controlled state."""

    def __init__(self, m: mujoco.MjModel, dt: float):
        self.m, self.d = m, mujoco.MjData(m)
        self.steps = max(1, int(round(dt / m.opt.timestep)))

    def __call__(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The states (steps, 15) after each ``mj_step`` of the control step."""
        m, d = self.m, self.d
        mujoco.mj_resetData(m, d)
        _write(d, s, u)
        out = np.empty((self.steps, NS))
        for i in range(self.steps):
            mujoco.mj_step(m, d)
            out[i, :NQ - 1] = d.qpos[1:]
            out[i, NQ - 1:NQ - 1 + NV] = d.qvel
            out[i, NQ - 1 + NV:] = d.act
        return out


def _stepped(stepper: _Stepper, dyn: _Dynamics, s: np.ndarray, u: np.ndarray,
             substeps: int):
    """Step every knot: the knot-to-knot defects (n, 15) of the nominal under the
    model's physics, and the stepped states in the middle of each of the
    ``substeps`` linearization intervals (n, substeps, 15) with their rates of
    change ``f(s, u)`` (n, substeps, 15)."""
    n = len(s)
    defect = np.empty_like(s)
    s_sub = np.empty((n, substeps, NS))
    sdot_sub = np.empty((n, substeps, NS))
    frac = np.arange(stepper.steps + 1) / stepper.steps      # of the step, start included
    t_mid = (np.arange(substeps) + 0.5) / substeps
    nearest = [int(np.argmin(np.abs(frac - tm))) for tm in t_mid]   # stepped state per midpoint
    for k in range(n):
        path = stepper(s[k], u[k])
        defect[k] = path[-1] - s[(k + 1) % n]
        states = np.vstack([s[k], path])
        for j, i in enumerate(nearest):
            s_sub[k, j] = states[i]
            sdot_sub[k, j] = dyn(s_sub[k, j], u[k])
    return defect, s_sub, sdot_sub


def _line_search(stepper: _Stepper, dyn: _Dynamics, s: np.ndarray, u: np.ndarray,
                 E: np.ndarray, V: np.ndarray, substeps: int, scale: np.ndarray,
                 size: float):
    """Backtracking along the Gauss-Newton step (``E`` on the knot states, ``V``
    on the excitations, clipped to 0..1): the first of the step fractions 1,
    1/2, 1/4, 1/8 whose largest defect (in units of ``scale``) is below
    ``size``, else the smallest defect found.  Returns ``(defect size, s, u,
    _stepped(...))`` or None where every trial diverged."""
    best = None
    for alpha in (1.0, 0.5, 0.25, 0.125):
        trial_s, trial_u = s + alpha * E, np.clip(u + alpha * V, 0.0, 1.0)
        if not np.all(np.isfinite(trial_s)):
            continue
        trial = _stepped(stepper, dyn, trial_s, trial_u, substeps)
        trial_size = float(np.abs(trial[0] / scale).max())
        if not math.isfinite(trial_size):
            continue                 # the step diverged from this trial
        if best is None or trial_size < best[0]:
            best = (trial_size, trial_s, trial_u, trial)
        if trial_size < size:
            break
    return best


def _project_nominal(m: mujoco.MjModel, dyn: _Dynamics, s_target: np.ndarray,
                     u: np.ndarray, dt: float, substeps: int, Q0: np.ndarray,
                     R: np.ndarray, iterations: int, tol: float, scale: np.ndarray):
    """The periodic trajectory of the model's own physics nearest the reference.

    A collocation gait is a trajectory of the model only up to its per-interval
    error (at 100 nodes the foot strike is not resolved), and a controller
    linearized along it chases states the physics cannot visit.  This finds
    knot states ``s`` and held excitations ``u`` (in 0..1) whose control steps
    under ``mj_step`` join up over the cycle (defect below ``tol`` in units of
    ``scale``) while staying near ``s_target``: Gauss-Newton on the periodic
    tracking problem ``min sum (s - s_target)'Q0(s - s_target) + du'R du``
    (``du`` the step's excitation change), each step the affine periodic LQR
    of the linearization along the current nominal, walked to its bounded
    orbit, with a backtracking line search on the largest defect.  At most
    ``iterations`` steps (work capped in iterations: the same result on any
    machine); it stops early, keeping the best iterate (at worst the
    reference itself), where the linearized problem has no periodic LQR
    solution or every trial step diverges (``info["projection_stop"]``).

    Returns ``(s, u, defect, s_sub, sdot_sub, info)``: the nominal, its knot
    defects, the linearization points along its steps, and a record (steps
    taken, defect before and after, largest deviation from ``s_target``).
    """
    stepper = _Stepper(m, dt)
    n = len(s_target)
    h = dt / substeps
    s = s_target.copy()
    defect, s_sub, sdot_sub = _stepped(stepper, dyn, s, u, substeps)
    size = float(np.abs(defect / scale).max())
    first, steps = size, 0
    kept = (size, s, u, defect, s_sub, sdot_sub)
    Qs = np.repeat(Q0[None], n, axis=0)
    stop = "joined up" if size <= tol else "steps used up"
    while size > tol and steps < iterations:
        steps += 1
        A, B, _ = _linearize_cycle(m, dyn, s_sub, sdot_sub, u, h)
        q = (s_target - s) @ Q0
        try:
            K, k_ff, S, _ = _periodic_riccati(A, B, defect, Qs, q, R, 1e-6, 200)
        except RuntimeError:
            stop = "no periodic LQR along the iterate"
            break
        E, V, _ = _bounded_orbit(A, B, defect, K, k_ff, S, u, cycles=4)
        best = _line_search(stepper, dyn, s, u, E, V, substeps, scale, size)
        if best is None:
            stop = "every trial step diverged"
            break
        size, s, u, (defect, s_sub, sdot_sub) = best
        if size < kept[0]:
            kept = (size, s, u, defect, s_sub, sdot_sub)
        if size <= tol:
            stop = "joined up"
    size, s, u, defect, s_sub, sdot_sub = kept       # the iterate that joins up best
    info = {"projection_steps": steps, "projection_stop": stop,
            "projection_defect_before": first,
            "projection_defect": size,
            "projection_deviation": float(np.abs((s - s_target)[:, :NQ - 1] /
                                                 scale[:NQ - 1]).max()),
            "projection_root_z_mm": float(np.abs(s - s_target)[:, 0].max() * 1000.0),
            "projection_angle_deg": float(np.degrees(np.abs(s - s_target)[:, 1:NQ - 1]).max())}
    return s, u, defect, s_sub, sdot_sub, info


def _bounded_orbit(A, B, c, K, k_ff, S, u_ff, cycles: int = 3):
    """The steady orbit the LQR walks: errors (n, 15) and excitation changes
    (n, 6) on the last of ``cycles`` cycles of the linear closed loop from e = 0
    with the excitations kept in 0..1 as the controller keeps them
    (:func:`box_qp`), and the unmet demand on that cycle: the mean over the
    knots of ``sum |v* - v|``, what the bounds cut off the LQR's excitation
    change ``v*`` (0 when no bound binds)."""
    n = len(A)
    e = np.zeros(NS)
    E, V = np.zeros((n, NS)), np.zeros((n, NU))
    unmet = 0.0
    for _ in range(cycles):
        unmet = 0.0
        for k in range(n):
            E[k] = e
            want = k_ff[k] - K[k] @ e
            V[k] = box_qp(S[k], want, -u_ff[k], 1.0 - u_ff[k])
            unmet += float(np.abs(want - V[k]).sum())
            e = A[k] @ e + B[k] @ V[k] + c[k]
    return E, V, unmet / n


def _joint_torques_per_activation(dyn: _Dynamics, s: np.ndarray) -> np.ndarray:
    """(2, 6): hip and shoulder actuator moments (N m) per unit activation of each
    actuator at state s (the plugins' forces are linear in the activation)."""
    m, d = dyn.m, dyn.d
    dofs = [int(m.jnt_dofadr[m.joint(name).id]) for name in ("hip", "shoulder")]
    dyn.set(s, np.zeros(NU))
    base = d.qfrc_actuator[dofs].copy()
    out = np.empty((2, NU))
    for i in range(NU):
        si = s.copy()
        si[NQ - 1 + NV + i] += 1.0
        dyn.set(si, np.zeros(NU))
        out[:, i] = d.qfrc_actuator[dofs] - base
    return out


def _cocontraction(dyn: _Dynamics, s_ref: np.ndarray, u: np.ndarray,
                   floor: float) -> np.ndarray:
    """Excitation increments (n, 6) that raise every actuator to at least
    ``floor`` and balance the extra moment at each joint with its antagonists,
    so the net hip and shoulder moments at the reference state do not change.
    The LQR can then lower every actuator, not only raise it (the excitations
    of the optimized gait are 0 half of the time).  A joint without a working
    antagonist (no active hip force at high SCI) gets no co-contraction."""
    du = np.zeros_like(u)
    if floor <= 0:
        return du
    for k in range(len(u)):
        tq = _joint_torques_per_activation(dyn, s_ref[k])
        for j in range(2):
            acts = np.flatnonzero(np.abs(tq[j]) > 1e-9)
            if len(acts) < 2 or not ((tq[j, acts] > 0).any() and (tq[j, acts] < 0).any()):
                continue
            inc = np.maximum(0.0, floor - u[k, acts])
            r = float(tq[j, acts] @ inc)
            opp = acts[tq[j, acts] * r < 0]
            du[k, acts] = inc
            if len(opp):
                du[k, opp] += abs(r) / np.abs(tq[j, opp]).sum()
    return np.minimum(du, 1.0 - u)


def _periodic_activation(dyn: _Dynamics, s_ref: np.ndarray, u: np.ndarray, dt: float,
                         substeps: int = 10, cycles: int = 4) -> np.ndarray:
    """Activations (n, 6) at the knots on the periodic solution of the model's
    activation dynamics for the excitations ``u`` (n, 6), held per step."""
    a = s_ref[0, NQ - 1 + NV:].copy()
    out = np.empty_like(u)
    h = dt / substeps
    for _ in range(cycles):
        for k in range(len(u)):
            out[k] = a
            s = s_ref[k].copy()
            for _ in range(substeps):
                s[NQ - 1 + NV:] = a
                a = a + h * dyn(s, u[k])[NQ - 1 + NV:]
    return out


# Hand-written rather than scipy.optimize.lsq_linear(method="bvls") on the Cholesky factor
# of S, the same QP as a bounded least squares.  Measured by benchmarks/bench_controller.py
# on the 753 calls of a 3-cycle walk of the low gait: the same solutions (2e-16 apart;
# box_qp's equal to an exhaustive search over the active sets on 1354 calls of the
# synthesis and of push and step trials), but per call 36-70 us against 1.6 us here with
# the step inside the box (86% of the calls), 84-155 us against 54-89 us with a bound
# active: bvls would about double GaitController.act (50-120 us per control step), which
# runs once per environment step.
def box_qp(S: np.ndarray, v0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           iterations: int = 8) -> np.ndarray:
    """argmin (v - v0)' S (v - v0) subject to lo <= v <= hi (S positive
    definite, small): an active-set iteration started from the clipped v0."""
    v = np.minimum(np.maximum(v0, lo), hi)
    if (v == v0).all():
        return v     # v0 inside the box: the minimum, as the first iteration would find
    for _ in range(iterations):
        g = S @ (v - v0)
        fixed = ((v <= lo) & (g > 0)) | ((v >= hi) & (g < 0))
        free = ~fixed
        if not free.any():
            break
        rhs = -S[np.ix_(free, fixed)] @ (v[fixed] - v0[fixed])
        vn = v.copy()
        vn[free] = v0[free] + np.linalg.solve(S[np.ix_(free, free)], rhs)
        vn = np.minimum(np.maximum(vn, lo), hi)
        if np.array_equal(vn, v):
            break
        v = vn
    return v


# ----------------------------------------------------------------------------- gains

@dataclass
class Gains:
    """Periodic LQR gains over one reference cycle.

    ``t`` (n,) knot times in the cycle (s), ``period`` the cycle time (s),
    ``dt`` the control period (s), ``K`` (n, 6, 15) feedback gains, ``k_ff``
    (n, 6) feedforward corrections, ``S`` (n, 6, 6) the Hessians of the
    one-step cost in the excitations (for :func:`box_qp`), ``s_ref`` (n, 15)
    the nominal state at the knots (the reference's, with the activations of
    the co-contraction), ``u_ff`` (n, 6) the nominal excitations (the
    reference's in the middle of each control step, plus the co-contraction),
    ``defect`` (n, 15) the nominal's drift in the linear model
    over a step, ``swing_heights`` (n, 2) the heights (m) of the foot and
    the crutch tip on the linear closed loop's periodic orbit where they
    swing (NaN where they stand),
    ``closed_loop_rho`` / ``open_loop_rho`` the spectral radius of the linear
    one-cycle map with / without feedback (< 1: stable), ``sweeps`` the
    Riccati sweeps needed, ``compute_time`` (s), ``key`` the cache key.
    """

    t: np.ndarray
    period: float
    dt: float
    K: np.ndarray
    k_ff: np.ndarray
    S: np.ndarray
    s_ref: np.ndarray
    u_ff: np.ndarray
    defect: np.ndarray
    swing_heights: np.ndarray
    closed_loop_rho: float
    open_loop_rho: float
    sweeps: int
    compute_time: float
    key: str = ""
    info: dict = field(default_factory=dict)

    _ARRAYS = ("t", "K", "k_ff", "S", "s_ref", "u_ff", "defect", "swing_heights")
    _SCALARS = ("period", "dt", "closed_loop_rho", "open_loop_rho", "sweeps", "compute_time")

    def save(self, path: str | os.PathLike) -> Path:
        """Write the gains as an ``.npz`` (atomically: a temporary file, renamed)."""
        path = Path(path)
        meta = {k: getattr(self, k) for k in self._SCALARS}
        meta.update(key=self.key, info=self.info)
        with replacing(path) as tmp:
            np.savez(tmp, meta=np.array(json.dumps(meta)),
                     **{k: getattr(self, k) for k in self._ARRAYS})
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Gains":
        """Read gains written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in cls._ARRAYS}
        return cls(**arrays, **{k: meta[k] for k in cls._SCALARS}, key=meta["key"],
                   info=meta.get("info", {}))


def _periodic_riccati(A, B, c, Qs, q, R, tol: float, max_sweeps: int):
    """Backward sweeps of the affine LQR recursion over the cycle until the gains
    converge (largest change of K below ``tol`` times its largest entry).

    Stage cost ``e' Q_k e - 2 q_k' e + v' R v``, dynamics ``e_{k+1} = A_k e_k +
    B_k v_k + c_k``, value ``e' P e + 2 p' e``.
    Returns ``(K, k_ff, S, sweeps)`` with the optimal ``v_k = k_ff[k] - K[k] e_k``
    and ``S[k] = R + B_k' P_{k+1} B_k`` (the Hessian of the cost-to-go in v_k).
    """
    n = len(A)
    P, p = Qs[0].copy(), np.zeros(NS)
    K = np.zeros((n, NU, NS))
    k_ff = np.zeros((n, NU))
    S = np.zeros((n, NU, NU))
    K_prev = None
    for sweep in range(1, max_sweeps + 1):
        for k in range(n - 1, -1, -1):
            PB = P @ B[k]
            S[k] = R + B[k].T @ PB
            K[k] = np.linalg.solve(S[k], PB.T @ A[k])
            k_ff[k] = -np.linalg.solve(S[k], B[k].T @ (P @ c[k] + p))
            Acl = A[k] - B[k] @ K[k]
            p = -q[k] - K[k].T @ (R @ k_ff[k]) + Acl.T @ (P @ (B[k] @ k_ff[k] + c[k]) + p)
            P = Qs[k] + A[k].T @ P @ Acl
            P = 0.5 * (P + P.T)
        if K_prev is not None:
            if np.abs(K - K_prev).max() <= tol * max(np.abs(K).max(), 1e-12):
                return K, k_ff, S, sweep
        K_prev = K.copy()
    raise RuntimeError(f"the periodic Riccati recursion did not converge in {max_sweeps} "
                       f"cycles (is the gait stabilizable with these actuators?); "
                       f"try other weights (state_scale, control_scale)")


def _monodromy_rho(A, B, K) -> tuple[float, float]:
    """Spectral radii of the open- and closed-loop one-cycle maps."""
    Mo, Mc = np.eye(NS), np.eye(NS)
    for k in range(len(A)):
        Mo = A[k] @ Mo
        Mc = (A[k] - B[k] @ K[k]) @ Mc
        # keep the open-loop product finite (only its spectral radius is wanted)
        scale = np.abs(Mo).max()
        if scale > 1e100:
            Mo /= scale
    rho_open = float(np.abs(np.linalg.eigvals(Mo)).max()) if np.isfinite(Mo).all() else math.inf
    return rho_open, float(np.abs(np.linalg.eigvals(Mc)).max())


def _fingerprint(reference: Solution, m: mujoco.MjModel, settings: dict) -> str:
    """A hash of everything the gains depend on: the reference, the model's
    parameters, the settings, and the physics that steps them (MuJoCo's
    version and the plugins' C sources), so that a cache written by another
    version of either is not read back as if it were this one's."""
    h = hashlib.sha256()
    h.update(f"mujoco {mujoco.__version__} plugins {_plugins.source_hash()}".encode())
    for arr in (reference.t, reference.x, reference.u):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    h.update(json.dumps(reference.phase_contacts).encode())
    h.update(np.ascontiguousarray(reference.phase_start_nodes).tobytes())
    h.update(json.dumps(_model.model_parameters(m), sort_keys=True).encode())
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:20]


def _settings(reference: Solution, m: mujoco.MjModel, dt, state_scale, control_scale,
              height_scale, clearance, cocontraction, substeps, clearance_iterations,
              projection_iterations) -> dict:
    """:func:`compute_gains`' settings, checked and made JSON-able (they key the
    cache): scales and clearance broadcast to their sizes, and the model's
    physics where the nominal depends on it (``projection_iterations`` > 0)."""
    dt = float(dt)
    if not (math.isfinite(dt) and 0 < dt < reference.cycle_time / 4):
        raise ValueError(f"dt must be a control period > 0 s and well below the cycle "
                         f"time {reference.cycle_time:.3f} s, got {dt!r}")
    qs = np.broadcast_to(np.asarray(state_scale, dtype=float), (NS,)).copy()
    rs = np.broadcast_to(np.asarray(control_scale, dtype=float), (NU,)).copy()
    cl = np.broadcast_to(np.asarray(clearance, dtype=float), (2,)).copy()
    if not (np.all(qs > 0) and np.all(rs > 0) and height_scale > 0 and np.all(cl >= 0)):
        raise ValueError("state_scale, control_scale and height_scale must be > 0 and "
                         "clearance >= 0")
    settings = {"dt": dt, "state_scale": qs.tolist(), "control_scale": rs.tolist(),
                "height_scale": float(height_scale), "clearance": cl.tolist(),
                "cocontraction": float(cocontraction),
                "substeps": max(1, int(substeps)),
                "clearance_iterations": int(clearance_iterations),
                "projection_iterations": int(projection_iterations), "version": 7}
    if projection_iterations > 0:      # the nominal then depends on the model's physics
        settings["physics"] = {"timestep": float(m.opt.timestep),
                               "integrator": int(m.opt.integrator)}
    return settings


def _sampled_nominal(reference: Solution, dyn: _Dynamics, t: np.ndarray, dt: float,
                     substeps: int, cocontraction: float):
    """The nominal at the knots ``t`` and at ``substeps`` midpoints per control
    step: (s_ref (n, NS), u_ff (n, NU), s_sub and sdot_sub (n, substeps, NS)).
    The excitations are the reference's at mid-step; with ``cocontraction`` > 0
    raised to it (balanced by the antagonists), and the activations moved to
    the periodic ones that follow them."""
    T, n = float(reference.cycle_time), len(t)
    s_ref = interp(reference.t, reference.x, t)[:, 1:]
    u_ff = np.clip(interp(reference.t, reference.u, (t + 0.5 * dt) % T), 0.0, 1.0)
    h = dt / substeps
    t_sub = ((t[:, None] + (np.arange(substeps) + 0.5) * h) % T).ravel()
    s_sub = interp(reference.t, reference.x, t_sub)[:, 1:].reshape(n, substeps, NS)
    sdot_sub = slope(reference.t, reference.x, t_sub)[:, 1:].reshape(n, substeps, NS)
    if cocontraction > 0:
        u_ff = u_ff + _cocontraction(dyn, s_ref, u_ff, cocontraction)
        acts = slice(NQ - 1 + NV, NS)
        da = _periodic_activation(dyn, s_ref, u_ff, dt) - s_ref[:, acts]
        s_ref[:, acts] += da
        da_next = np.roll(da, -1, axis=0)
        frac = ((np.arange(substeps) + 0.5) / substeps)[None, :, None]
        s_sub[:, :, acts] += (1.0 - frac) * da[:, None, :] + frac * da_next[:, None, :]
        sdot_sub[:, :, acts] += ((da_next - da) / (T / n))[:, None, :]
    return s_ref, u_ff, s_sub, sdot_sub


def _linearize_cycle(m: mujoco.MjModel, dyn: _Dynamics, s_sub: np.ndarray,
                     sdot_sub: np.ndarray, u_ff: np.ndarray, h: float):
    """:func:`linearize_step` at every control step: A (n, NS, NS), B (n, NS, NU), c (n, NS)."""
    n = len(u_ff)
    A, B, c = np.empty((n, NS, NS)), np.empty((n, NS, NU)), np.empty((n, NS))
    for k in range(n):
        A[k], B[k], c[k] = linearize_step(m, s_sub[k], sdot_sub[k], u_ff[k], h, dyn)
    return A, B, c


def _clearance_design(A, B, c, Q0, R, u_ff, swing, H, C, H_target, weight: float,
                      clearance_iterations: int, tol: float, max_sweeps: int):
    """The periodic LQR, re-weighted for swing clearance (step 4 of the module
    docstring): the swing heights' weight starts at ``weight`` (1/m^2) and
    triples at the knots still short of half their target, for up to
    ``clearance_iterations`` passes; a pass that saturates the excitations more
    is dropped, and an orbit far from the reference keeps the plain design.
    Returns (K, k_ff, S, sweeps, heights, passes, stop, unmet_demand)."""
    W = np.where(swing, weight, 0.0)
    passes, stop = 1, "clearance reached"
    last, last_unmet = None, None          # the previous pass's design (set by pass 1)
    for it in range(1, clearance_iterations + 2):
        Qs, q = _stage_costs(Q0, swing, H, C, H_target, W)
        K, k_ff, S, sweeps = _periodic_riccati(A, B, c, Qs, q, R, tol, max_sweeps)
        E, _, unmet = _bounded_orbit(A, B, c, K, k_ff, S, u_ff)
        heights = H + np.einsum("kjs,ks->kj", C, E)
        short = swing & (heights < 0.5 * H_target)
        if it == 1:
            first, first_unmet = (K, k_ff, S, sweeps, heights), unmet
        if not np.all(np.abs(E[:, :NQ - 1]) < 0.5):
            # the bounded linear loop does not settle on an orbit near the
            # reference (the excitations saturate): weighing clearance more
            # would not help; keep the plain design
            return (*first, 1, "orbit far from the reference", first_unmet)
        if it > 1 and unmet > UNMET_GROWTH * last_unmet + UNMET_SLACK:
            # the re-weighting is bought with saturation: the bounds cut off more
            # of the LQR's excitations than before (the actuators that could lift
            # the contact are at their bounds there), and the design it gives is
            # more aggressive but not clearer; keep the previous pass
            return (*last, passes, "saturation grew", last_unmet)
        last, last_unmet, passes = (K, k_ff, S, sweeps, heights), unmet, it
        if not short.any() or it > clearance_iterations:
            if short.any():
                stop = "iterations used up"
            break
        W[short] *= 3.0      # penalty continuation: weigh the short knots more
    return (*last, passes, stop, last_unmet)


def compute_gains(reference: Solution, m: mujoco.MjModel | None = None, dt: float = 0.01,
                  state_scale=DEFAULT_STATE_SCALE, control_scale=DEFAULT_CONTROL_SCALE,
                  height_scale: float = DEFAULT_HEIGHT_SCALE, clearance=DEFAULT_CLEARANCE,
                  cocontraction: float = DEFAULT_COCONTRACTION,
                  substeps: int = 5, clearance_iterations: int = 10,
                  projection_iterations: int = DEFAULT_PROJECTION_ITERATIONS,
                  cache_dir: str | os.PathLike | None = None,
                  tol: float = 1e-6, max_sweeps: int = 100) -> Gains:
    """Periodic LQR gains for a reference gait (see the module docstring).

    Args:
        reference: the gait (one cycle).
        m: the model to linearize (default: the reference's own body at the
            MJCF's own step, ``load_model(reference.body, second_order=False)``,
            1 ms implicitfast, also where the environment steps with BDF2: the
            nominal's projection needs the physics as a map from one control
            step's state to the next, and BDF2, a two-step method, is not one;
            from a set state its first step is Euler's.  Measured, gains on
            the BDF2 model walk ``low`` 0.31 deg off a converged run over a
            closed-loop cycle at the BDF2 step, those on implicitfast 0.14).
        dt: the control period (s), the environment's ``env.dt``.
        state_scale: 15 errors considered large (m, rad, m/s, rad/s, 0..1).
        control_scale: excitation change considered large (a number or 6).
        height_scale: height error (m) of a swinging contact considered large.
        clearance: extra mid-swing clearance (m) of the foot and the crutch tip.
        cocontraction: the least excitation of every actuator in the nominal,
            balanced by its antagonists (0: the reference's own excitations).
        substeps: Jacobian evaluations per control step (along the reference).
        clearance_iterations: most re-weightings of the swing heights.
        projection_iterations: most Gauss-Newton steps that move the nominal
            onto a periodic trajectory of ``m``'s own physics (its timestep and
            integrator; step 2 of the module docstring); 0 linearizes along
            the reference itself.
        cache_dir: folder of an on-disk cache (``gains_<key>.npz``), or None.
        tol: convergence tolerance of the gains between Riccati sweeps.
        max_sweeps: most backward sweeps over the cycle.

    Returns:
        The :class:`Gains`; computed once per (model, reference, settings) in a
        process, and read from ``cache_dir`` if it holds them (the key covers
        MuJoCo's version and the plugins' C sources too: :func:`_fingerprint`).
    """
    if m is None:
        m = _model.load_model(reference.body, second_order=False)
    settings = _settings(reference, m, dt, state_scale, control_scale, height_scale,
                         clearance, cocontraction, substeps, clearance_iterations,
                         projection_iterations)
    dt, substeps = settings["dt"], settings["substeps"]
    qs, rs = np.array(settings["state_scale"]), np.array(settings["control_scale"])
    key = _fingerprint(reference, m, settings)
    if key in _CACHE:
        return _CACHE[key]
    path = Path(cache_dir) / f"gains_{key}.npz" if cache_dir is not None else None
    if path is not None and path.is_file():
        gains = Gains.load(path)
        _CACHE[key] = gains
        return gains

    t_start = time.perf_counter()
    T = float(reference.cycle_time)
    n = int(round(T / dt))
    t = np.arange(n) * (T / n)
    dyn = _Dynamics(m)
    s_ref, u_ff, s_sub, sdot_sub = _sampled_nominal(reference, dyn, t, dt, substeps,
                                                    float(cocontraction))
    Q0 = np.diag(1.0 / qs ** 2)
    R = np.diag(1.0 / rs ** 2)
    projection = {}
    if projection_iterations > 0:
        s_ref, u_ff, defect, s_sub, sdot_sub, projection = _project_nominal(
            m, dyn, s_ref, u_ff, dt, substeps, Q0, R, int(projection_iterations),
            PROJECTION_TOL, qs)
    A, B, c = _linearize_cycle(m, dyn, s_sub, sdot_sub, u_ff, dt / substeps)
    if projection_iterations > 0:
        c = defect        # along the stepped nominal f = ds/dt; what is left are its joins
    swing, H, C, H_target = _swing_geometry(reference, t, dyn, s_ref,
                                            np.array(settings["clearance"]))
    design = _clearance_design(A, B, c, Q0, R, u_ff, swing, H, C, H_target,
                               1.0 / height_scale ** 2, int(clearance_iterations), tol,
                               max_sweeps)
    K, k_ff, S, sweeps, heights, passes, stop, unmet = design
    rho_open, rho_closed = _monodromy_rho(A, B, K)
    orbit_heights = np.where(swing, heights, np.nan)
    gains = Gains(t=t, period=T, dt=dt, K=K, k_ff=k_ff, S=S, s_ref=s_ref, u_ff=u_ff,
                  defect=c, swing_heights=orbit_heights, closed_loop_rho=rho_closed,
                  open_loop_rho=rho_open, sweeps=sweeps,
                  compute_time=time.perf_counter() - t_start, key=key,
                  info=dict(settings, knots=n, clearance_passes=passes,
                            clearance_stop=stop, unmet_demand=float(unmet),
                            **projection,
                            min_swing_height=[float(np.nanmin(orbit_heights[:, j]))
                                              if swing[:, j].any() else None
                                              for j in range(len(SWING_SITES))]))
    _CACHE[key] = gains
    if path is not None:
        gains.save(path)
    return gains
