"""Perturbations of the ``CrutchGait-v0`` environment, reproducible from the seed.

Each perturbation is either an argument of :class:`crutchenv.env.CrutchGaitEnv`
(it changes the model) or a Gymnasium wrapper (it changes what the agent sees
or when its actions arrive):

===================  ==========================================================
perturbation         how to apply it
===================  ==========================================================
push                 ``CrutchGaitEnv(pushes=[Push(...)])``, or per episode
                     ``env.reset(options={"pushes": [...]})``, or
                     ``env.unwrapped.set_pushes([...])`` right after a reset;
                     random pushes drawn from the seed: :class:`RandomPushes`
ground step / slope  ``CrutchGaitEnv(Body(ground=ground_step(...)))`` /
                     ``ground=ground_slope(...)`` (any piecewise-linear profile
                     ``(x_breakpoints, heights)``; :func:`ground_profile` joins
                     several)
muscle weakness      ``CrutchGaitEnv(Body(hip_strength=0.5))`` (group fraction
                     0..1, or per muscle; ``sci="high"``: no active hip force)
crutch length        ``CrutchGaitEnv(Body(crutch_length=1.38))`` (m, shoulder to tip)
body mass / height   ``CrutchGaitEnv(Body(mass=90, height=1.7))`` (kg, m)
observation noise    :class:`ObservationNoise` (Gaussian, seeded by ``reset``)
action delay         :class:`ActionDelay` (a whole number of control steps)
===================  ==========================================================

Example::

    import gymnasium as gym
    from crutchenv import Body
    from crutchenv.perturb import Push, ActionDelay, ObservationNoise, ground_step
    env = gym.make("crutchenv:CrutchGait-v0",
                   body=Body(hip_strength=0.5, ground=ground_step(x=0.6, height=0.02)),
                   pushes=[Push(impulse=(15.0, 0.0), time=1.0)])
    env = ActionDelay(ObservationNoise(env, std=0.01), steps=3)
    obs, info = env.reset(seed=1)

The standard perturbation battery of ``crutchgait perturb`` (pushes at every
gait phase, ground steps, hip weakness, walked with the stabilizing controller
of :mod:`crutchenv.controller`) is here too: :func:`battery_trials`,
:func:`run_trial`, :func:`largest_push_survived`.

Units: SI (m, s, N, N s); the world frame has x forward and z up.  This module
sits below the environment (the environment imports it) and imports nothing of
it; the battery that runs trials of a gait is :mod:`crutchenv.battery`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium
import numpy as np

__all__ = ["Push", "resolve_push", "ground_step", "ground_slope", "ground_profile",
           "ground_height", "ObservationNoise", "ActionDelay", "RandomPushes"]

MAX_GROUND_POINTS = 64   # the contact plugin's limit on breakpoints


# ----------------------------------------------------------------------------- pushes

def _vector(name: str, value) -> np.ndarray:
    """A planar world vector (N or N s) as [x, y, z]: a scalar is along +x, a pair
    is (x, z), a triple is (x, y, z) (y has no effect on the planar model)."""
    arr = np.asarray(value, dtype=float).ravel()
    if arr.size == 1:
        arr = np.array([arr[0], 0.0, 0.0])
    elif arr.size == 2:
        arr = np.array([arr[0], 0.0, arr[1]])
    elif arr.size != 3:
        raise ValueError(f"Push.{name} must be a number (along x), a pair (x, z) or "
                         f"a triple (x, y, z), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Push.{name} must be finite, got {value!r}")
    return arr


@dataclass(frozen=True)
class Push:
    """An external force on one body, held constant for ``duration`` seconds.

    Give exactly one of ``force`` (N) or ``impulse`` (N s; the force is then
    impulse / duration, so the body receives exactly that impulse), and exactly
    one of ``time`` (s after the episode's reset) or ``phase`` (gait phase 0..1
    of the reference gait; the push starts the first time the gait reaches that
    phase after ``cycle`` whole cycles; needs an environment with a reference).

    Vectors are in the world frame: a number is along +x (forward), a pair is
    (x, z) (z up).  The force acts at the body's centre of mass through
    ``data.xfrc_applied``.  Start and duration are rounded to whole simulation
    steps (2 ms by default); the duration is at least one step.
    """

    force: object = None
    impulse: object = None
    duration: float = 0.1
    time: float | None = None
    phase: float | None = None
    cycle: int = 0
    body: str = "trunk"

    def __post_init__(self) -> None:
        if (self.force is None) == (self.impulse is None):
            raise ValueError("Push: give exactly one of force (N) or impulse (N s)")
        if (self.time is None) == (self.phase is None):
            raise ValueError("Push: give exactly one of time (s) or phase (0..1)")
        if not (isinstance(self.duration, (int, float)) and math.isfinite(self.duration)
                and self.duration > 0):
            raise ValueError(f"Push.duration must be a positive number of seconds, got "
                             f"{self.duration!r}")
        if self.time is not None and not (math.isfinite(self.time) and self.time >= 0):
            raise ValueError(f"Push.time must be >= 0 s, got {self.time!r}")
        if self.phase is not None and not (math.isfinite(self.phase)
                                           and 0 <= self.phase <= 1):
            raise ValueError(f"Push.phase must be in [0, 1], got {self.phase!r}")
        if int(self.cycle) != self.cycle or self.cycle < 0:
            raise ValueError(f"Push.cycle must be a whole number >= 0, got {self.cycle!r}")
        _vector("force" if self.force is not None else "impulse",
                self.force if self.force is not None else self.impulse)

    def force_vector(self, n_steps: int, timestep: float) -> np.ndarray:
        """World force [Fx, Fy, Fz] (N) held over ``n_steps`` steps of ``timestep`` s."""
        if self.force is not None:
            return _vector("force", self.force)
        return _vector("impulse", self.impulse) / (n_steps * timestep)


def resolve_push(push: Push, timestep: float, cycle_time: float | None = None,
                 start_phase: float = 0.0) -> tuple[int, int, np.ndarray]:
    """Simulation-step window and force of a push.

    Args:
        push: the push.
        timestep: simulation step (s).
        cycle_time: the reference gait's cycle time (s); needed for a phase push.
        start_phase: gait phase (0..1) at the episode's reset.

    Returns:
        ``(first_step, end_step, force)``: the force (N, world [x, y, z]) acts on
        simulation steps ``first_step <= k < end_step`` counted from the reset.
    """
    if push.phase is not None:
        if cycle_time is None:
            raise ValueError("Push(phase=...) needs an environment with a reference "
                             "gait (reference=Solution or .npz); use Push(time=...)")
        start = (((push.phase - start_phase) % 1.0) + push.cycle) * cycle_time
    else:
        start = float(push.time)
    first = int(round(start / timestep))
    n = max(1, int(round(push.duration / timestep)))
    return first, first + n, push.force_vector(n, timestep)


# ----------------------------------------------------------------------------- ground

def _check_profile(xs: np.ndarray, zs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if xs.size != zs.size or not 2 <= xs.size <= MAX_GROUND_POINTS:
        raise ValueError(f"ground profile: give 2 to {MAX_GROUND_POINTS} breakpoints "
                         f"and as many heights, got {xs.size} and {zs.size}")
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(zs))):
        raise ValueError("ground profile: breakpoints and heights must be finite")
    if np.any(np.diff(xs) <= 0):
        raise ValueError("ground profile: x breakpoints must increase strictly "
                         "(do the steps or slopes overlap?)")
    return xs, zs


def ground_step(x: float, height: float, base: float = 0.0,
                width: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Ground profile with a step: ``base`` (m) before ``x`` (m), ``base + height``
    after ``x + width``.

    The contact law needs a piecewise-linear ground, so the step is a ramp of
    ``width`` m (default 1 cm).  ``height < 0`` is a step down.  Pass the result
    as ``CrutchGaitEnv(ground=...)`` or ``load_model(ground=...)``.
    """
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"ground_step: width must be > 0 m, got {width!r}")
    xs = np.array([x, x + width], dtype=float)
    zs = np.array([base, base + height], dtype=float)
    return _check_profile(xs, zs)


def ground_slope(grade: float | None = None, angle_deg: float | None = None,
                 x_start: float = 0.0, length: float = 20.0,
                 base: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ground profile that is flat at ``base`` (m) up to ``x_start`` (m), then rises
    with ``grade`` (dz/dx, e.g. 0.05 = 5 %) or ``angle_deg`` for ``length`` m, then
    is flat again.  A negative grade slopes down.  Give exactly one of the two.
    """
    if (grade is None) == (angle_deg is None):
        raise ValueError("ground_slope: give exactly one of grade (dz/dx) or angle_deg")
    g = float(grade) if grade is not None else math.tan(math.radians(angle_deg))
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"ground_slope: length must be > 0 m, got {length!r}")
    xs = np.array([x_start, x_start + length], dtype=float)
    zs = np.array([base, base + g * length], dtype=float)
    return _check_profile(xs, zs)


def ground_profile(*profiles) -> tuple[np.ndarray, np.ndarray]:
    """Join profiles one after the other, each relative to where the previous ends.

    Each profile is ``(xs, zs)`` in absolute x; its heights are added to the end
    height of the previous profile, so ``ground_profile(ground_step(0.5, 0.02),
    ground_step(1.5, 0.02))`` is a flight of two 2 cm steps.
    """
    xs_all, zs_all, offset = [], [], 0.0
    for xs, zs in profiles:
        xs, zs = np.asarray(xs, float).ravel(), np.asarray(zs, float).ravel()
        xs_all.append(xs)
        zs_all.append(zs if not zs_all else zs - zs[0] + offset)
        offset = zs_all[-1][-1]
    return _check_profile(np.concatenate(xs_all), np.concatenate(zs_all))


def ground_height(ground_x: Sequence[float], ground_z: Sequence[float], x):
    """Ground height (m) at horizontal position(s) ``x`` (m), as the contact plugin
    computes it: flat ``ground_z[0]`` if there are no breakpoints, else linear
    between breakpoints and constant beyond the ends."""
    gx = np.asarray(ground_x, dtype=float)
    gz = np.asarray(ground_z, dtype=float)
    if gx.size == 0:
        return np.full(np.shape(x), gz[0]) if np.ndim(x) else float(gz[0])
    out = np.interp(x, gx, gz)
    return float(out) if np.ndim(out) == 0 else out


# ----------------------------------------------------------------------------- wrappers

def _seeded_rng(seed: int | None, env: gymnasium.Env, tag: int) -> np.random.Generator:
    """A generator from the reset seed (and a tag so wrappers draw independently);
    without a seed, one draw from the (already reset) environment's generator."""
    if seed is None:
        seed = int(env.unwrapped.np_random.integers(2**63))
    return np.random.default_rng([int(seed), tag])


class ObservationNoise(gymnasium.Wrapper):
    """Adds zero-mean Gaussian noise to the observations.

    Args:
        env: the environment.
        std: standard deviation, in the observation's units (m, rad, m/s, rad/s,
            activation).  A number applies to the physical state (qpos, qvel, act)
            and not to the gait-phase clock (sin, cos), which the controller
            knows exactly; an array of the observation's shape applies element
            by element.

    The noise comes from a generator seeded by ``reset(seed=...)`` (independent
    of the environment's own generator); an unseeded first reset seeds it from
    the environment.  The observation space is unchanged.
    """

    _TAG = 0x0B5

    def __init__(self, env: gymnasium.Env, std=0.01):
        super().__init__(env)
        shape = env.observation_space.shape
        arr = np.asarray(std, dtype=float)
        if arr.ndim == 0:
            scale = np.full(shape, float(arr))
            n_phase = getattr(env.unwrapped, "observation_structure", {}).get("phase", 0)
            if n_phase:
                scale[-n_phase:] = 0.0
        elif arr.shape == shape:
            scale = arr.copy()
        else:
            raise ValueError(f"ObservationNoise: std must be a number or an array of "
                             f"shape {shape}, got shape {arr.shape}")
        if not (np.all(np.isfinite(scale)) and np.all(scale >= 0)):
            raise ValueError("ObservationNoise: std must be finite and >= 0")
        self.std = scale
        self._rng: np.random.Generator | None = None

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        return obs + self.std * self._rng.standard_normal(obs.shape)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None or self._rng is None:
            self._rng = _seeded_rng(seed, self.env, self._TAG)
        return self._noisy(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._noisy(obs), reward, terminated, truncated, info


class ActionDelay(gymnasium.Wrapper):
    """Delays every action by ``steps`` control steps (``steps * env.dt`` s).

    The action given at step n reaches the muscles at step n + steps; the first
    ``steps`` steps after a reset apply ``initial_action`` (default: the
    reference gait's excitation at the reset, or all zeros without a reference).
    Actions are checked (NaN/inf raise ValueError) when they are given, not
    when they arrive.  ``info["applied_action"]`` is the action applied.
    """

    def __init__(self, env: gymnasium.Env, steps: int = 1, initial_action=None):
        super().__init__(env)
        if int(steps) != steps or steps < 0:
            raise ValueError(f"ActionDelay: steps must be a whole number >= 0, got {steps!r}")
        self.steps = int(steps)
        self._initial = None if initial_action is None else np.asarray(initial_action, float)
        if self._initial is not None and self._initial.shape != env.action_space.shape:
            raise ValueError(f"ActionDelay: initial_action must have shape "
                             f"{env.action_space.shape}")
        self._queue: deque = deque()

    def _first_action(self) -> np.ndarray:
        if self._initial is not None:
            return self._initial.copy()
        base = self.env.unwrapped
        ref = getattr(base, "reference_control", None)
        u = ref(base.gait_time) if ref is not None and base.reference is not None else None
        return np.zeros(self.env.action_space.shape) if u is None else u

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        first = self._first_action()
        self._queue = deque(first.copy() for _ in range(self.steps))
        return obs, info

    def step(self, action):
        check = getattr(self.env.unwrapped, "check_action", None)
        action = check(action) if check is not None else np.asarray(action, float)
        self._queue.append(action)
        applied = self._queue.popleft()
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info["applied_action"] = applied
        return obs, reward, terminated, truncated, info


class RandomPushes(gymnasium.Wrapper):
    """Random pushes each episode, drawn from the environment's seeded generator.

    After every reset it draws ``n`` pushes on ``body``, each an impulse of
    uniform magnitude in ``impulse_range`` (N s) along +x (``direction=
    "forward"``), -x (``"backward"``) or either (``"both"``), lasting
    ``duration`` s, at a uniform time in ``time_range`` (s after the reset),
    and schedules them with ``env.unwrapped.set_pushes``.  The same reset seed
    gives the same pushes.  ``info["pushes"]`` of the reset lists them.
    """

    def __init__(self, env: gymnasium.Env, impulse_range=(10.0, 40.0),
                 time_range=(0.5, 5.0), n: int = 1, direction: str = "both",
                 duration: float = 0.1, body: str = "trunk"):
        super().__init__(env)
        lo, hi = (float(v) for v in impulse_range)
        t0, t1 = (float(v) for v in time_range)
        if not (0 <= lo <= hi and 0 <= t0 <= t1):
            raise ValueError("RandomPushes: need 0 <= impulse_range[0] <= [1] and "
                             "0 <= time_range[0] <= [1]")
        if direction not in ("forward", "backward", "both"):
            raise ValueError("RandomPushes: direction must be 'forward', 'backward' or 'both'")
        if int(n) != n or n < 0:
            raise ValueError(f"RandomPushes: n must be a whole number >= 0, got {n!r}")
        self.impulse_range, self.time_range = (lo, hi), (t0, t1)
        self.n, self.direction, self.duration, self.body = int(n), direction, duration, body

    def draw(self, rng: np.random.Generator) -> list[Push]:
        """``n`` pushes drawn from ``rng`` (sorted by time)."""
        pushes = []
        for _ in range(self.n):
            j = rng.uniform(*self.impulse_range)
            sign = {"forward": 1.0, "backward": -1.0}.get(self.direction)
            if sign is None:
                sign = 1.0 if rng.random() < 0.5 else -1.0
            t = rng.uniform(*self.time_range)
            pushes.append(Push(impulse=(sign * j, 0.0), time=t, duration=self.duration,
                               body=self.body))
        return sorted(pushes, key=lambda p: p.time)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        pushes = self.draw(self.env.unwrapped.np_random)
        self.env.unwrapped.set_pushes(pushes)
        info["pushes"] = pushes
        return obs, info
