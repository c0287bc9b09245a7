r"""The gait controller at run time: periodic LQR tracking of a reference gait.

:class:`GaitController` walks a reference gait with the gains of
:mod:`crutchenv.gains` (the synthesis: linearization, periodic Riccati
recursion, the gain cache; see its docstring for the control law)::

    u = u_nom(t) + v,   v = argmin over u in [0, 1]^6 of the LQR cost-to-go
                          near  k_ff(t) - K(t) (s - s_nom(t))

At each control step:

1. Bounds: the excitations must stay in 0..1.  Instead of clipping, the
   controller minimizes the LQR's one-step cost ``(v - v*)' S_k (v - v*)``
   over the box (:func:`~crutchenv.gains.box_qp`, a few active-set steps), so
   an actuator at a bound is made up for by the others.
2. Re-timing (``retime``, on by default): the controller's clock starts at
   the environment's gait time and drifts towards the time of the reference
   state nearest to the body's (positions, and velocities at 0.3 weight, in
   the LQR metric; searched within 0.05 s of the clock, between knots by a
   parabola through the three nearest), by at most 3 ms per 10 ms step and
   0.15 s in all: a push that slows or hurries the body shifts where in the
   cycle it is, and tracking the orbit rather than the clock keeps the
   controller from fighting that.  The clock is a feedback loop of its own
   that the gains do not model, so it is kept slow and continuous: the
   former rule, jumping by whole knots up to 5 per step, kicked the
   shoulder-only high-SCI gait off its orbit (measured: README,
   "Controller").  ``retime=False`` indexes the reference by the gait time
   alone.
3. :meth:`GaitController.act` feeds back the hip height above the ground the
   body stands on (the ground under the foot and the crutch tip, weighted by
   their normal forces): on a step or a slope the body follows the ground.
   :meth:`GaitController.policy` works from the observation alone (the phase
   from its sin/cos clock; flat ground at 0).

The controller pickles with its gains.

Example::

    import gymnasium as gym, crutchenv
    from crutchenv.controller import GaitController
    env = gym.make("CrutchGait-v0", max_episode_steps=4000)
    ctrl = GaitController.for_env(env)         # the env's reference (low SCI)
    obs, info = env.reset(seed=0)
    for _ in range(4000):                      # 40 s at the default 100 Hz control
        obs, reward, terminated, truncated, info = env.step(ctrl.act(env))
        if terminated or truncated:
            break

``ctrl.policy(obs)`` (also ``ctrl(obs)``) is the same controller as a function
of the 17-element observation; it keeps the re-timing clock between calls
(``ctrl.reset()`` forgets it; a reset of the environment is noticed).

Units: SI (m, s, rad); excitations and activations 0..1.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from .gains import (DEFAULT_STATE_SCALE, NQ, NS, NV, SWING_SITES, box_qp, cache_gains,
                    compute_gains)
from .solution import Solution

__all__ = ["GaitController"]

DEFAULT_RETIME_RATE = 0.003     # s of clock correction per control step at most


class GaitController:
    """Periodic LQR tracking of a reference gait (see the module docstring).

    Args:
        reference: the gait to walk (a Solution or a path to one).
        model: the model the gains are designed for (default: the reference's
            own).  Pass the environment's model to design for a weakened or
            resized body; with the default such a body is an unmodelled
            perturbation.
        dt: the control period (s), the environment's ``env.dt`` (default 0.01,
            as the environment's).
        use_feedforward: add ``k_ff`` (default True).
        gain_scale: factor on the feedback gains ``K`` (default 1; 0 =
            feedforward only: the nominal excitations plus ``k_ff``, no
            feedback and no re-timing, i.e. the gait walked open loop;
            values between 0 and 1 weaken the feedback, above 1 strengthen
            it).  The LQR cost-to-go of the box allocation is unchanged.
        retime: correct the controller's clock towards the nearest reference
            state (see :meth:`_gait_clock`; default True); False indexes the
            reference by the environment's gait time alone.
        retime_window: how far from the running clock (s, either way) the
            nearest reference state is searched.
        retime_rate: largest change of the clock correction per control
            step (s; default 0.003, i.e. the clock runs at 0.7-1.3x).
        retime_velocity_weight: weight of the velocities in that search,
            relative to the LQR's.
        retime_limit: largest total clock correction (s), either way.
        allocate: keep the excitations in 0..1 by minimizing the LQR's
            cost-to-go over the box (:func:`~crutchenv.gains.box_qp`) instead of clipping
            (default True): an actuator at its bound is made up for by the
            others.
        **settings: ``state_scale``, ``control_scale``, ``height_scale``,
            ``clearance``, ``cocontraction``, ``substeps``,
            ``clearance_iterations``, ``cache_dir``: see
            :func:`crutchenv.gains.compute_gains`.

    :meth:`policy` (``obs -> action``) and :meth:`act` (``env -> action``) return
    excitations (6,) in 0..1.  After each call, :attr:`last_feedforward` holds
    the feedforward part of those excitations (the nominal plus ``k_ff``,
    clipped to 0..1: what the controller would send with no error); the
    feedback part is the difference.
    """

    def __init__(self, reference, model: mujoco.MjModel | None = None, dt: float = 0.01,
                 use_feedforward: bool = True, allocate: bool = True, retime: bool = True,
                 retime_window: float = 0.05, retime_rate: float = DEFAULT_RETIME_RATE,
                 retime_velocity_weight: float = 0.3,
                 retime_limit: float = 0.15, gain_scale: float = 1.0, **settings):
        if not isinstance(reference, Solution):
            reference = Solution.load(reference)
        try:
            gain_scale = float(gain_scale)
        except (TypeError, ValueError):
            gain_scale = math.nan
        if not (math.isfinite(gain_scale) and gain_scale >= 0):
            raise ValueError(f"gain_scale must be a finite number >= 0 (0 = feedforward "
                             f"only, 1 = the LQR gains), got {gain_scale!r}")
        if not (math.isfinite(float(retime_rate)) and retime_rate >= 0):
            raise ValueError(f"retime_rate must be a finite number of seconds >= 0 "
                             f"(the clock's largest correction per control step), "
                             f"got {retime_rate!r}")
        self.reference = reference
        self.gains = compute_gains(reference, model, dt, **settings)
        self.gain_scale = gain_scale
        self.use_feedforward = bool(use_feedforward)
        self.allocate = bool(allocate)
        self.retime = bool(retime) and gain_scale > 0   # re-timing is feedback too
        self.retime_window = float(retime_window)
        self.retime_rate = float(retime_rate)
        self.retime_velocity_weight = float(retime_velocity_weight)
        self.retime_limit = float(retime_limit)
        self._prepare()

    @classmethod
    def for_env(cls, env, **kwargs) -> "GaitController":
        """The controller of an environment's reference gait at its control
        period; ``kwargs`` as the constructor's (``model`` defaults to the
        reference's own model, not the environment's)."""
        base = env.unwrapped
        if base.reference is None:
            raise ValueError("the environment has no reference gait to stabilize "
                             "(reference='stand', or no shipped gait for this sci)")
        return cls(base.reference, dt=base.dt, **kwargs)

    def _prepare(self) -> None:
        """Per-knot arrays, padded with the first knot at t = T for interpolation."""
        g = self.gains
        ff = g.k_ff if self.use_feedforward else np.zeros_like(g.k_ff)
        self._K = self.gain_scale * np.concatenate([g.K, g.K[:1]])
        self._ff = np.concatenate([ff, ff[:1]])
        self._u_nom = np.concatenate([g.u_ff, g.u_ff[:1]])
        self._S = g.S
        self._s_ref = np.concatenate([g.s_ref, g.s_ref[:1]])
        self._n = len(g.t)
        self._h = g.period / self._n
        scale = np.asarray(g.info.get("state_scale", DEFAULT_STATE_SCALE), dtype=float)
        self._metric = 1.0 / scale ** 2
        self._metric[NQ - 1:NQ - 1 + NV] *= self.retime_velocity_weight
        self._metric[NQ - 1 + NV:] = 0.0
        self._window = max(0, int(round(self.retime_window / self._h)))
        self.reset()

    def reset(self) -> None:
        """Forget the clock correction (a new episode; :meth:`act` and
        :meth:`policy` also notice a reset or a jump of the clock themselves)."""
        self._last_time: float | None = None
        self._offset = 0.0
        self._support: float | None = None
        self.last_feedforward: np.ndarray | None = None

    def _gait_clock(self, env_time: float, s: np.ndarray) -> float:
        """The controller's gait time for the environment's ``env_time`` (s).

        Without re-timing it is ``env_time``.  With it, the clock offset moves
        towards the time of the reference state nearest to ``s`` (positions,
        and velocities weighted by ``retime_velocity_weight``, in the LQR
        metric), searched within ``retime_window`` s of the running clock
        (at the knots, refined by a parabola through the nearest three), by at
        most ``retime_rate`` s per control step and up to ``retime_limit`` s
        in all, either way: after a push the controller follows the body's
        own progress through the cycle instead of forcing the clock's
        (orbital, not temporal, tracking).  The offset restarts at 0 whenever
        the environment's clock does not advance by one control step (a
        reset)."""
        step = self.gains.dt
        if self._last_time is None or abs(env_time - self._last_time - step) > 0.5 * step:
            self._offset = 0.0
        self._last_time = env_time
        if not self.retime or self._window == 0:
            return env_time
        x = ((env_time + self._offset) % self.gains.period) / self._h
        k0 = int(round(x))
        ks = (k0 + np.arange(-self._window, self._window + 1)) % self._n
        dist = ((self._s_ref[ks] - s) ** 2 * self._metric).sum(axis=1)
        j = int(np.argmin(dist))
        shift = j - self._window + (k0 - x)          # knots from the clock to the nearest
        if 0 < j < len(ks) - 1:
            curvature = dist[j - 1] - 2.0 * dist[j] + dist[j + 1]
            if curvature > 0:
                shift += 0.5 * (dist[j - 1] - dist[j + 1]) / curvature
        move = min(max(shift * self._h, -self.retime_rate), self.retime_rate)
        self._offset = min(max(self._offset + move, -self.retime_limit), self.retime_limit)
        return env_time + self._offset

    def __getstate__(self):
        return {"reference": self.reference, "gains": self.gains,
                "use_feedforward": self.use_feedforward, "allocate": self.allocate,
                "retime": self.retime, "retime_window": self.retime_window,
                "retime_rate": self.retime_rate,
                "retime_velocity_weight": self.retime_velocity_weight,
                "retime_limit": self.retime_limit, "gain_scale": self.gain_scale}

    def __setstate__(self, state):
        state.setdefault("gain_scale", 1.0)
        state.setdefault("retime_rate", DEFAULT_RETIME_RATE)
        self.__dict__.update(state)
        cache_gains(self.gains)
        self._prepare()

    @property
    def clock_offset(self) -> float:
        """The re-timing's current clock correction (s): the controller's gait
        time minus the environment's (negative: the body behind its clock);
        0 without re-timing or after a reset."""
        return float(self._offset)

    @property
    def cycle_time(self) -> float:
        """The reference's cycle time (s)."""
        return self.gains.period

    def control(self, gait_time: float, s: np.ndarray) -> np.ndarray:
        """Excitations (6,) in 0..1 for the controlled state ``s`` (15: root_z,
        trunk, hip, shoulder, qvel, act; root_z above the ground) at gait time
        ``gait_time`` (s, any number of cycles); gains linear between knots."""
        x = (gait_time % self.gains.period) / self._h
        k = min(int(x), self._n - 1)
        w = x - k
        K = (1.0 - w) * self._K[k] + w * self._K[k + 1]
        err = s - ((1.0 - w) * self._s_ref[k] + w * self._s_ref[k + 1])
        v = (1.0 - w) * self._ff[k] + w * self._ff[k + 1] - K @ err
        u_nom = (1.0 - w) * self._u_nom[k] + w * self._u_nom[k + 1]
        self.last_feedforward = np.clip(
            u_nom + (1.0 - w) * self._ff[k] + w * self._ff[k + 1], 0.0, 1.0)
        if self.allocate:
            v = box_qp(self._S[k if w < 0.5 else (k + 1) % self._n], v, -u_nom, 1.0 - u_nom)
        return np.clip(u_nom + v, 0.0, 1.0)

    def policy(self, obs) -> np.ndarray:
        """Excitations from the environment's 17-element observation ([root_z,
        trunk, hip, shoulder, qvel, act, sin, cos] with a reference gait); the
        phase comes from the sin/cos clock, the ground is taken flat at 0."""
        obs = np.asarray(obs, dtype=float)
        if obs.shape != (NS + 2,):
            raise ValueError(f"policy(obs) needs the {NS + 2}-element observation of an "
                             f"environment with a reference gait, got shape {obs.shape}")
        T = self.gains.period
        tc = ((math.atan2(obs[NS], obs[NS + 1]) / (2.0 * math.pi)) % 1.0) * T
        if self._last_time is not None:      # unwrap the clock over cycles
            predicted = self._last_time + self.gains.dt
            tc = predicted + ((tc - predicted + 0.5 * T) % T - 0.5 * T)
        s = obs[:NS]
        return self.control(self._gait_clock(tc, s), s)

    __call__ = policy

    def act(self, env) -> np.ndarray:
        """Excitations for an environment's current state at its gait time, with
        the hip height taken above the supporting ground (:meth:`support_height`)."""
        base = env.unwrapped
        d = base.data
        s = np.concatenate([d.qpos[1:], d.qvel, d.act])
        s[0] -= self.support_height(base)
        return self.control(self._gait_clock(base.gait_time, s), s)

    def support_height(self, env) -> float:
        """Height (m) of the ground the body stands on: the ground heights under
        the foot and the crutch tip weighted by their normal ground forces (the
        last value while neither touches; 0 on flat ground at 0).  On a step or
        slope the body then follows the ground its contacts stand on, smoothly
        (the forces change continuously), rather than the ground under the hip."""
        base = env.unwrapped
        if base.ground_x.size == 0:      # flat: ground_z[0] everywhere (docs/model.md, sec. 3.2)
            return float(base.ground_z[0])
        out = base.contact_outputs()
        forces = np.array([max(0.0, float(out[f"grf_{site}"][1])) for site in SWING_SITES])
        total = forces.sum()
        if total > 1.0:       # N
            xs = [float(base.data.site(site).xpos[0]) for site in SWING_SITES]
            self._support = float(forces @ np.asarray(base.ground_height(np.array(xs)))
                                  / total)
        elif getattr(self, "_support", None) is None:
            self._support = base.ground_height(float(base.data.qpos[0]))
        return self._support
