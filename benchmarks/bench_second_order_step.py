"""Would a second-order step meet the closed-loop faithfulness bounds at 1 ms?
A prototype outside ``mj_step``, measured as ``bench_physics_step.py`` measures
the default step (one cycle under ``GaitController`` against 0.01 ms Euler).

Not the package's physics option (that is ``SECOND_ORDER_PHYSICS``, the
plugin built on what this found): each step here is Python around
``mj_forward`` with a finite-difference Jacobian (17 model evaluations per
step; `low`'s closed-loop cycle takes 0.80 s against the default step's
0.057 s, controller included), and it runs outside ``mj_step``, so
``mujoco.rollout`` and the viewer would not get it.  It answers one question
for the README ("Physics step", "Why the closed loop misses"): which kind of
integrator the bounds call for.

The state is ``y = (qpos, qvel, act)``, ``F(y) = (qvel, qacc, act_dot)`` from
``mj_forward`` (the ODE: the friction helpers' forces cancel there), ``J =
dF/dy`` by forward differences, ``h`` = 1 ms, one linear solve per step:

- ``bdf2``: linearly implicit BDF2, ``(I - 2/3 h J) dy = (y_n - y_{n-1}) / 3
  + 2/3 h F(y_n)`` (its first step linearly implicit Euler);
- ``trapezoid``: ``(I - h/2 J) dy = h F(y_n)`` (second order, not L-stable);
- ``euler``: ``(I - h J) dy = h F(y_n)`` (first order, fully implicit);
- ``bdf2`` given part of the Jacobian (:func:`jacobian`): its velocity
  columns only; the passive forces' (contact and joints) alone; without the
  actuators' position and velocity derivatives; without the activations'
  coupling into the accelerations;
- ``bdf2, 3 Newton iterations``: the BDF2 equation solved by iterating with
  the step's Jacobian (after its linearly implicit first step);
- ``bdf2 in MuJoCo's form``: BDF2 on the velocities alone (their Jacobian),
  then ``q += h v`` and Euler activations, as MuJoCo's implicit steps update
  them (started half a step back, as the environment starts those);
- ``bdf2, analytic J, 5x5 solve``: BDF2 as the ``crutchgait.bdf2`` plugin
  takes it in C (``SECOND_ORDER_PHYSICS``), the derivatives analytic from the
  CasADi model (:class:`ResidualDerivatives`), two small solves
  (:func:`reduced_increment`), the friction at the step's end solved
  (:func:`friction_increment`) and the Euler step of the activations where the
  excitations change;
- ``blend 0.5`` / ``blend 0.7, analytic J``: the same with the two-step blend
  of BDF2 and the trapezoid (:func:`reduced_increment`, ``blend``), whose
  error constant is smaller (1/3 - gamma/4) and whose parasitic root damps
  less (``-gamma / (2 - gamma)``): not in the plugin; what a smaller error
  constant buys at 1 ms.

Both runs of each gait use the same controller; positions compared at the
100 Hz control steps (mm: root_x, root_z; deg: trunk, hip, shoulder), the
normal ground force there in % of the converged run's peak force.  104 s
for every shipped gait on the 2-core machine.

    python benchmarks/bench_second_order_step.py [--gaits low high ...]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from bench_physics_step import _FrictionLog, closed_loop, closed_loop_errors
from crutchenv import references
from crutchenv.bdf2 import derivatives_function
from crutchenv.controller import GaitController
from crutchenv.env import CrutchGaitEnv
from crutchenv.gains import NA
from crutchenv.model import contact_parameters, plugin_state_layout
from crutchenv.solution import Solution

STEP = 1e-3
# scheme -> (method, the part of the Jacobian it is given)
SCHEMES = {
    "bdf2": ("bdf2", "all"),
    "trapezoid": ("trapezoid", "all"),
    "euler": ("euler", "all"),
    "bdf2, velocity J only": ("bdf2", "velocity"),
    "bdf2, passive-force J": ("bdf2", "passive"),
    "bdf2, no actuator q/v J": ("bdf2", "no actuator"),
    "bdf2, no activation coupling": ("bdf2", "no activation coupling"),
    "bdf2, 3 Newton iterations": ("bdf2 newton", "all"),
    "bdf2 in MuJoCo's form": ("bdf2 mujoco", "all"),
    "bdf2, analytic J, 5x5 solve": ("bdf2 reduced", "analytic"),
    "blend 0.5, analytic J": ("bdf2 reduced", "analytic", 0.5),
    "blend 0.7 (plugin's step)": ("bdf2 reduced", "analytic", 0.7),
}
NEWTON_ITERATIONS = 3   # with the step's Jacobian; 2 diverge at the stiff friction


def derivative(m, d, y: np.ndarray) -> np.ndarray:
    """F(y) = (qvel, qacc, act_dot) at the state ``y`` (the held ``ctrl``)."""
    nq, nv = m.nq, m.nv
    d.qpos[:], d.qvel[:], d.act[:] = y[:nq], y[nq:nq + nv], y[nq + nv:]
    mujoco.mj_forward(m, d)
    return np.concatenate([d.qvel, d.qacc, d.act_dot])


def jacobian(m, d, y: np.ndarray, part: str = "all") -> tuple[np.ndarray, np.ndarray]:
    """``(F(y), dF/dy)``, the Jacobian by forward differences (relative step
    1e-7, one model evaluation per column), or a part of it:

    - ``velocity``: the velocity columns only;
    - ``passive``: the accelerations' rows from the passive forces alone
      (contact and joints: ``M^-1 d qfrc_passive / d(q, v)``), no actuator
      and no activation terms; the kinematic and activation rows exact;
    - ``no actuator``: the accelerations' position and velocity columns from
      the passive forces alone (the activations' columns kept);
    - ``no activation coupling``: the accelerations' activation columns zeroed.
    """
    nq, nv = m.nq, m.nv
    n, a = len(y), slice(nq, nq + nv)
    f0 = derivative(m, d, y)
    p0 = d.qfrc_passive.copy()
    J, dp = np.empty((n, n)), np.empty((nv, n))
    for i in range(n):
        e = 1e-7 * max(1.0, abs(y[i]))
        yp = y.copy()
        yp[i] += e
        J[:, i] = (derivative(m, d, yp) - f0) / e
        dp[:, i] = (d.qfrc_passive - p0) / e
    if part in ("passive", "no actuator"):
        derivative(m, d, y)                   # back at y, for its mass matrix
        passive = _solve_mass(m, d, dp)
    if part == "velocity":
        J[:, :nq] = 0.0
        J[:, nq + nv:] = 0.0
    elif part == "passive":
        J[a, :nq + nv] = passive[:, :nq + nv]
        J[a, nq + nv:] = 0.0
    elif part == "no actuator":
        J[a, :nq + nv] = passive[:, :nq + nv]
    elif part == "no activation coupling":
        J[a, nq + nv:] = 0.0
    return f0, J


def _solve_mass(m, d, forces: np.ndarray) -> np.ndarray:
    """``M^-1 forces`` (columns) with the mass matrix factorized at ``d``."""
    out = np.empty((forces.shape[1], forces.shape[0]))
    mujoco.mj_solveM(m, d, out, np.ascontiguousarray(forces.T))
    return out.T


def increment(method: str, y, previous, f0, J, nq: int, nv: int, evaluate=None) -> np.ndarray:
    """The step's ``dy`` for ``method`` (``previous``: the last step's start;
    ``evaluate``: ``F`` at another state, for the Newton iterations)."""
    h, n = STEP, len(y)
    if method == "bdf2 newton" and previous is not None:
        A = np.eye(n) - 2 * h / 3 * J
        z = y.copy()
        for _ in range(NEWTON_ITERATIONS):
            z -= np.linalg.solve(A, z - 4 / 3 * y + previous / 3 - 2 * h / 3 * evaluate(z))
        return z - y
    if method == "bdf2 mujoco":
        v = slice(nq, nq + nv)
        A = np.eye(nv) - (h if previous is None else 2 * h / 3) * J[v, v]
        rhs = h * f0[v] if previous is None else (y[v] - previous[v]) / 3 + 2 * h / 3 * f0[v]
        dv = np.linalg.solve(A, rhs)
        return np.concatenate([h * (y[v] + dv), dv, h * f0[nq + nv:]])
    if method == "trapezoid":
        return np.linalg.solve(np.eye(n) - 0.5 * h * J, h * f0)
    if method == "euler" or previous is None:
        return np.linalg.solve(np.eye(n) - h * J, h * f0)
    return np.linalg.solve(np.eye(n) - 2 * h / 3 * J, (y - previous) / 3 + 2 * h / 3 * f0)


class ResidualDerivatives:
    """The derivatives the BDF2 step needs, analytic from the CasADi model
    (``crutchenv.bdf2.derivatives_function``, the ones the plugin step
    compiles): ``R_y = d(M qdd + c - tau)/dy`` at a fixed ``qdd`` (nv x n)
    and ``D = d act_dot / d act`` (na x na, diagonal; the function gives its
    diagonal)."""

    def __init__(self, model: mujoco.MjModel):
        self.function = derivatives_function(model)

    def __call__(self, y, qacc, u) -> tuple[np.ndarray, np.ndarray]:
        R, D = self.function(y, qacc, u)
        return np.array(R), np.diag(np.array(D).ravel())


def reduced_increment(y, previous, f0, R, M, D, nq: int, nv: int, h: float = STEP,
                      ratio: float = 1.0, kink: bool = False, force=None,
                      blend: float = 0.0) -> np.ndarray:
    """The linearly implicit BDF2 (first step: Euler) ``dy`` of :func:`increment`,
    solved in two small systems instead of one of size n: with ``qacc =
    M^-1 (tau - c)``, its Jacobian is ``-M^-1 R_y``, and ``dq = r_q + g dv``
    leaves ``(I - g D) da = r_a`` and ``(M + g R_v + g^2 R_q) dv = M r_v -
    g R_q r_q - g R_a da`` (needs ``nq == nv``, hinge and slide joints).
    Variable steps: ``h`` this step's length, ``ratio`` = h / the last step's
    (w), ``g = h (1 + w) / (1 + 2 w)``, ``r = w^2 / (1 + 2 w) (y - previous) +
    g F`` (w = 1: ``g = 2/3 h``, :func:`increment`'s ``r``).  ``kink``: the
    excitations changed since the last step (``act_dot`` jumps): the
    activations' rows take the Euler step.  ``force``: a generalized force
    (nv) added at the step's end (``g force`` on the velocities' right-hand
    side).  The plugin's step (``crutchenv/plugins/bdf2.c``) in NumPy.

    ``blend`` (gamma, at equal steps; BDF2 where the step changes, as the
    plugin): the two-step method ``(1 - gamma)``
    BDF2 ``+ gamma`` trapezoid, second order with the error constant ``1/3 -
    gamma/4`` (BDF2 1/3, the trapezoid 1/12) and its parasitic root at
    infinity ``-gamma / (2 - gamma)`` (BDF2 0); linearly implicit it is ``(I -
    g J) dy = a0/a2 (y - previous) + h/a2 F`` with ``a2 = 3/2 - gamma/2``, ``a0
    = (1 - gamma)/2``, ``g = h (1 - gamma/2) / a2``."""
    w = ratio
    if blend and previous is not None and ratio == 1.0:     # else BDF2, as the plugin
        a2 = 1.5 - blend / 2
        g = h * (1 - blend / 2) / a2
        r = (1 - blend) / 2 / a2 * (y - previous) + h / a2 * f0
    else:
        g = h if previous is None else h * (1 + w) / (1 + 2 * w)
        r = h * f0 if previous is None else w * w / (1 + 2 * w) * (y - previous) + g * f0
    q, v, a = slice(0, nq), slice(nq, nq + nv), slice(nq + nv, len(y))
    ga = h if kink else g
    if kink:
        r[a] = h * f0[a]
    da = np.linalg.solve(np.eye(len(r[a])) - ga * D, r[a])
    Rq, Rv, Ra = R[:, q], R[:, v], R[:, a]
    rhs = M @ r[v] - g * Rq @ r[q] - g * Ra @ da
    if force is not None:
        rhs = rhs + g * force
    dv = np.linalg.solve(M + g * Rv + g * g * Rq, rhs)
    return np.concatenate([r[q] + g * dv, dv, da])


FORCE_TOL = 1e-3          # x mu Fy, as BDF2_FORCE_TOL in crutchenv/plugins/bdf2.c


def friction_increment(m, d, y, previous, f0, R, M, D, h: float = STEP,
                    ratio: float = 1.0, kink: bool = False, blend: float = 0.0) -> np.ndarray:
    """:func:`reduced_increment` with the contact friction at the step's end
    solved as the plugin does (``crutchenv/plugins/bdf2.c``): a force ``c_s``
    along x at each loaded site, added to the tangent step, such that the
    site's friction at the step's end (the tangent step's linear friction plus
    ``c_s``) is the law's ``-mu Fy tanh(vx / 2 v0)`` at its end velocity and
    the tangent step's normal force at its end, both linear in the step (start
    Jacobians; ``Fy + dFy/dy Jy dq + dFy/dyd Jy dv``, the contact plugin's
    slopes; at least 0).  Sites whose residual
    is below 0.1% of ``mu Fy`` at ``c = 0`` keep ``c = 0``.  Solved here by
    Newton's method on all corrections together, each step re-solving the
    reduced system and a finite-difference Jacobian (the plugin: Newton per
    site on response vectors, sweeping the sites).  ``d``: the model's data at
    ``y`` (after :func:`derivative`), whose kinematics and contact forces are
    the start's."""
    nq, nv = m.nq, m.nv
    params = contact_parameters(m)
    layout = plugin_state_layout(m)
    sites = params["sites"]
    mu = np.broadcast_to(params["friction"], len(sites))
    w0 = 2 * np.broadcast_to(params["v0"], len(sites))
    jac = np.zeros((3, nv))
    Jx, Jy, fy, sl = [], [], [], []
    for name in sites:
        mujoco.mj_jacSite(m, d, jac, None, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name))
        slopes = np.array(d.plugin_state[layout[f"normal_slopes_{name}"]])
        Jx.append(jac[0].copy())
        Jy.append(jac[2] - slopes[2] * jac[0])
        fy.append(float(d.plugin_state[layout[f"grf_{name}"]][1]))
        sl.append(slopes)
    va = np.array([j @ y[nq:nq + nv] for j in Jx])

    def step(c):
        force = sum(cs * j for cs, j in zip(c, Jx))
        return reduced_increment(y, previous, f0, R, M, D, nq, nv, h, ratio, kink, force,
                                 blend)

    dy0 = step(np.zeros(len(sites)))        # the tangent step: its normal force at the end
    fyb = np.array([fy[s] + sl[s][0] * (Jy[s] @ dy0[:nq]) + sl[s][1] * (Jy[s] @ dy0[nq:nq + nv])
                    for s in range(len(sites))])

    def residual(c):
        dy = step(c)
        dv = dy[nq:nq + nv]
        out = np.zeros(len(sites))
        for s in range(len(sites)):
            th = np.tanh(va[s] / w0[s])
            vb = va[s] + Jx[s] @ dv
            linear = (-mu[s] * fy[s] * th - mu[s] * fy[s] * (1 - th * th) / w0[s] * (vb - va[s])
                      - mu[s] * th * (fyb[s] - fy[s]))
            out[s] = c[s] - (-mu[s] * max(fyb[s], 0.0) * np.tanh(vb / w0[s]) - linear)
        return out, dy

    c = np.zeros(len(sites))
    r0, _ = residual(c)
    load = np.maximum(np.array(fy), fyb)
    act = np.flatnonzero((load > 0) & (np.abs(r0) > FORCE_TOL * mu * np.maximum(load, 0)))
    if not len(act):
        return dy0
    for _ in range(100):
        r, _ = residual(c)
        if np.abs(r[act]).max() < 1e-11 * (1 + mu[act] * load[act]).max():
            break
        Jn = np.zeros((len(act), len(act)))
        for k, s in enumerate(act):
            e = 1e-6 * (1 + mu[s] * load[s])
            cp = c.copy()
            cp[s] += e
            Jn[:, k] = (residual(cp)[0][act] - r[act]) / e
        step_c, t = np.linalg.solve(Jn, r[act]), 1.0
        while t > 1e-8:                    # backtracking: |r| must fall
            trial = c.copy()
            trial[act] -= t * step_c
            if np.abs(residual(trial)[0][act]).max() < np.abs(r[act]).max():
                break
            t /= 2
        c = trial
    return step(c)


def _mass_matrix(m, d) -> np.ndarray:
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


class PrototypeStep(CrutchGaitEnv):
    """The environment, stepped by :func:`increment` instead of ``mj_step``
    (no pushes: unperturbed runs only)."""

    scheme = "bdf2"

    def reset(self, *args, **kwargs):
        self._previous = None          # a multistep scheme starts afresh
        self._last_u = None
        return super().reset(*args, **kwargs)

    def _step_mujoco_simulation(self, ctrl, n_frames: int) -> None:
        m, d = self.model, self.data
        d.ctrl[:NA] = ctrl
        method, part, *blend = SCHEMES[self.scheme]
        if part == "analytic" and not hasattr(self, "_derivatives"):
            self._derivatives = ResidualDerivatives(m)
        for _ in range(n_frames):
            y = np.concatenate([d.qpos, d.qvel, d.act])
            if part == "analytic":
                f0 = derivative(m, d, y)
                R, D = self._derivatives(y, d.qacc, d.ctrl[:NA])
                kink = self._previous is not None and not np.array_equal(
                    self._last_u, d.ctrl[:NA])
                dy = friction_increment(m, d, y, self._previous, f0, R, _mass_matrix(m, d), D,
                                     kink=kink, blend=blend[0] if blend else 0.0)
                self._last_u = d.ctrl[:NA].copy()
            else:
                f0, J = jacobian(m, d, y, part)
                dy = increment(method, y, self._previous, f0, J, m.nq, m.nv,
                               lambda z: derivative(m, d, z))
            self._previous = y
            y = y + dy
            d.qpos[:], d.qvel[:], d.act[:] = y[:m.nq], y[m.nq:m.nq + m.nv], y[m.nq + m.nv:]
            d.time += STEP
        self._substep += n_frames
        mujoco.mj_forward(m, d)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaits", nargs="*", default=list(references.NAMES),
                        help="shipped gaits (default: every one)")
    args = parser.parse_args()
    print("# closed loop, one cycle at 1 ms against 0.01 ms Euler: mm / deg / normal force %")
    print(f"{'gait':<10} {'scheme':<28} {'mm':>7} {'deg':>6} {'Fy %':>6}")
    for gait in args.gaits:
        t0 = time.perf_counter()
        sol = Solution.load(references.reference_path(gait))
        ctrl = GaitController(sol, dt=0.01)
        ref = closed_loop(sol, ctrl, {"timestep": 1e-5, "integrator": "Euler"}, _FrictionLog)
        runs = [("implicitfast (the default)", CrutchGaitEnv, "implicitfast")]
        for scheme in SCHEMES:      # RK4: the environment's reset leaves the start as it is
            start = "implicitfast" if scheme == "bdf2 in MuJoCo's form" else "RK4"
            runs.append((scheme, type("Step", (PrototypeStep,), {"scheme": scheme}), start))
        for label, env_class, integrator in runs:
            run = closed_loop(sol, ctrl, {"timestep": STEP, "integrator": integrator},
                              env_class)
            mm, deg, _, fy, fell = closed_loop_errors(run, ref, STEP)
            print(f"{gait:<10} {label:<28} {mm:>7.2f} {deg:>6.2f} {fy:>6.1f}"
                  f"{' (falls)' if fell else ''}", flush=True)
        print(f"# {gait}: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
