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
ground step / slope  ``CrutchGaitEnv(ground=ground_step(...))`` /
                     ``ground=ground_slope(...)`` (any piecewise-linear profile
                     ``(x_breakpoints, heights)``; :func:`ground_profile` joins
                     several)
muscle weakness      ``CrutchGaitEnv(hip_strength=0.5)`` (group fraction 0..1,
                     or per muscle; ``sci="high"``: no active hip muscle force)
crutch length        ``CrutchGaitEnv(crutch_length=1.38)`` (m, shoulder to tip)
body mass / height   ``CrutchGaitEnv(mass=90, body_height=1.7)`` (kg, m)
observation noise    :class:`ObservationNoise` (Gaussian, seeded by ``reset``)
action delay         :class:`ActionDelay` (a whole number of control steps)
===================  ==========================================================

Example::

    import gymnasium as gym, crutchenv
    from crutchenv.perturb import Push, ActionDelay, ObservationNoise, ground_step
    env = gym.make("CrutchGait-v0", ground=ground_step(x=0.6, height=0.02),
                   hip_strength=0.5, pushes=[Push(impulse=(15.0, 0.0), time=1.0)])
    env = ActionDelay(ObservationNoise(env, std=0.01), steps=3)
    obs, info = env.reset(seed=1)

The standard perturbation battery of ``crutchgait perturb`` (pushes at every
gait phase, ground steps, hip weakness, walked with the stabilizing controller
of :mod:`crutchenv.controller`) is here too: :func:`battery_trials`,
:func:`run_trial`, :func:`largest_push_survived`.

Units: SI (m, s, N, N s); the world frame has x forward and z up.  This module
does not import the environment at import time (the environment imports it).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium
import numpy as np

__all__ = ["Push", "resolve_push", "ground_step", "ground_slope", "ground_profile",
           "ground_height", "ObservationNoise", "ActionDelay", "RandomPushes",
           "Trial", "battery_trials", "run_trial", "largest_push_survived",
           "phase_midpoints"]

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


# ----------------------------------------------------------------------------- battery
#
# The standard perturbation battery of ``crutchgait perturb``: many independent
# closed-loop rollouts of a reference gait under the stabilizing controller
# (crutchenv.controller), each run to a fixed end and scored survived or not.
# The environment and the controller are imported inside the functions (this
# module is imported by the environment).

BATTERY_IMPULSES = (5.0, 10.0, 20.0, 40.0, 80.0)   # N s, on the trunk, over PUSH_DURATION
BATTERY_STEPS = (0.02, -0.02, 0.05, -0.05)         # m, step up (+) / down (-)
BATTERY_HIP_STRENGTHS = (0.75, 0.5, 0.25)          # weakness levels (low SCI only)
PUSH_DURATION = 0.1                                # s
SETTLE_CYCLES = 1          # unperturbed cycles before the perturbation
BATTERY_CYCLES = 5         # cycles walked after the cycle of the perturbation


@dataclass(frozen=True)
class Trial:
    """One rollout of the battery.

    ``kind`` is ``"baseline"`` (unperturbed), ``"push"`` (``impulse`` N s along
    +x, negative backward, on the trunk over :data:`PUSH_DURATION` s, starting
    at gait ``phase`` 0..1 of cycle ``SETTLE_CYCLES``), ``"step"`` (the ground
    steps by ``step_height`` m, + up, half a stride ahead of the crutch tips'
    position at the strike that starts cycle ``SETTLE_CYCLES``) or
    ``"weakness"`` (the hip muscles at ``hip_strength`` of their force, for the
    whole run; the controller is designed for the full-strength body).
    ``phase_name`` names the gait phase of a push.
    """

    name: str
    kind: str
    impulse: float = 0.0
    phase: float | None = None
    phase_name: str | None = None
    step_height: float = 0.0
    hip_strength: float | None = None

    @property
    def direction(self) -> str | None:
        """``"forward"`` or ``"backward"`` for a push, else None."""
        if self.kind != "push":
            return None
        return "forward" if self.impulse > 0 else "backward"


def phase_midpoints(solution) -> list[tuple[str, float]]:
    """(phase name, gait phase 0..1 of its middle) for every phase of a gait."""
    bounds = solution.t[solution.phase_start_nodes]
    T = float(solution.cycle_time)
    return [(str(name), float(0.5 * (bounds[k] + bounds[k + 1]) / T))
            for k, name in enumerate(solution.phase_names)]


def _is_full_strength_low(solution) -> bool:
    opts = solution.options or {}
    hs = opts.get("hip_strength")
    return opts.get("sci", "low") == "low" and (hs is None or np.all(np.asarray(hs) == 1.0))


def battery_trials(solution, impulses=BATTERY_IMPULSES, step_heights=BATTERY_STEPS,
                   hip_strengths=BATTERY_HIP_STRENGTHS, quick: bool = False) -> list[Trial]:
    """The standard battery for a gait: the baseline; forward and backward
    pushes of each impulse (N s) at the middle of each gait phase; each ground
    step (m); each hip-strength level if the gait is a full-strength low-SCI one.
    ``quick``: three trials only (baseline, 10 N s forward and 80 N s backward
    in mid crutch stance), for tests and smoke runs."""
    mids = phase_midpoints(solution)
    out = [Trial("baseline", "baseline")]
    if quick:
        name, ph = mids[1] if len(mids) > 1 else mids[0]
        return out + [Trial(f"push +10 N s @ {name}", "push", 10.0, ph, name),
                      Trial(f"push -80 N s @ {name}", "push", -80.0, ph, name)]
    for name, ph in mids:
        for sign in (1.0, -1.0):
            for j in impulses:
                out.append(Trial(f"push {sign * j:+g} N s @ {name}", "push", sign * float(j),
                                 ph, name))
    for h in step_heights:
        out.append(Trial(f"step {'up' if h > 0 else 'down'} {abs(h) * 100:g} cm", "step",
                         step_height=float(h)))
    if _is_full_strength_low(solution):
        for s in hip_strengths:
            out.append(Trial(f"hip strength {s:g}", "weakness", hip_strength=float(s)))
    return out


def _env_kwargs(solution) -> dict:
    """CrutchGaitEnv arguments for the body a gait was solved for."""
    opts = solution.options or {}
    kw = {"sci": opts.get("sci", "low"), "hip_strength": opts.get("hip_strength")}
    for key, arg in (("mass", "mass"), ("height", "body_height"),
                     ("crutch_length", "crutch_length")):
        if opts.get(key) is not None:
            kw[arg] = opts[key]
    return kw


def _tip_x_at_start(solution) -> float:
    """The crutch tips' x (m) at the gait's first node (its crutch strike)."""
    import mujoco
    from . import model as _model
    m = _model.load_model(**{k if k != "body_height" else "height": v
                             for k, v in _env_kwargs(solution).items()})
    d = mujoco.MjData(m)
    x = solution.x[0]
    d.qpos[:], d.qvel[:], d.act[:] = x[:5], x[5:10], x[10:]
    mujoco.mj_forward(m, d)
    return float(d.site("crutch_tip").xpos[0])


def run_trial(solution, trial: Trial, controller, physics: dict | None = None,
              cycles: int = BATTERY_CYCLES, settle: int = SETTLE_CYCLES) -> dict:
    """One closed-loop rollout; a JSON-able result.

    The episode starts exactly at the gait's crutch strike (no reset noise) and
    runs ``settle + 1 + cycles`` reference cycles (the perturbation falls in
    cycle ``settle``) unless the environment terminates (a fall).  ``survived``
    is True if it did not terminate and still walks: the hip advanced at least
    half a stride over the last cycle.  ``physics``: ``timestep``/``integrator``
    arguments of the environment (default: the model's own step, 1 ms
    implicitfast, :data:`crutchenv.env.DEFAULT_PHYSICS`).
    """
    import time as _time
    from .env import CrutchGaitEnv

    t0 = _time.perf_counter()
    physics = dict(physics or {})
    T, stride = float(solution.cycle_time), float(solution.stride_length)
    kw = _env_kwargs(solution)
    pushes = []
    if trial.kind == "push":
        pushes = [Push(impulse=(trial.impulse, 0.0), phase=trial.phase, cycle=settle,
                       duration=PUSH_DURATION)]
    elif trial.kind == "step":
        edge = _tip_x_at_start(solution) + (settle + 0.5) * stride
        kw["ground"] = ground_step(edge, trial.step_height)
    elif trial.kind == "weakness":
        kw["hip_strength"] = trial.hip_strength
    elif trial.kind != "baseline":
        raise ValueError(f"unknown trial kind {trial.kind!r}")
    env = CrutchGaitEnv(reference=solution, reset_noise_scale=0.0, pushes=pushes,
                        **kw, **physics)
    controller.reset()
    env.reset(seed=0)
    total = settle + 1 + cycles
    n_steps = int(math.ceil(total * T / env.dt - 1e-9))
    x_cycle_start, last_progress, x_now = 0.0, None, 0.0
    steps_per_cycle = T / env.dt
    terminated, finite = False, True
    info: dict = {}
    for i in range(n_steps):
        _, _, terminated, _, info = env.step(controller.act(env))
        x_now = info["x_position"]
        if (i + 1) >= (total - 1) * steps_per_cycle and last_progress is None:
            x_cycle_start, last_progress = x_now, 0.0
        if terminated:
            finite = bool(info.get("finite", True))
            break
    if last_progress is not None:
        last_progress = x_now - x_cycle_start
    walking = (not terminated and last_progress is not None
               and last_progress >= 0.5 * stride)
    env.close()
    return {
        "name": trial.name, "kind": trial.kind, "direction": trial.direction,
        "impulse_Ns": trial.impulse if trial.kind == "push" else None,
        "phase": trial.phase, "phase_name": trial.phase_name,
        "step_height_m": trial.step_height if trial.kind == "step" else None,
        "hip_strength": trial.hip_strength,
        "survived": bool(walking), "fell": bool(terminated), "finite": finite,
        "end_time_s": float(env.gait_time),
        "cycles_walked": float(env.gait_time / T),
        "distance_m": float(x_now),
        "last_cycle_progress_m": None if last_progress is None else float(last_progress),
        "wall_s": _time.perf_counter() - t0,
    }


def largest_push_survived(results: list[dict]) -> dict:
    """{(direction, phase_name): impulse (N s)}: the largest impulse of that
    direction and phase such that it and every smaller one in the battery were
    survived (0 if the smallest was not)."""
    out: dict = {}
    groups: dict = {}
    for r in results:
        if r["kind"] == "push":
            groups.setdefault((r["direction"], r["phase_name"]), []).append(r)
    for key, rs in groups.items():
        best = 0.0
        for r in sorted(rs, key=lambda r: abs(r["impulse_Ns"])):
            if not r["survived"]:
                break
            best = abs(r["impulse_Ns"])
        out[key] = best
    return out
