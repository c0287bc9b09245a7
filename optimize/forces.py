"""The crutch-gait force laws as CasADi expressions (docs/model.md sections 3-7).

Each function is the same equation as its C plugin in ``crutchenv/plugins/``
(``contact.c``, ``muscle.c``, ``shoulder.c``, ``joint_passive.c``,
``common.h``), written for CasADi SX (it also accepts plain floats and MX).
Parameters are passed in, read from the compiled MuJoCo model by
``crutchenv.model`` (``actuator_parameters``, ``contact_parameters``,
``joint_passive_parameters``); nothing physical is typed in here.

The graphs contain no Python branching on symbolic values: piecewise laws use
``casadi.if_else`` (with both branches kept finite) and ``fmax``/``fmin``, so
they are safe in collocation.  Smoothness is that of docs/model.md: the contact
law, the muscle force-velocity curve and the passive stops are C1 or better;
the only kinks are the ground profile's breakpoints and the clamp of the
excitation to [0, 1] (identity inside the bounds the optimizer enforces).

Units: SI and radians unless a name says ``_deg``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import casadi as ca

DEG = 180.0 / math.pi  # degrees per radian


# ----------------------------------------------------------------------------- helpers

def softplus(y, eps):
    """Smooth max(0, y): 0.5 (y + sqrt(y^2 + eps^2)); > 0 for eps > 0 (common.h)."""
    return 0.5 * (y + ca.sqrt(y * y + eps * eps))


def softclamp(x, lo, hi, eps):
    """Smooth clamp of x to [lo, hi] with smoothing width eps (units of x)."""
    return lo + softplus(x - lo, eps) - softplus(x - hi, eps)


def activation_rate(u, a, tact, tdeact, clamp: bool = True):
    """He et al. (1991) activation dynamics, 1/s.

    adot = (u - a) (u/Tact + (1 - u)/Tdeact) with the excitation u clamped to
    [0, 1] as in the C plugins (identity for 0 <= u <= 1).  Tact, Tdeact in s.
    ``clamp=False`` leaves u as it is: the same values on [0, 1], but smooth at
    its ends, which the optimizer needs (IPOPT evaluates u a hair outside its
    bounds, and the clamp's kink there made it creep for hundreds of iterations).
    """
    if clamp:
        u = ca.fmin(ca.fmax(u, 0), 1)
    return (u - a) * (u / tact + (1 - u) / tdeact)


# ----------------------------------------------------------------------------- muscles

def force_velocity(vce, vmax, arel, gmax):
    """Hill force-velocity factor F2 at normalized fibre velocity vce (Lceopt/s,
    lengthening +): (Vmax + v)/(Vmax - v/Arel) shortening, (gmax v + c3)/(v + c3)
    lengthening, c3 = Vmax Arel (gmax - 1)/(Arel + 1).  C1 at v = 0 (value 1)."""
    c3 = vmax * arel * (gmax - 1) / (arel + 1)
    v_short = ca.fmin(vce, 0)  # keeps the unused branch finite
    v_long = ca.fmax(vce, 0)
    f_short = (vmax + v_short) / (vmax - v_short / arel)
    f_long = (gmax * v_long + c3) / (v_long + c3)
    return ca.if_else(vce < 0, f_short, f_long)


def muscle_force(q, qd, a, p: Mapping):
    """Hill muscle force, N (tension +), of a rigid-tendon hip muscle (muscle.c).

    Args:
        q, qd: joint angle (rad, the raw qpos of the muscle's joint) and rate (rad/s).
        a: activation (0..1).
        p: ``actuator_parameters`` of the actuator: ``gear`` (moment arm d, m,
            > 0 flexes), fmax, lceopt, width, peeslack, seeslack, l0, vmax, arel,
            gmax, kpee, damping, strength.

    L_MT = L0 - d q, lce = (L_MT - SEEslack)/Lceopt, vce = -d qd/Lceopt,
    F = Fmax (strength a F1 F2 + kPEE max(0, lce - PEEslack)^2 + damping vce).
    The joint moment is d F.
    """
    d = float(p["gear"])
    lce = (p["l0"] - d * q - p["seeslack"]) / p["lceopt"]
    vce = -d * qd / p["lceopt"]
    f1 = ca.exp(-((lce - 1) / p["width"]) ** 2)
    f2 = force_velocity(vce, p["vmax"], p["arel"], p["gmax"])
    fpee = p["kpee"] * ca.fmax(lce - p["peeslack"], 0) ** 2
    return p["fmax"] * (p["strength"] * a * f1 * f2 + fpee + p["damping"] * vce)


# ----------------------------------------------------------------------------- shoulder

def shoulder_max_torque(q_deg, w_deg, p: Mapping):
    """Sign-safe maximal shoulder torque surface, N m (shoulder.c).

    ``q_deg`` (deg) and ``w_deg`` (deg/s) are held smoothly to the fit's box
    (``angle_range_deg``, +-``velocity_max_deg``, widths ``smooth_angle_deg``,
    ``smooth_velocity_deg``); the cubic polynomial ``coef`` (p00 p10 p01 p20 p11
    p02 p21 p12 p03) is then kept on the side of ``sign`` (+1 flexor >= 0, -1
    extensor <= 0) by a softplus of width ``smooth_torque``.
    """
    lo, hi = p["angle_range_deg"]
    wmax = p["velocity_max_deg"]
    q = softclamp(q_deg, lo, hi, p["smooth_angle_deg"])
    w = softclamp(w_deg, -wmax, wmax, p["smooth_velocity_deg"])
    c = p["coef"]
    t = (c[0] + c[1] * q + c[2] * w + c[3] * q * q + c[4] * q * w + c[5] * w * w
         + c[6] * q * q * w + c[7] * q * w * w + c[8] * w * w * w)
    s = float(p["sign"])
    return s * softplus(s * t, p["smooth_torque"])


def shoulder_force(q, qd, a, p: Mapping):
    """Shoulder actuator output, N m: strength a T(q, qd) with q in rad and qd in
    rad/s (the raw qpos/qvel of the joint; converted to degrees here).  The
    joint torque is gear times this (gear 1 in the MJCF)."""
    return p["strength"] * a * shoulder_max_torque(q * DEG, qd * DEG, p)


# ----------------------------------------------------------------------------- passive

def joint_passive_moment(q, qd, k1, b, k2, qmin_deg, qmax_deg):
    """Passive joint moment, N m (joint_passive.c, docs/model.md sec. 7):
    -K1 q - B qd + K2 max(0, qmin - q)^2 - K2 max(0, q - qmax)^2,
    q in rad (raw qpos), range in degrees."""
    qmin = qmin_deg / DEG
    qmax = qmax_deg / DEG
    below = ca.fmax(qmin - q, 0)
    above = ca.fmax(q - qmax, 0)
    return -k1 * q - b * qd + k2 * (below * below - above * above)


# ----------------------------------------------------------------------------- contact

def ground_profile(x, ground_x: Sequence[float], ground_z: Sequence[float]):
    """Ground height (m) and slope dz/dx at horizontal position x (m).

    Flat at ``ground_z[0]`` when ``ground_x`` is empty; otherwise piecewise
    linear through the breakpoints, constant beyond the ends, with the same
    segment choice at the breakpoints as contact.c (x <= x0 -> first height;
    else the first segment j with x < x_j; else the last height).
    """
    xs = [float(v) for v in ground_x]
    zs = [float(v) for v in ground_z]
    if not xs:
        if len(zs) != 1:
            raise ValueError("a flat ground needs exactly one ground_z value")
        return zs[0] + 0 * x, 0 * x
    if len(xs) != len(zs) or any(b <= a for a, b in zip(xs, xs[1:])):
        raise ValueError("ground_x must increase strictly and match ground_z in length")
    z = zs[-1] + 0 * x
    slope = 0 * x
    for j in range(len(xs) - 1, 0, -1):
        s = (zs[j] - zs[j - 1]) / (xs[j] - xs[j - 1])
        inside = x < xs[j]
        z = ca.if_else(inside, zs[j - 1] + s * (x - xs[j - 1]), z)
        slope = ca.if_else(inside, s, slope)
    first = x <= xs[0]
    return ca.if_else(first, zs[0], z), ca.if_else(first, 0, slope)


def contact_force(y, yd, vx, k, b, mu, v0, c):
    """Van den Bogert (2011) ground reaction at one point, N (contact.c).

    Args:
        y: height above the ground (m, negative = penetration); yd = vz - slope vx.
        vx: horizontal velocity of the point (m/s).
        k (N/m^3), b (s/m), mu, v0 (m/s), c: off-ground stiffness (N/m).

    Returns (Fx, Fy): Fy = (k d^3 - c y)(1 - b yd), d = 0.5(|y| - y), unclipped;
    Fx = -mu Fy tanh(vx/(2 v0)).  Forces on the body, forward and up positive.
    """
    depth = 0.5 * (ca.fabs(y) - y)
    fy = (k * depth ** 3 - c * y) * (1 - b * yd)
    fx = -mu * fy * ca.tanh(vx / (2 * v0))
    return fx, fy
