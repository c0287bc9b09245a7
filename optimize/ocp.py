"""The predictive optimal control problem of the swing-through gait (docs/model.md sec. 9).

One periodic gait cycle, starting at crutch strike, is transcribed by direct
collocation (trapezoidal, the reference method, or Hermite-Simpson) on a mesh
shared among the phases of :mod:`optimize.phases`, with free phase durations.

Decision variables (all scaled, see ``SCALES``): states x = [q, qd, a] and
excitations u at the nodes, accelerations qdd at the nodes (implicit dynamics:
``M(q) qdd + c(q, qd) = tau(x)`` is a constraint, docs/model.md sec. 9.1), the same
at interval midpoints for Hermite-Simpson, and the phase durations.

Constraints: collocation defects; the dynamics residual (force rows divided by
body weight, moment rows by 0.5 m x body weight); contact heights by phase
(divided by 0.01 m); crutch strike at node 0 (tip height 0, moving down or
still); periodicity of every state but root_x and of u; root_x(0) = 0; the mean
speed; bounds on states, u in [0, 1], durations in [0.02, 2] s; optionally
the cycle time at most ``Bounds.max_cycle_time``.

Cost: J = (1/tf) integral sum_i a_i^p dt (p = 2 effort, 3 fatigue) plus an
optional small control-rate term.  Both weights, the speed and the actuators'
strength factors are NLP parameters (:meth:`GaitProblem.parameters`), so one
built solver serves the feasibility stage (cost weight 0), the full cost and
continuation in speed or in hip strength above 0 without being rebuilt (a
strength of exactly 0, high SCI, is a constant: the absent muscles' active
force drops out of the NLP).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import mujoco
import numpy as np

from .phases import Phase, boundary_rule

# Variable scales (docs/model.md sec. 9.7): x_unscaled = scale * x_scaled.
SCALE_Q = np.array([1.0, 1.0, 0.5, 0.5, 0.5])
SCALE_QD = np.array([1.0, 1.0, 2.0, 4.0, 4.0])
SCALE_QDD = np.array([20.0, 20.0, 50.0, 100.0, 100.0])
SCALE_T = 0.3          # s
SCALE_HEIGHT = 0.01    # m
SCALE_X = np.concatenate([SCALE_Q, SCALE_QD, np.ones(6)])
METHODS = ("trapezoidal", "hermite-simpson")

_DEG = math.pi / 180


@dataclass
class Bounds:
    """Bounds on the physical variables (SI units, rad)."""
    q_lo: np.ndarray = field(default_factory=lambda: np.array(
        [-1.0, 0.5, -80 * _DEG, -40 * _DEG, -60 * _DEG]))
    q_hi: np.ndarray = field(default_factory=lambda: np.array(
        [20.0, 1.3, 45 * _DEG, 160 * _DEG, 120 * _DEG]))
    qd_max: np.ndarray = field(default_factory=lambda: np.array(
        [5.0, 3.0, 15.0, 20.0, 500 * _DEG]))
    qdd_max: float = 2000.0
    activation_margin: float = 0.0     # activations in [-margin, 1 + margin]
    # Control reserve: excitations and activations at most this (None: 1), so that
    # a feedback controller tracking the gait has authority left everywhere.
    activation_ceiling: float | None = None
    duration: tuple[float, float] = (0.02, 2.0)
    # Cadence: the cycle lasts at most this, s (None: no limit beyond the phases').
    # The effort optimum at low speed is a slow cycle whose long single supports
    # let a push grow; a shorter cycle costs effort and buys robustness (README,
    # "Perturbation battery").
    max_cycle_time: float | None = None
    # Longest mesh interval, s (None: no limit).  A phase of n intervals lasts at
    # most n * max_step: the stance contacts ring at a period of about 0.15 s,
    # which the trapezoidal rule resolves only on short intervals.  It binds on
    # coarse meshes, where the optimizer otherwise stretches a double support to
    # the 2 s bound and rests on its unresolved dynamics.
    max_step: float | None = 0.1


def stance_runs(rules: list[str]) -> list[list[int]]:
    """The stances of one contact point in a periodic cycle of node rules.

    `rules[k]` is "on", "off" or "eq" (a phase switch at height 0) for nodes
    0..N-1.  A stance is a maximal cyclic run of "on" nodes with the "eq" node
    before it (the strike) and after it (the lift-off); node indices past N-1
    continue into the next cycle (k >= N stands for node k - N one cycle on).
    A point that never leaves the ground has one run of all nodes, from node 0.
    """
    n = len(rules)
    if all(r != "off" for r in rules):
        return [list(range(n + 1))]
    runs = []
    for k in range(n):
        if rules[k] == "eq" and rules[(k + 1) % n] == "on":     # a strike
            run = [k]
            j = k + 1
            while rules[j % n] == "on":
                run.append(j)
                j += 1
            run.append(j)                                      # the lift-off node
            runs.append(run)
    return runs


class _Constraints:
    """The NLP's constraint rows as they are added: expressions, bounds and the
    row indices of each label (:attr:`GaitProblem.constraint_groups`)."""

    def __init__(self):
        self.g, self.lbg, self.ubg = [], [], []
        self.groups: dict[str, list[np.ndarray]] = {}
        self._rows = 0

    def add(self, expr, lo, hi, label: str) -> None:
        """Rows ``lo <= vec(expr) <= hi`` (bounds broadcast), filed under ``label``."""
        expr = ca.vec(expr)
        n = expr.shape[0]
        self.groups.setdefault(label, []).append(np.arange(self._rows, self._rows + n))
        self._rows += n
        self.g.append(expr)
        self.lbg.append(np.broadcast_to(lo, n).astype(float))
        self.ubg.append(np.broadcast_to(hi, n).astype(float))


class GaitProblem:
    """The transcribed NLP for one model, phase sequence, mesh and method.

    Build once, then solve it (:class:`optimize.solve.Optimizer`) any number
    of times with other guesses, speeds, cost weights and actuator strengths:
    those are initial values and NLP parameters, so the structure and IPOPT's
    symbolic work stay.

    Args:
        functions: an :class:`optimize.dynamics.ModelFunctions` of the model.
        phases: the phase sequence.
        intervals: mesh intervals per phase.
        method: "trapezoidal" or "hermite-simpson".
        p: cost exponent (2 effort, 3 fatigue).
        bounds: variable bounds (default :class:`Bounds`).
    """

    def __init__(self, functions, phases: tuple[Phase, ...], intervals: list[int],
                 method: str = "trapezoidal", p: int = 2, bounds: Bounds | None = None,
                 max_slip: float | None = None, max_slide: float | None = None,
                 min_clearance: float | None = None):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if len(intervals) != len(phases):
            raise ValueError("intervals: one count per phase")
        self.f = functions
        self.phases = phases
        self.intervals = list(intervals)
        self.method = method
        self.p = p
        self.bounds = bounds or Bounds()
        self.max_slip = max_slip
        self.max_slide = max_slide
        self.min_clearance = min_clearance
        self.N = sum(intervals)
        weight = float(np.sum(functions.model.body_mass)) * float(
            np.linalg.norm(functions.model.opt.gravity))
        self.body_weight = weight
        slide = [functions.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE
                 for j in range(functions.model.njnt)]
        self.residual_scale = np.array([weight if s else 0.5 * weight for s in slide])
        self._build()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        """Declare the variables and parameters, then the constraints and the cost."""
        hs = self.method == "hermite-simpson"
        w = self._declare_variables(hs)
        X, U, A, T = (self._unscaled("x"), self._unscaled("u"), self._unscaled("qdd"),
                      self._unscaled("durations"))
        speed, w_cost, w_rate = ca.SX.sym("speed"), ca.SX.sym("w_cost"), ca.SX.sym("w_rate")
        # strength factors as parameters; those that are 0 in the model (an absent
        # muscle) stay a constant 0, so that its active force drops out of the NLP
        # as before (its sparsity, and so IPOPT's path, are those of a constant model)
        strength = ca.SX.sym("strength", self.f.nu)
        self.absent = self.f.strength == 0.0
        self._strength = ca.vertcat(*[ca.SX(0.0) if z else strength[i]
                                      for i, z in enumerate(self.absent)])
        # step of each interval
        h = ca.horzcat(*[ca.repmat(T[k] / n, 1, n) for k, n in enumerate(self.intervals)])

        rows = _Constraints()
        Xm = self._add_dynamics(rows, X, U, A, h, hs)
        self._add_contacts(rows, X, Xm)
        tf = self._add_cycle(rows, X, U, T, speed)
        J, rate = self._cost_terms(X, U, Xm, h, tf)

        self.constraint_groups = rows.groups     # label -> list of row index arrays
        self.g = ca.vertcat(*rows.g)
        self.lbg, self.ubg = np.concatenate(rows.lbg), np.concatenate(rows.ubg)
        params = ca.vertcat(speed, w_cost, w_rate, strength)
        self.nlp = {"x": w, "p": params, "f": w_cost * J + w_rate * rate, "g": self.g}
        self.effort_function = ca.Function("effort", [w], [J])
        self.rate_function = ca.Function("rate", [w], [rate])
        self._w = w

    def _declare_variables(self, hs: bool) -> ca.SX:
        """The scaled decision variables (states, excitations, accelerations at
        the nodes; at the midpoints too for Hermite-Simpson; the phase
        durations), stacked into one vector."""
        N, P = self.N, len(self.phases)
        # (name, SX symbol of the scaled variable, per-row scale)
        self._syms: list[tuple[str, ca.SX, np.ndarray]] = []
        self._var("x", (16, N + 1), SCALE_X)
        self._var("u", (6, N + 1), np.ones(6))
        self._var("qdd", (5, N + 1), SCALE_QDD)
        if hs:
            self._var("x_mid", (16, N), SCALE_X)
            self._var("u_mid", (6, N), np.ones(6))
            self._var("qdd_mid", (5, N), SCALE_QDD)
        self._var("durations", (P, 1), np.full(P, SCALE_T))
        w = ca.vertcat(*[ca.vec(s) for _, s, _ in self._syms])
        self.nw = w.shape[0]
        return w

    def _add_dynamics(self, rows: _Constraints, X, U, A, h, hs: bool):
        """Collocation (trapezoidal, or Hermite-Simpson's midpoint and Simpson
        rows) and the implicit dynamics residual at every node (and midpoint).
        Returns the unscaled midpoint states (None for trapezoidal)."""
        N = self.N
        F = self._state_derivative(X, U, A, N + 1)
        sx = ca.DM(SCALE_X)
        H = ca.repmat(h, 16, 1)
        Xm = None
        if hs:
            Xm, Um, Am = self._unscaled("x_mid"), self._unscaled("u_mid"), self._unscaled("qdd_mid")
            Fm = self._state_derivative(Xm, Um, Am, N)
            mid = Xm - 0.5 * (X[:, :-1] + X[:, 1:]) - H / 8 * (F[:, :-1] - F[:, 1:])
            simpson = X[:, 1:] - X[:, :-1] - H / 6 * (F[:, :-1] + 4 * Fm + F[:, 1:])
            rows.add(mid / ca.repmat(sx, 1, N), 0, 0, "collocation")
            rows.add(simpson / ca.repmat(sx, 1, N), 0, 0, "collocation")
            rows.add(self._residual(Xm, Am, N), 0, 0, "dynamics")
        else:
            trap = X[:, 1:] - X[:, :-1] - H / 2 * (F[:, :-1] + F[:, 1:])
            rows.add(trap / ca.repmat(sx, 1, N), 0, 0, "collocation")
        rows.add(self._residual(X, A, N + 1), 0, 0, "dynamics")
        return Xm

    def _add_contacts(self, rows: _Constraints, X, Xm) -> None:
        """Contact heights by phase (at the midpoints too for Hermite-Simpson),
        the optional slip, slide and clearance bounds, and the crutch strike at
        node 0 (tip moving down or still)."""
        N = self.N
        heights = self.f.contact_heights.map(N + 1)(X[:5, :]) / SCALE_HEIGHT  # rows foot, tip
        for node, rules in self._node_rules().items():
            for row, point in ((0, "foot"), (1, "tip")):
                lo, hi = {"eq": (0, 0), "on": (-np.inf, 0), "off": (0, np.inf)}[rules[point]]
                rows.add(heights[row, node], lo, hi, f"{point} height")
        if self.max_slip is not None:
            self._add_no_slip(rows.add, X, self._node_rules())
        if self.max_slide is not None:
            self._add_no_slide(rows.add, X, self._node_rules())
        if self.min_clearance is not None:
            self._add_clearance(rows.add, heights)
        if Xm is not None:
            mid_heights = self.f.contact_heights.map(N)(Xm[:5, :]) / SCALE_HEIGHT
            for i, phase in enumerate(self._interval_phase()):
                for row, on in ((0, phase.foot_on), (1, phase.tip_on)):
                    rows.add(mid_heights[row, i], -np.inf if on else 0, 0 if on else np.inf,
                             "foot height" if row == 0 else "tip height")
        _, vel = self.f.contact_kinematics(X[:5, 0], X[5:10, 0])
        rows.add(vel[1, 1], -np.inf, 0, "crutch strike")

    def _add_cycle(self, rows: _Constraints, X, U, T, speed):
        """Periodicity (every state but root_x, and the excitations), the speed
        (root_x advances speed x cycle time) and the optional cycle-time bound.
        Returns the cycle time (s)."""
        N, sx = self.N, ca.DM(SCALE_X)
        rows.add((X[1:, N] - X[1:, 0]) / sx[1:], 0, 0, "periodicity")
        rows.add(U[:, N] - U[:, 0], 0, 0, "periodicity")
        tf = ca.sum1(T)
        rows.add(X[0, N] - X[0, 0] - speed * tf, 0, 0, "speed")
        if self.bounds.max_cycle_time is not None:
            rows.add(tf, -np.inf, self.bounds.max_cycle_time, "cycle time")
        return tf

    def _cost_terms(self, X, U, Xm, h, tf):
        """The effort J (the mean over the cycle of the summed activations to the
        power p, integrated as the collocation does) and the excitation-rate
        regularization (mean squared change between nodes)."""
        effort = ca.sum1(X[10:16, :] ** self.p)          # 1 x (N+1)
        if Xm is not None:
            effort_mid = ca.sum1(Xm[10:16, :] ** self.p)
            integral = ca.sum2(h / 6 * (effort[:, :-1] + 4 * effort_mid + effort[:, 1:]))
        else:
            integral = ca.sum2(h / 2 * (effort[:, :-1] + effort[:, 1:]))
        rate = ca.sumsqr(U[:, 1:] - U[:, :-1]) / self.N
        return integral / tf, rate

    def _add_no_slip(self, add, X, rules) -> None:
        """Stance means no sliding: where a contact is "on" (not switching), its
        horizontal speed is at most max_slip (m/s).  The smooth friction law needs
        some slip to make friction (|Fx| = 0.76 mu Fy at 2 v0); without this bound
        an unloaded point at height 0 could skate along the ground."""
        n = X.shape[1]
        _, vel = self.f.contact_kinematics.map(n)(X[:5, :], X[5:10, :])
        # vel is 2 x (2n): [vx, vz] blocks per node, rows foot, tip
        for node, rule in rules.items():
            for row, point in ((0, "foot"), (1, "tip")):
                if rule[point] == "on":
                    add(vel[row, 2 * node], -self.max_slip, self.max_slip, f"{point} slip")

    def _add_no_slide(self, add, X, rules) -> None:
        """Planted contacts: through each stance (from the node where a point
        strikes the ground to the node where it lifts off, across the cycle's end
        for the foot) the point stays within max_slide (m) of where it struck.
        Scaled by SCALE_HEIGHT like the heights."""
        N = self.N
        pos, _ = self.f.contact_kinematics.map(N + 1)(X[:5, :], X[5:10, :])
        stride = X[0, N] - X[0, 0]
        for row, point in ((0, "foot"), (1, "tip")):
            for run in stance_runs([rules[k][point] for k in range(N)]):
                anchor = pos[row, 2 * run[0]]
                for k in run[1:]:
                    # nodes past the cycle's end are the next cycle's: one stride on
                    x = pos[row, 2 * (k % N)] + (stride if k >= N else 0)
                    add((x - anchor) / SCALE_HEIGHT, -self.max_slide / SCALE_HEIGHT,
                        self.max_slide / SCALE_HEIGHT, f"{point} slide")

    def _add_clearance(self, add, heights) -> None:
        """Swing clearance: through each phase in which a contact point is off the
        ground, its height at the phase's interior nodes is at least
        ``min_clearance * 4 s (1 - s)`` (m), s = 0..1 the node's place in the
        phase: 0 at lift-off and strike, the full clearance mid-swing (the
        published problem only asks for height >= 0, and its optima scrape the
        ground mid-swing).  Scaled by SCALE_HEIGHT like the heights."""
        starts = self.phase_start_nodes()
        for k, phase in enumerate(self.phases):
            n0, n1 = int(starts[k]), int(starts[k + 1])
            for row, point, on in ((0, "foot", phase.foot_on), (1, "tip", phase.tip_on)):
                if on:
                    continue
                for node in range(n0 + 1, n1):
                    s = (node - n0) / (n1 - n0)
                    add(heights[row, node], self.min_clearance * 4 * s * (1 - s) / SCALE_HEIGHT,
                        np.inf, f"{point} clearance")

    def _var(self, name, shape, scale) -> None:
        """Declare a scaled decision variable block."""
        self._syms.append((name, ca.SX.sym(name, *shape), np.asarray(scale, float)))

    def _unscaled(self, name):
        for n, sym, scale in self._syms:
            if n == name:
                return ca.diag(ca.DM(scale)) @ sym
        raise KeyError(name)

    def _state_derivative(self, X, U, A, n):
        adot = self.f.act_dot_smooth.map(n)(X[10:16, :], U)
        return ca.vertcat(X[5:10, :], A, adot)

    def _residual(self, X, A, n):
        r = self.f.implicit_residual_with_strength.map(n)(X, A, self._strength)
        return r / ca.repmat(ca.DM(self.residual_scale), 1, n)

    def _interval_phase(self) -> list[Phase]:
        out = []
        for phase, n in zip(self.phases, self.intervals):
            out.extend([phase] * n)
        return out

    def phase_start_nodes(self) -> np.ndarray:
        """The first node of each phase, and N at the end: (P + 1,) node indices."""
        return np.concatenate([[0], np.cumsum(self.intervals)]).astype(int)

    def _node_rules(self) -> dict[int, dict[str, str]]:
        """Contact rule of each node 0..N-1 (node N is node 0 by periodicity)."""
        starts = self.phase_start_nodes()
        rules = {}
        P = len(self.phases)
        for k, phase in enumerate(self.phases):
            rules[int(starts[k])] = boundary_rule(self.phases[k - 1], phase)
            state = {"tip": "on" if phase.tip_on else "off",
                     "foot": "on" if phase.foot_on else "off"}
            for node in range(starts[k] + 1, starts[k + 1]):
                rules[int(node)] = state
        assert len(rules) == self.N and P > 0
        return rules

    # ------------------------------------------------------------------ packing
    def pack(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """Scaled decision vector from physical arrays.

        ``values[name]`` has the variable's shape (rows = components, columns =
        nodes, e.g. x is 16 x (N+1)); durations may be given as (P,).
        """
        parts = []
        for name, sym, scale in self._syms:
            v = np.asarray(values[name], float).reshape(sym.shape)
            parts.append((v / scale[:, None]).ravel(order="F"))
        return np.concatenate(parts)

    def unpack(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """Physical arrays (as :meth:`pack` takes them) from a scaled vector."""
        out, i = {}, 0
        w = np.asarray(w, float).ravel()
        for name, sym, scale in self._syms:
            n = sym.numel()
            out[name] = w[i:i + n].reshape(sym.shape, order="F") * scale[:, None]
            i += n
        out["durations"] = out["durations"].ravel()
        return out

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Scaled lower and upper bounds of the decision vector."""
        b = self.bounds
        # Activations are bounded to [0, 1] (no negative, pushing activation), with an
        # optional margin: the trapezoidal rule lets a fast deactivation undershoot 0 on
        # long intervals, and bounds at exactly 0 next to u = 0 can make IPOPT creep (a
        # margin of 0.005 avoided that, but changed which local optima the
        # continuation paths reach: see the README).
        x_lo = np.concatenate([b.q_lo, -b.qd_max, np.full(6, -b.activation_margin)])
        top = 1.0 if b.activation_ceiling is None else b.activation_ceiling
        x_hi = np.concatenate([b.q_hi, b.qd_max, np.full(6, top + b.activation_margin)])
        lo, hi = {}, {}
        N, P = self.N, len(self.phases)
        for name, cols, l, u in (("x", N + 1, x_lo, x_hi), ("x_mid", N, x_lo, x_hi),
                                 ("u", N + 1, np.zeros(6), np.full(6, top)),
                                 ("u_mid", N, np.zeros(6), np.full(6, top)),
                                 ("qdd", N + 1, np.full(5, -b.qdd_max), np.full(5, b.qdd_max)),
                                 ("qdd_mid", N, np.full(5, -b.qdd_max), np.full(5, b.qdd_max))):
            lo[name] = np.repeat(l[:, None], cols, axis=1)
            hi[name] = np.repeat(u[:, None], cols, axis=1)
        lo["x"][0, 0] = hi["x"][0, 0] = 0.0          # root_x(0) = 0
        lo["durations"] = np.full(P, b.duration[0])
        hi["durations"] = np.full(P, b.duration[1])
        if b.max_step is not None:
            hi["durations"] = np.minimum(hi["durations"], b.max_step * np.array(self.intervals))
        names = [n for n, _, _ in self._syms]
        return (self.pack({n: lo[n] for n in names}), self.pack({n: hi[n] for n in names}))

    def layout(self) -> dict:
        """What fixes the meaning of every entry of w and g (JSON-ready): a saved
        primal-dual point is reused as it is only on an equal layout."""
        return {"method": self.method, "phases": [p.name for p in self.phases],
                "intervals": list(self.intervals), "nw": int(self.nw),
                "groups": {k: int(sum(len(r) for r in v))
                           for k, v in self.constraint_groups.items()}}

    def parameters(self, speed: float, w_cost: float, w_rate: float,
                   strength) -> np.ndarray:
        """The NLP parameter vector ``p``: target speed (m/s), the weights of the
        effort and of the excitation-rate terms, and the actuators' strength
        factors (nu, 0..1; ``optimize.dynamics.actuator_strengths`` of the model
        being solved: a hip strength is a value, not structure; only which
        actuators are absent, strength 0, is fixed by the build)."""
        strength = np.asarray(strength, float).ravel()
        if strength.shape != (self.f.nu,):
            raise ValueError(f"strength: one factor per actuator ({self.f.nu}), "
                             f"got {strength.shape}")
        if not np.array_equal(strength == 0.0, self.absent):
            raise ValueError("strength: this problem was built with the actuators "
                             f"{np.flatnonzero(self.absent).tolist()} absent (strength 0); "
                             "a model with other absent actuators needs its own problem")
        return np.concatenate([[speed, w_cost, w_rate], strength])

    def violations(self, w: np.ndarray, params) -> dict[str, float]:
        """Max violation of the (scaled) constraints at w, by constraint group
        ("collocation", "dynamics", "foot height", "tip slip", "periodicity", ...)."""
        if not hasattr(self, "_g_function"):
            self._g_function = ca.Function("g", [self._w, self.nlp["p"]], [self.g])
        g = np.asarray(self._g_function(w, params)).ravel()
        viol = np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0)
        return {label: float(np.max(viol[np.concatenate(rows)]))
                for label, rows in self.constraint_groups.items()}

    def constraint_violation(self, w: np.ndarray, params) -> float:
        """Max violation of the (scaled) constraints at w."""
        return max(self.violations(w, params).values())
