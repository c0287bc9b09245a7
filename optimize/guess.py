"""Initial guesses for the gait optimization.

The default guess (docs/model.md sec. 9.8) passes through seven key poses of one
cycle, given as *absolute* segment angles (rad from the vertical, counter-
clockwise positive: + leans the trunk backward, swings legs/arms forward):

====  ===============================  =====  ======  ======  ==================
pose  event                            trunk  legs    arms    contacts
====  ===============================  =====  ======  ======  ==================
1     crutch strike (t = 0)            -14    -20     reach   foot, tip on ground
2     foot lift-off                    -23    closes the chain  foot, tip
3     mid crutch stance                -34    0       0       tip
4     foot strike                      -14    +20     reach   foot, tip
5     crutch lift-off                  -9     closes the chain  foot, tip
6     mid foot stance                  -3     0       0       foot
7     next crutch strike               pose 1 shifted by one stride
====  ===============================  =====  ======  ======  ==================

(degrees).  The crutch tip stays at one spot through phases 1-3 and the foot
at one spot through phases 4 and 1, so the double-support poses close the
foot-legs-trunk-arms-tip chain.  The poses are interpolated linearly in time
(phase shares 0.08/0.34/0.08/0.50 of the cycle), velocities and accelerations
come from periodic finite differences, and all activations and excitations
are 0.1.  The stride follows from the poses and the cycle time from the speed.
Segment lengths are read from the compiled model (sites foot and crutch_tip,
the arms body's offset), so a scaled body or another crutch length gets a
matching guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .phases import Phase

PENETRATION = 0.005  # m, contact depth of a supporting point in the guess
ACTIVATION = 0.1

_DEG = math.pi / 180


def segment_lengths(model: mujoco.MjModel) -> tuple[float, float, float]:
    """(legs hip-to-sole, trunk hip-to-shoulder, arms shoulder-to-tip), m."""
    foot = model.site_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "foot")]
    tip = model.site_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "crutch_tip")]
    arms = model.body_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "arms")]
    return float(np.linalg.norm(foot)), float(np.linalg.norm(arms)), float(np.linalg.norm(tip))


def _down(angle: float) -> np.ndarray:
    """Unit vector of a segment hanging from its joint at an absolute angle."""
    return np.array([math.sin(angle), -math.cos(angle)])


def _up(angle: float) -> np.ndarray:
    """Unit vector of the trunk (hip to shoulder) at an absolute angle."""
    return np.array([-math.sin(angle), math.cos(angle)])


def _close_chain(foot, tip, trunk, lengths, start=(-0.3, 0.3)):
    """Legs and arms angles that join a fixed foot and tip with the trunk at `trunk`."""
    leg, trk, arm = lengths
    target = np.asarray(tip) - np.asarray(foot) - trk * _up(trunk)
    angles = np.array(start, dtype=float)  # legs, arms
    for _ in range(50):
        legs, arms = angles
        r = -leg * _down(legs) + arm * _down(arms) - target
        jac = np.column_stack([-leg * np.array([math.cos(legs), math.sin(legs)]),
                               arm * np.array([math.cos(arms), math.sin(arms)])])
        step = np.linalg.solve(jac, r)
        angles -= step
        if np.max(np.abs(step)) < 1e-12:
            break
    return angles


def key_poses(model: mujoco.MjModel) -> tuple[list[dict], float]:
    """The seven key poses (hip position, absolute angles) and the stride (m)."""
    lengths = leg, trk, arm = segment_lengths(model)
    ground = -PENETRATION
    poses = []

    def pose(hip, trunk, legs, arms):
        poses.append({"hip": np.asarray(hip, float), "trunk": trunk, "legs": legs,
                      "arms": arms})

    # 1 crutch strike: foot at x=0, arms forward just reaching the ground.
    foot = np.array([0.0, ground])
    trunk, legs = -14 * _DEG, -20 * _DEG
    hip = foot - leg * _down(legs)
    shoulder = hip + trk * _up(trunk)
    reach = min(1.0, (shoulder[1] - ground) / arm)
    arms = math.acos(reach)
    tip = shoulder + arm * _down(arms)
    pose(hip, trunk, legs, arms)
    # 2 foot lift-off: both fixed.
    trunk = -23 * _DEG
    legs, arms = _close_chain(foot, tip, trunk, lengths)
    pose(foot - leg * _down(legs), trunk, legs, arms)
    # 3 mid crutch stance: arms and legs vertical over the tip.
    trunk = -34 * _DEG
    shoulder = tip + np.array([0.0, arm])
    pose(shoulder - trk * _up(trunk), trunk, 0.0, 0.0)
    # 4 foot strike: legs forward, arms backward reaching the tip.
    trunk, legs = -14 * _DEG, 20 * _DEG
    cos_arms = min(1.0, (trk * math.cos(trunk) + leg * math.cos(legs)) / arm)
    arms = -math.acos(cos_arms)
    shoulder = tip - arm * _down(arms)
    hip = shoulder - trk * _up(trunk)
    foot2 = hip + leg * _down(legs)
    foot2[1] = ground
    pose(hip, trunk, legs, arms)
    # 5 crutch lift-off: both fixed.
    trunk = -9 * _DEG
    legs, arms = _close_chain(foot2, tip, trunk, lengths, start=(0.3, -0.3))
    pose(foot2 - leg * _down(legs), trunk, legs, arms)
    # 6 mid foot stance: legs and arms vertical over the foot.
    trunk = -3 * _DEG
    pose(foot2 + np.array([0.0, leg]), trunk, 0.0, 0.0)
    # 7 next crutch strike.
    stride = float(foot2[0] - foot[0])
    first = poses[0]
    pose(first["hip"] + np.array([stride, 0.0]), first["trunk"], first["legs"], first["arms"])
    return poses, stride


def _pose_qpos(p: dict) -> np.ndarray:
    """qpos [root_x, root_z, trunk, hip, shoulder] of a key pose."""
    return np.array([p["hip"][0], p["hip"][1], p["trunk"], p["legs"] - p["trunk"],
                     p["arms"] - p["trunk"]])


def _vary(keys: np.ndarray, variant: GuessVariant) -> np.ndarray:
    """Key poses (rows of qpos) with the variant's trunk lean and noise.  The last
    pose repeats the first one a stride on, and keeps doing so."""
    keys = keys.copy()
    keys[:, 2] += variant.trunk_lean
    keys[:, 3:5] -= variant.trunk_lean          # legs and arms keep their absolute angles
    if variant.noise > 0:
        noise = np.random.default_rng(variant.seed).normal(0, variant.noise, (len(keys), 3))
        noise[-1] = noise[0]
        keys[:, 2:5] += noise
    return keys


def _key_fractions(phases: tuple[Phase, ...], shares=None) -> tuple[list[int], np.ndarray]:
    """Which key poses to use and their times as fractions of the cycle."""
    if len(phases) == 4:
        shares = np.array(shares if shares is not None else [p.time_share for p in phases])
        b = np.concatenate([[0.0], np.cumsum(shares)])
        return [0, 1, 2, 3, 4, 5, 6], np.array(
            [b[0], b[1], 0.5 * (b[1] + b[2]), b[2], b[3], 0.5 * (b[3] + b[4]), b[4]])
    # two phases: crutch stance (poses 1, 3, 4) then foot stance (6, 7)
    return [0, 2, 3, 5, 6], np.array([0.0, 0.25, 0.5, 0.75, 1.0])


def node_times(durations, intervals) -> np.ndarray:
    """Node times (s) of a mesh with `intervals[k]` equal steps in phase k."""
    t = [0.0]
    for dur, n in zip(durations, intervals):
        t.extend(t[-1] + dur * np.arange(1, n + 1) / n)
    return np.asarray(t)


@dataclass(frozen=True)
class GuessVariant:
    """A variation of the key-pose guess (the default: none), for multistart.

    ``shares``: time shares of the phases (sum 1; None: the phases' own);
    ``cycle_scale``: cycle time and stride times this (the speed stays);
    ``trunk_lean``: rad added to the trunk of every key pose (+ backward), the
    legs and arms keeping their absolute angles; ``noise``: standard deviation
    (rad) of seeded Gaussian noise on every key pose's three angles, ``seed``.
    """
    shares: tuple[float, ...] | None = None
    cycle_scale: float = 1.0
    trunk_lean: float = 0.0
    noise: float = 0.0
    seed: int = 0


def key_pose_guess(model: mujoco.MjModel, phases: tuple[Phase, ...], intervals: list[int],
                   speed: float, variant: GuessVariant | None = None) -> dict[str, np.ndarray]:
    """The default initial guess on the mesh (or a `variant` of it).

    Returns a dict with ``t`` (N+1,), ``x`` (N+1, 16), ``u`` (N+1, 6),
    ``qdd`` (N+1, 5) and ``durations`` (P,), node k at time t[k].
    """
    variant = variant or GuessVariant()
    poses, stride = key_poses(model)
    use, fractions = _key_fractions(phases, variant.shares)
    keys = _vary(np.array([_pose_qpos(poses[i]) for i in use]), variant)
    keys[:, 0] *= variant.cycle_scale
    stride *= variant.cycle_scale
    cycle = stride / speed
    shares = variant.shares or [p.time_share for p in phases]
    durations = np.asarray(shares, float) * cycle
    t = node_times(durations, intervals)
    frac = t / cycle
    q = np.column_stack([np.interp(frac, fractions, keys[:, j]) for j in range(5)])
    qd = _periodic_derivative(t, q, shift=np.array([stride, 0, 0, 0, 0]))
    qdd = _periodic_derivative(t, qd, shift=np.zeros(5))
    n = len(t)
    x = np.hstack([q, qd, np.full((n, 6), ACTIVATION)])
    return {"t": t, "x": x, "u": np.full((n, 6), ACTIVATION), "qdd": qdd,
            "durations": durations}


def _periodic_derivative(t: np.ndarray, y: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Central finite differences of y(t) on a periodic non-uniform grid whose last
    node is the first one shifted by `shift`."""
    cycle = t[-1]
    tp = np.concatenate([[t[-2] - cycle], t, [t[1] + cycle]])
    yp = np.vstack([y[-2] - shift, y, y[1] + shift])
    return (yp[2:] - yp[:-2]) / (tp[2:] - tp[:-2])[:, None]
