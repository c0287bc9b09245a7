r"""``CrutchGait-v0``: the swing-through crutch gait as a Gymnasium MuJoCo environment.

## Description
A planar 3-segment body (trunk, both legs locked in KAFOs, both arms with both
crutches; 5 degrees of freedom) walks with a swing-through crutch gait: the
crutches strike ahead, the body swings through between them, the feet land,
the crutches swing forward.  Four Hill-type hip muscle groups and two lumped
shoulder torque generators (all with first-order activation dynamics) drive it;
the ground forces come from the nonlinear spring-damper contact law at the foot
and the crutch tip (see ``docs/model.md``).  The model is ``crutchenv.load_model``'s,
with its C plugins, so the environment is exactly the model the optimizer
predicts gaits for.  The goal is to walk forward at a target speed with little
muscle effort without falling.

An optimized gait (a :class:`crutchenv.solution.Solution`) can be the
*reference*: the episode then starts at its crutch strike, the observation
carries the gait phase, and an optional reward term tracks it.  By default
(``reference=None``) it is the shipped gait of the SCI level named in
:data:`crutchenv.references.ENV_REFERENCES`: ``crutchenv/data/low_brisk.npz``
(so ``gymnasium.make("CrutchGait-v0")`` starts walking an optimized low-SCI
gait at 0.5 m/s, its stance contacts planted, which the controller stabilizes:
the effort optimum under a cadence bound, a 1.2 s cycle with 2 cm of swing
clearance, which survives far more pushes than the unbounded optimum
``low.npz``, a 2.5 s cycle at half its effort; README "Perturbation battery")
and ``crutchenv/data/high_200.npz`` (high SCI on a 200-node mesh, which resolves
the foot strike that the 100-node ``high.npz`` does not; the controller walks
both).  Where that file is not shipped (a package
being regenerated), the episode starts from the MJCF keyframe ``stand``
instead, with no phase in the observation.  :func:`default_reference_path`
tells which.
Without a ``body``, a reference's own body is used (the one the gait was
solved for: ``reference="weak.npz"`` walks the weak body).  With one, the
reference is used as it is, whatever the ``body`` (another ``hip_strength``,
``mass``...): a different body walks the same planned gait
(``check_reference_model=True`` refuses that instead).
:mod:`crutchenv.controller` has a stabilizing feedback controller for it.

The simulation: MuJoCo at 1 ms, 10 steps per 10 ms control step (100 Hz),
each a linearly implicit second-order step of the whole ODE inside
``mj_step``, BDF2 blended with the trapezoidal rule ("BDF2" in the API; the
``crutchgait.bdf2`` plugin of ``crutchenv.load_model``'s default model,
:mod:`crutchenv.bdf2`; ``DEFAULT_PHYSICS``, also named
``SECOND_ORDER_PHYSICS``): open loop and over a closed-loop cycle of every
shipped gait within 3 mm / 0.2 deg and 2% of the peak ground force of a
converged simulation (figures: the README's "Physics step").  The contact
law's friction, ``mu Fy tanh(v / (2 v0))`` with ``v0 = 0.01 m/s``, is a very
stiff viscous mode (eigenvalues down to about -6e4 /s at a loaded crutch tip):
explicit integrators resolve it only at about 0.05 ms steps.  ``IMPLICITFAST_PHYSICS`` is the MJCF's own step (1 ms
implicitfast, the default before BDF2; the contact plugin hands the
friction's slope to it through four helper actuators,
``crutchenv.model.friction_helpers``): first order in the positions, up to
3.6 mm / 1.4 deg off over a closed-loop cycle.  ``ACCURATE_PHYSICS`` (0.05 ms
semi-implicit Euler, 20x slower) and ``FAST_PHYSICS`` (2 ms implicitfast)
name the other alternatives.

## Action Space
``Box(0, 1, (6,), float32)``: the neural excitations ``u`` of the actuators.
Actions outside 0..1 are clipped to 0..1 (the activation dynamics need
``u`` in [0, 1]); NaN or infinite actions raise ``ValueError``.  The action is
written to ``data.ctrl[:6]``; at an implicitfast step the model has four
further actuators (``ctrl[6:10]``, the contact plugin's friction helpers),
which are not actions: the plugin sets their ``ctrl`` in every step, and the
action space leaves them out.

| Num | Action (excitation, 0..1)            | Actuator name        | Joint    | Acts              |
|-----|--------------------------------------|----------------------|----------|-------------------|
| 0   | iliopsoas                            | iliopsoas            | hip      | flexes the hip    |
| 1   | glutei                               | glutei               | hip      | extends the hip   |
| 2   | hamstrings                           | hamstrings           | hip      | extends the hip   |
| 3   | rectus femoris                       | rectus_femoris       | hip      | flexes the hip    |
| 4   | shoulder flexors                     | shoulder_flexors     | shoulder | flexes (arms fwd) |
| 5   | shoulder extensors                   | shoulder_extensors   | shoulder | extends           |

Excitations are held for ``frame_skip`` simulation steps (default: as many
steps as make 10 ms, i.e. 10 x 1 ms: 100 Hz control).

## Observation Space
``Box(-inf, inf, (15,), float64)``, or ``(17,)`` with a reference gait.  The
forward position ``root_x`` is excluded (it is in ``info["x_position"]``).
Velocities are not clipped.

| Num   | Observation                                   | Name        | Unit        |
|-------|-----------------------------------------------|-------------|-------------|
| 0     | hip height above z = 0 (world)                | root_z      | m           |
| 1     | trunk angle from vertical, + leans backward   | trunk       | rad         |
| 2     | hip angle, legs relative to trunk, + flexion  | hip         | rad         |
| 3     | shoulder angle, arms rel. trunk, + flexion    | shoulder    | rad         |
| 4-8   | velocities of root_x, root_z, trunk, hip, shoulder | qvel   | m/s, rad/s  |
| 9-14  | activations, in action order                  | act         | 0..1        |
| 15-16 | gait phase: sin, cos of 2 pi t / T_cycle (only with a reference) | phase | - |

``t`` is the gait time: 0 at the reference's crutch strike (the default
start), ``T_cycle`` the reference's cycle time.  ``env.observation_structure``
gives the sizes of the parts.

## Rewards
``reward = forward_reward + healthy_reward - effort_cost - tracking_cost``:

- *forward_reward* = ``forward_reward_weight * (1 - ((v - v*) / v*)^2)`` with
  ``v`` the mean forward hip velocity over the step, ``(x_after - x_before)/dt``,
  and ``v*`` = ``target_speed``: the weight at the target speed, 0 standing
  still or at twice the target, negative beyond (it discourages lunging falls).
- *healthy_reward* = ``healthy_reward`` on every step on which the body is
  healthy (see Termination), else 0.
- *effort_cost* = ``effort_weight * sum_i a_i^p`` with the activations ``a``
  after the step and the exponent ``p`` (2: effort, 3: fatigue): the
  integrand of the optimizer's objective (``SolveOptions.p``, ``docs/model.md`` sec. 9.2).
- *tracking_cost* = ``tracking_weight * sum((q - q_ref(t))^2)`` over
  ``q = [root_z, trunk, hip, shoulder]`` (m, rad) and the reference at the gait
  time ``t``; 0 without a reference or with ``tracking_weight = 0`` (default).

``info`` holds the terms (``reward_forward``, ``reward_survive``,
``reward_effort`` and ``reward_tracking``, the latter two negative or 0).
A non-finite state gives reward 0.

## Starting State
With a reference gait: its first node, the crutch strike ``x[0]`` = (qpos,
qvel, act), activations included (``reset(options={"phase": f})`` starts at
phase ``f`` of the cycle instead).  Without one: the MJCF keyframe ``stand``
(crutch tips and feet on the ground, zero velocity, zero activation).  Then
``U(-reset_noise_scale, reset_noise_scale)`` noise is added to qpos and qvel
(not to the activations), from the generator seeded by ``reset(seed=...)``.
The hip height is raised by the ground height at the hip's x (a raised flat
ground starts on it).  At MuJoCo's own steps (implicitfast, Euler: not BDF2,
which starts with a linearly implicit Euler step) the velocities stay half a
step behind the positions, so the velocity of this start state is moved half a step back
(by ``timestep / 2`` x its acceleration, :func:`crutchenv.model.leapfrog_start`;
a few mm/s on a gait's start): the run then follows the gait from its own
start time, without a drift in the forward position.  ``reset(options={"state":
x})`` starts at the exact 16-vector ``x = [qpos, qvel, act]``, as saved from a
running environment's ``data`` (its velocity is a step's already).

## Episode End
### Termination
The episode terminates when the body is unhealthy (if
``terminate_when_unhealthy``, the default), that is when

1. the trunk angle (qpos[2], rad) leaves ``healthy_trunk_range``
   (default (-1.2, 0.7): about 69 deg forward to 40 deg backward), or
2. the hip height above the ground under the hip leaves
   ``healthy_hip_height_range`` (default (0.6, 1.3) m x height / 1.8, the body's height);

and always when the state diverged: a qpos, qvel or act entry NaN, infinite or
beyond 1e10, or MuJoCo flagged a diverging acceleration (MuJoCo's automatic
reset is disabled so that a diverging simulation is reported, not silently
restarted; the observation and info are then made finite with ``nan_to_num``,
``info["finite"]`` is False and the reward is 0).

### Truncation
``gymnasium.make("CrutchGait-v0")`` truncates after 1000 steps (10 s at the
default 100 Hz control; about 5 cycles of the low-SCI reference gait).

## Arguments
``gymnasium.make("CrutchGait-v0", body=Body(sci="high"), reference="gait.npz", ...)`` after
``import crutchenv`` (which registers the environment), or
``gymnasium.make("crutchenv:CrutchGait-v0", ...)`` without it.

| Parameter                  | Type          | Default      | Description |
|----------------------------|---------------|--------------|-------------|
| `body`                     | Body/mapping  | `None`       | the `crutchenv.Body` (SCI level or hip strengths, mass kg, height m, crutch length m, ground, contact), a mapping of its fields (`{"sci": "high"}`), or `None`: the reference's body if a reference gait is given, else `Body()`, low SCI, 75 kg, 1.80 m, flat ground, plugin contact |
| `reference`                | Solution/path/str | `None`   | reference gait: a `Solution`, a `.npz` path, `None` (the shipped gait of `body.sci`: `crutchenv/data/low_brisk.npz` or `high_200.npz`, if it exists, else the keyframe) or `"stand"` (the keyframe) |
| `check_reference_model`    | bool          | `False`      | raise if the reference was solved with another model |
| `frame_skip`               | int           | `None`       | simulation steps per control step; default round(0.01 s / timestep): 100 Hz control |
| `timestep`                 | float         | `None`       | simulation step (s); default the model's 1 ms |
| `integrator`               | str           | `None`       | `"BDF2"` (the second-order step, a plugin), `"RK4"`, `"Euler"`, `"implicit"` or `"implicitfast"`; default BDF2 (see the simulation paragraph; `DEFAULT_PHYSICS` = `SECOND_ORDER_PHYSICS` = `{"timestep": 1e-3, "integrator": "BDF2"}`, `IMPLICITFAST_PHYSICS` = `{"timestep": 1e-3, "integrator": "implicitfast"}`, `ACCURATE_PHYSICS` = `{"timestep": 5e-5, "integrator": "Euler"}`, `FAST_PHYSICS` = `{"timestep": 2e-3, "integrator": "implicitfast"}`) |
| `target_speed`             | float         | `None`       | v* (m/s); default the reference's speed, else 0.6 |
| `forward_reward_weight`    | float         | `1`          | weight of the forward term |
| `effort_weight`            | float         | `1`          | weight of the effort term |
| `p`                        | float         | `2`          | exponent of the effort term (the optimizer's `SolveOptions.p`) |
| `healthy_reward`           | float         | `1`          | reward per healthy step |
| `tracking_weight`          | float         | `0`          | weight of the reference-tracking term (1/m^2, 1/rad^2) |
| `terminate_when_unhealthy` | bool          | `True`       | terminate when unhealthy |
| `healthy_trunk_range`      | (float, float)| `(-1.2, 0.7)`| healthy trunk angles, rad |
| `healthy_hip_height_range` | (float, float)| `None`       | healthy hip heights above ground, m; default (0.6, 1.3) x body.height / 1.8 |
| `reset_noise_scale`        | float         | `5e-3`       | half-width of the uniform reset noise (m, rad, m/s, rad/s) |
| `pushes`                   | seq of Push   | `()`         | pushes applied in every episode (`crutchenv.perturb.Push`) |
| `render_mode`              | str           | `None`       | `"rgb_array"` (headless via EGL), `"depth_array"`, `"rgbd_tuple"`, `"human"` (needs a display) |
| `render_width`, `render_height` | int      | `640`, `480` | image size, pixels |
| `camera_name`              | str           | `"side"`     | camera (the model's side view follows the body) |

## Info
``x_position`` (m), ``x_velocity`` (m/s), ``hip_height`` (m above the
ground), ``trunk_angle`` (rad), the reward terms, ``grf_foot`` and
``grf_crutch_tip`` ([Fx, Fz] ground reaction force on the body, N, from the
contact plugin: zero with ``contact="native"`` or ``"none"``; Fz at the
returned state; Fx, after a step, the friction the last physics step applied:
at BDF2 its mean over the step consistent with the step's velocity update, at
implicitfast with the implicit integrator's correction; at a state the
friction is ill-conditioned: :class:`crutchenv.contacts.StepFriction`),
``height_foot`` and ``height_crutch_tip`` (contact heights above the ground,
m, negative in contact), ``activations`` (6), ``time`` (s since reset),
``phase`` (gait phase 0..1, None without a reference) and ``finite`` (False
when the state diverged).

## Version History
* v0: initial version; the default control period 10 ms; ``timestep`` and
  ``integrator`` arguments; the default reference is ``crutchenv/data/<sci>.npz``.
  The model's step was 0.05 ms semi-implicit Euler, then 1 ms implicitfast with
  the friction integrated implicitly; it is now 1 ms BDF2 (same dynamics, same
  observation and action spaces).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import gymnasium
import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

from . import model as _model
from . import references as _references
from .perturb import Push, ground_height, resolve_push
from .registration import ENV_ID, register_envs
from .bdf2 import SECOND_ORDER
from .body import Body
from .solution import Solution, SolutionError
from .state import ACT, NA, NQ, NV, NX, QPOS, QVEL, get_state, set_state

CONTROL_PERIOD = 0.01        # s, the default control period (100 Hz)
INTEGRATORS = {"RK4": mujoco.mjtIntegrator.mjINT_RK4,
               "Euler": mujoco.mjtIntegrator.mjINT_EULER,
               "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
               "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}
# simulation settings (see the simulation paragraph of the module docstring)
DEFAULT_PHYSICS = {"timestep": 1e-3, "integrator": SECOND_ORDER}   # BDF2 in mj_step
SECOND_ORDER_PHYSICS = DEFAULT_PHYSICS          # its name before it became the default
IMPLICITFAST_PHYSICS = {"timestep": 1e-3, "integrator": "implicitfast"}  # the MJCF's own
ACCURATE_PHYSICS = {"timestep": 5e-5, "integrator": "Euler"}   # explicit, ~20x slower
FAST_PHYSICS = {"timestep": 2e-3, "integrator": "implicitfast"}     # ~2x faster, coarser
DEFAULT_SPEED = 0.6          # m/s, the assumed speed of docs/model.md sec. 9.3

_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)
_NO_EXCITATION, _FULL_EXCITATION = np.zeros(NA), np.ones(NA)     # the actions' bounds
# the state [qpos, qvel, act] as one mj_getState call writes it
_STATE_SIG = int(mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL
                 | mujoco.mjtState.mjSTATE_ACT)


def default_reference_path(sci: str = "low") -> Path | None:
    """The packaged default reference gait for an SCI level if it is shipped
    (``crutchenv/data/low_brisk.npz``, ``high_200.npz``: ``ENV_REFERENCES``); None
    if that file does not exist or ``sci`` is not a reference case
    (``load_model`` then reports the bad ``sci``)."""
    if sci not in _references.ENV_REFERENCES:
        return None
    path = _references.reference_path(_references.ENV_REFERENCES[sci])
    return path if path.is_file() else None


def _is_stand(reference) -> bool:
    return isinstance(reference, str) and reference == "stand"


def load_reference(reference, sci: str = "low") -> Solution | None:
    """A reference gait from the ``reference`` argument of :class:`CrutchGaitEnv`:
    a Solution, a path to a solution ``.npz``, ``None`` (the packaged default
    for ``sci`` if there is one) or ``"stand"`` (no reference: the keyframe)."""
    if _is_stand(reference):
        return None
    if reference is None:
        path = default_reference_path(sci)
        return Solution.load(path) if path is not None else None
    if isinstance(reference, Solution):
        return reference
    if isinstance(reference, (str, os.PathLike)):
        return Solution.load(reference)
    raise ValueError(f"reference must be a Solution, a path to a solution .npz, None or "
                     f"'stand', got {type(reference).__name__}")


def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _range(name: str, value) -> tuple[float, float]:
    try:
        lo, hi = (_finite(name, v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high) of numbers, got {value!r}") from None
    if not lo < hi:
        raise ValueError(f"{name} must have low < high, got {value!r}")
    return lo, hi


class CrutchGaitEnv(MujocoEnv, utils.EzPickle):
    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}

    def __init__(
        self,
        body: Body | dict | None = None,
        reference=None,
        check_reference_model: bool = False,
        frame_skip: int | None = None,
        target_speed: float | None = None,
        forward_reward_weight: float = 1.0,
        effort_weight: float = 1.0,
        p: float = 2.0,
        healthy_reward: float = 1.0,
        tracking_weight: float = 0.0,
        terminate_when_unhealthy: bool = True,
        healthy_trunk_range: tuple[float, float] = (-1.2, 0.7),
        healthy_hip_height_range: tuple[float, float] | None = None,
        reset_noise_scale: float = 5e-3,
        pushes=(),
        render_mode: str | None = None,
        render_width: int = 640,
        render_height: int = 480,
        camera_name: str | None = "side",
        timestep: float | None = None,
        integrator: str | None = None,
    ):
        utils.EzPickle.__init__(
            self, body, reference, check_reference_model, frame_skip, target_speed,
            forward_reward_weight, effort_weight, p, healthy_reward,
            tracking_weight, terminate_when_unhealthy, healthy_trunk_range,
            healthy_hip_height_range, reset_noise_scale, pushes, render_mode,
            render_width, render_height, camera_name, timestep, integrator)
        if timestep is not None:
            timestep = _finite("timestep", timestep)
            if not 0 < timestep <= 0.01:
                raise ValueError(f"timestep must be in (0, 0.01] s, got {timestep!r}")
        if integrator is not None and integrator not in (*INTEGRATORS, SECOND_ORDER):
            raise ValueError(f"integrator must be one of "
                             f"{sorted([*INTEGRATORS, SECOND_ORDER])} or None, "
                             f"got {integrator!r}")
        self._physics = (timestep, integrator)
        if frame_skip is not None and (int(frame_skip) != frame_skip or frame_skip < 1):
            raise ValueError(f"frame_skip must be a whole number >= 1, got {frame_skip!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} "
                             f"or None, got {render_mode!r}")
        if body is None and reference is not None and not _is_stand(reference):
            self._reference = load_reference(reference)
            self.body = self._reference.body       # the body the gait was solved for
        else:
            self.body = Body.of(body)
            self._reference = load_reference(reference, self.body.sci)
        self._forward_reward_weight = _finite("forward_reward_weight", forward_reward_weight)
        self._effort_weight = _finite("effort_weight", effort_weight)
        self._p = _finite("p", p)
        if self._p <= 0:
            raise ValueError(f"p must be > 0, got {p!r}")
        self._healthy_reward = _finite("healthy_reward", healthy_reward)
        self._tracking_weight = _finite("tracking_weight", tracking_weight)
        self._terminate_when_unhealthy = bool(terminate_when_unhealthy)
        self._healthy_trunk_range = _range("healthy_trunk_range", healthy_trunk_range)
        s_len = self.body.scale
        self._healthy_hip_height_range = (
            (0.6 * s_len, 1.3 * s_len) if healthy_hip_height_range is None
            else _range("healthy_hip_height_range", healthy_hip_height_range))
        self._reset_noise_scale = _finite("reset_noise_scale", reset_noise_scale)
        if self._reset_noise_scale < 0:
            raise ValueError(f"reset_noise_scale must be >= 0, got {reset_noise_scale!r}")
        if target_speed is None:
            target_speed = self._reference.speed if self._reference is not None else DEFAULT_SPEED
        self._target_speed = _finite("target_speed", target_speed)
        if self._target_speed <= 0:
            raise ValueError(f"target_speed must be > 0 m/s, got {target_speed!r}")

        self._built = self._build_model(int(render_width), int(render_height))
        if frame_skip is None:     # 100 Hz control
            frame_skip = max(1, int(round(CONTROL_PERIOD / self._built.opt.timestep)))
        MujocoEnv.__init__(self, str(_model.mjcf_path()), int(frame_skip),
                           observation_space=None, render_mode=render_mode,
                           width=int(render_width), height=int(render_height),
                           camera_name=camera_name)
        self.metadata = {"render_modes": list(CrutchGaitEnv.metadata["render_modes"]),
                         "render_fps": int(np.round(1.0 / self.dt))}
        self._setup_model_constants()
        if check_reference_model and self._reference is not None:
            self._reference.check_model(_model.model_parameters(self.model))
        n_phase = 2 if self._reference is not None else 0
        self.observation_structure = {"skipped_qpos": 1, "qpos": NQ - 1, "qvel": NV,
                                      "act": NA, "phase": n_phase}
        self.observation_space = Box(low=-np.inf, high=np.inf,
                                     shape=(NQ - 1 + NV + NA + n_phase,), dtype=np.float64)
        self._default_pushes = self._check_pushes(pushes)
        self._schedule: list[tuple[int, int, int, np.ndarray]] = []
        self._substep = 0
        self._t0 = 0.0
        self.pushes: tuple[Push, ...] = ()

    # ------------------------------------------------------------------ model

    def _build_model(self, width: int, height: int) -> mujoco.MjModel:
        """The model from :func:`crutchenv.load_model` (plugins, MjSpec edits),
        with the ``timestep`` and ``integrator`` arguments applied and MuJoCo's
        automatic reset on divergence disabled."""
        timestep, integrator = self._physics
        second_order = None if integrator is None else integrator == SECOND_ORDER
        model = _model.load_model(self.body, second_order=second_order)
        if timestep is not None:
            model.opt.timestep = timestep
        if integrator in INTEGRATORS:
            model.opt.integrator = INTEGRATORS[integrator]
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        return model

    def _set_action_space(self) -> Box:
        """Box(0, 1, (6,)): the excitations only (``ctrl[:6]``), not the
        friction helpers that the contact plugin drives (``ctrl[6:]``)."""
        self.action_space = Box(low=0.0, high=1.0, shape=(NA,), dtype=np.float32)
        return self.action_space

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """The model built in ``__init__`` (see :meth:`_build_model`) and its data."""
        model, self._built = self._built, None
        self._options = model.opt      # for dt (each model.opt makes a new wrapper)
        return model, mujoco.MjData(model)

    def _setup_model_constants(self) -> None:
        """Cache what every step needs: plugin-state addresses, ground, start."""
        m = self.model
        n_exc = _model.n_excitations(m)
        if m.nq != NQ or m.nv != NV or m.na != NA or n_exc != NA:
            raise ValueError(f"CrutchGaitEnv needs the 5-DOF, 6-excitation crutch-gait model, "
                             f"got nq={m.nq} nv={m.nv} na={m.na} excitations={n_exc}")
        contact = _model.contact_parameters(m)
        layout = _model.plugin_state_layout(m)
        # per site: the outputs' names, the plugin_state indices of [Fx, Fy] at the
        # state and of [the step's friction, Fy], and that of the height
        self._contact_layout = tuple(
            (f"grf_{s}", np.array([layout[f"grf_{s}"].start, layout[f"grf_{s}"].start + 1]),
             np.array([layout[f"step_friction_{s}"], layout[f"grf_{s}"].start + 1]),
             f"height_{s}", layout[f"height_{s}"])
            for s in contact["sites"])
        self._stepped = False          # a physics step since the reset
        # scratch data for the half-step start of a reset (made once: with the
        # plugins a new MjData costs about 0.5 ms, several resets' worth)
        self._scratch = mujoco.MjData(m)
        self.ground_x = np.asarray(contact["ground_x"], dtype=float)
        self.ground_z = np.asarray(contact["ground_z"], dtype=float)
        self._flat_ground = float(self.ground_z[0]) if self.ground_x.size == 0 else None
        self.total_mass = float(np.sum(m.body_mass))
        key = m.key("stand")
        self._stand_state = np.concatenate([key.qpos, np.zeros(NV), np.zeros(NA)])
        self._cycle_time = self._reference.cycle_time if self._reference is not None else None
        # what every step reads, made once: a buffer for [qpos, qvel, act] and the
        # phase's (sin, cos), and MuJoCo's warning counters (MjData's arrays are
        # views into its memory, valid for the environment's lifetime)
        self._obs_buffer = np.zeros(NX + 2)
        self._state_view = self._obs_buffer[:NX]
        self._warnings = self.data.warning.number
        d = self.data
        self._qpos, self._act, self._plugin_state = d.qpos, d.act, d.plugin_state
        self._excitations = d.ctrl[:NA]

    # ------------------------------------------------------------------ reference

    @property
    def reference(self) -> Solution | None:
        """The reference gait, or None (keyframe start, no phase)."""
        return self._reference

    @property
    def cycle_time(self) -> float | None:
        """The reference gait's cycle time (s), or None."""
        return self._cycle_time

    @property
    def target_speed(self) -> float:
        """v* of the forward reward (m/s)."""
        return self._target_speed

    @property
    def dt(self) -> float:
        """The control step (s): the physics step times ``frame_skip`` (as
        ``MujocoEnv.dt``, read through a kept reference to the model's options)."""
        return self._options.timestep * self.frame_skip

    @property
    def gait_time(self) -> float:
        """Time on the reference gait's clock (s): the start phase times the cycle
        time plus the time since the reset."""
        return self._t0 + float(self.data.time)

    @property
    def phase(self) -> float | None:
        """Gait phase 0..1 (0 = crutch strike), or None without a reference."""
        if self._cycle_time is None:
            return None
        return (self.gait_time / self._cycle_time) % 1.0

    def reference_state(self, t: float) -> np.ndarray | None:
        """Reference state [qpos, qvel, act] (16,) at gait time ``t`` (s), linear
        between nodes; root_x continues over cycles (+ one stride per cycle).
        None without a reference."""
        if self._reference is None:
            return None
        return self._reference.state_at(float(t))

    def reference_control(self, t: float) -> np.ndarray | None:
        """Reference excitations (6,) at gait time ``t`` (s), or None."""
        if self._reference is None:
            return None
        return self._reference.control_at(float(t))

    # ------------------------------------------------------------------ pushes

    def _check_pushes(self, pushes) -> tuple[Push, ...]:
        if pushes is None:
            return ()
        if isinstance(pushes, Push):
            pushes = (pushes,)
        out = []
        for p in pushes:
            if isinstance(p, dict):
                p = Push(**p)
            if not isinstance(p, Push):
                raise ValueError(f"pushes must be Push objects (crutchenv.perturb.Push) "
                                 f"or dicts of their fields, got {type(p).__name__}")
            if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, p.body) < 1:
                raise ValueError(f"Push.body {p.body!r} is not a body of the model "
                                 f"(trunk, legs, arms)")
            if p.phase is not None and self._cycle_time is None:
                raise ValueError("Push(phase=...) needs a reference gait; use Push(time=...)")
            out.append(p)
        return tuple(out)

    def set_pushes(self, pushes) -> None:
        """Schedule ``pushes`` (Push objects, or dicts of their fields) for the
        current episode, timed from its reset; replaces any scheduled before."""
        pushes = self._check_pushes(pushes)
        h = float(self.model.opt.timestep)
        start_phase = self._t0 / self._cycle_time if self._cycle_time else 0.0
        sched = []
        for p in pushes:
            first, end, force = resolve_push(p, h, self._cycle_time, start_phase)
            body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, p.body)
            sched.append((first, end, body, force))
        self._schedule = sched
        self.pushes = pushes

    def _forces_at(self, k: int) -> dict[int, np.ndarray]:
        """{body: total push force} active at simulation step k."""
        out: dict[int, np.ndarray] = {}
        for first, end, body, force in self._schedule:
            if first <= k < end:
                out[body] = out.get(body, 0.0) + force
        return out

    # ------------------------------------------------------------------ simulation

    def check_action(self, action) -> np.ndarray:
        """The action as float64 (6,), clipped to 0..1; ValueError if it has the
        wrong shape or is not finite."""
        a = np.array(action, dtype=np.float64)
        if a.shape != (NA,):
            raise ValueError(f"action must have shape ({NA},) (one excitation per "
                             f"actuator), got {a.shape}")
        if not math.isfinite(float(a.dot(a))) and not np.isfinite(a).all():
            raise ValueError(f"action must be finite (excitations 0..1), got {a.tolist()}")
        np.maximum(a, _NO_EXCITATION, out=a)
        return np.minimum(a, _FULL_EXCITATION, out=a)

    def _step_mujoco_simulation(self, ctrl, n_frames: int) -> None:
        """Hold the excitations ``ctrl`` (6) for ``n_frames`` steps, applying
        scheduled pushes, then ``mj_forward`` so that forces and sites belong to
        the returned state.  Only ``ctrl[:6]`` is written: the contact plugin sets
        the friction helpers' ``ctrl[6:]`` in every step."""
        m, d = self.model, self.data
        self._excitations[:] = ctrl
        k0, k1 = self._substep, self._substep + n_frames
        active = [s for s in self._schedule if s[0] < k1 and s[1] > k0]
        if not active:
            mujoco.mj_step(m, d, nstep=n_frames)
        else:
            cuts = sorted({k0, k1} | {c for s in active for c in s[:2] if k0 < c < k1})
            for a, b in zip(cuts[:-1], cuts[1:]):
                d.xfrc_applied[:] = 0.0
                for body, force in self._forces_at(a).items():
                    d.xfrc_applied[body, :3] = force
                mujoco.mj_step(m, d, nstep=b - a)
            d.xfrc_applied[:] = 0.0
        self._substep = k1
        self._stepped = True
        mujoco.mj_forward(m, d)

    def _state_is_finite(self, obs: np.ndarray | None = None) -> bool:
        """True if the state is finite and not diverging: every qpos, qvel and act
        below 1e10 in magnitude (MuJoCo's own divergence bound), and no diverging
        acceleration flagged by MuJoCo since the reset.  ``obs``: the current
        observation, if computed already (it holds all of them except root_x)."""
        if obs is None:
            obs = self._obs_parts()
        return (float(obs.dot(obs)) < 1e20 and abs(float(self._qpos[0])) < 1e10
                and not self._warnings[_BADQACC])

    def ground_height(self, x):
        """Ground height (m) at horizontal position(s) x (m), as the contact law sees it."""
        if self._flat_ground is not None and isinstance(x, float):
            return self._flat_ground
        return ground_height(self.ground_x, self.ground_z, x)

    @property
    def hip_height(self) -> float:
        """Hip height above the ground under the hip (m)."""
        q = self._qpos
        return float(q[1]) - self.ground_height(float(q[0]))

    @property
    def is_healthy(self) -> bool:
        """Trunk angle and hip height inside their healthy ranges."""
        trunk = float(self._qpos[2])
        z = self.hip_height
        lo, hi = self._healthy_trunk_range
        zlo, zhi = self._healthy_hip_height_range
        return lo < trunk < hi and zlo < z < zhi

    def full_state(self) -> np.ndarray:
        """The state [qpos, qvel, act] (16,), a copy (:mod:`crutchenv.state`)."""
        return get_state(self.data)

    def com_velocity(self) -> np.ndarray:
        """Whole-body centre-of-mass velocity [vx, vz] (m/s)."""
        mujoco.mj_subtreeVel(self.model, self.data)
        v = self.data.subtree_linvel[1]
        return np.array([v[0], v[2]])

    def contact_outputs(self) -> dict[str, np.ndarray | float]:
        """``grf_<site>`` = [Fx, Fz] (N, on the body) and ``height_<site>`` (m) of
        the foot and the crutch tip at the current state (as ``plugin_outputs``)."""
        return self._add_contact_outputs({}, step_friction=False)

    def _add_contact_outputs(self, out: dict, step_friction: bool) -> dict:
        """Write :meth:`contact_outputs` into ``out``; with ``step_friction`` Fx is
        the friction the last step applied (the plugin's record) instead."""
        st = self._plugin_state
        for grf, at_state, after_step, height, i in self._contact_layout:
            out[grf] = st[after_step if step_friction else at_state]     # a new array
            out[height] = st.item(i)
        return out

    # ------------------------------------------------------------------ gym API

    def _obs_parts(self) -> np.ndarray:
        """The observation, not yet made finite: [qpos[1:], qvel, act] and, with a
        reference, the phase's (sin, cos); a new array."""
        buf = self._obs_buffer
        mujoco.mj_getState(self.model, self.data, self._state_view, _STATE_SIG)
        if self._cycle_time is None:
            return buf[1:NX].copy()
        angle = 2.0 * math.pi * self.gait_time / self._cycle_time
        buf[NX] = math.sin(angle)
        buf[NX + 1] = math.cos(angle)
        return buf[1:].copy()

    def _get_obs(self) -> np.ndarray:
        """The observation; NaN/inf entries (a diverged state) become 0/+-1e10."""
        obs = self._obs_parts()
        if not math.isfinite(float(obs.sum())):
            obs = np.nan_to_num(obs, nan=0.0, posinf=1e10, neginf=-1e10)
        return obs

    def _get_rew(self, x_velocity: float, healthy: bool) -> tuple[float, dict]:
        v = self._target_speed
        forward = self._forward_reward_weight * (1.0 - ((x_velocity - v) / v) ** 2)
        survive = self._healthy_reward if healthy else 0.0
        act = self._act
        p = self._p
        effort = self._effort_weight * float(
            np.dot(act, act) if p == 2.0 else np.sum(np.abs(act) ** p))
        tracking = 0.0
        if self._tracking_weight and self._reference is not None:
            err = self._qpos[1:] - self.reference_state(self.gait_time)[1:NQ]
            tracking = self._tracking_weight * float(np.dot(err, err))
        reward = forward + survive - effort - tracking
        return reward, {"reward_forward": forward, "reward_survive": survive,
                        "reward_effort": -effort, "reward_tracking": -tracking}

    def _get_info(self, x_velocity: float, finite: bool) -> dict:
        q = self._qpos
        info = {"x_position": float(q[0]), "x_velocity": x_velocity,
                "hip_height": self.hip_height, "trunk_angle": float(q[2]),
                "time": float(self.data.time), "phase": self.phase,
                "activations": self._act.copy(), "finite": finite}
        # after a step, the friction it applied
        return self._add_contact_outputs(info, step_friction=self._stepped)

    def step(self, action):
        ctrl = self.check_action(action)
        x_before = float(self._qpos[0])
        self._step_mujoco_simulation(ctrl, self.frame_skip)
        obs = self._obs_parts()
        finite = self._state_is_finite(obs)
        if not finite:
            obs = np.nan_to_num(obs, nan=0.0, posinf=1e10, neginf=-1e10)
        if finite:
            x_velocity = (float(self._qpos[0]) - x_before) / self.dt
            healthy = self.is_healthy
            reward, terms = self._get_rew(x_velocity, healthy)
        else:
            x_velocity, healthy, reward = 0.0, False, 0.0
            terms = dict.fromkeys(("reward_forward", "reward_survive", "reward_effort",
                                   "reward_tracking"), 0.0)
        terminated = (not finite) or (self._terminate_when_unhealthy and not healthy)
        info = self._get_info(x_velocity, finite)
        info.update(terms)
        if not finite:
            info = {k: (np.nan_to_num(v) if isinstance(v, (float, np.ndarray)) else v)
                    for k, v in info.items()}
        if self.render_mode == "human":
            self.render()
        # truncation is the TimeLimit wrapper's (max_episode_steps at registration)
        return obs, float(reward), bool(terminated), False, info

    def _start_state(self, options: dict) -> np.ndarray:
        """The 16-vector to reset to (noise added here, except for options['state'])."""
        phase = options.get("phase", 0.0)
        phase = _finite("options['phase']", phase) % 1.0 if phase is not None else 0.0
        if phase and self._reference is None:
            raise ValueError("reset(options={'phase': ...}) needs a reference gait")
        self._t0 = phase * self._cycle_time if self._reference is not None else 0.0
        if options.get("state") is not None:
            x = np.array(options["state"], dtype=float).ravel()
            if x.shape != (NX,) or not np.isfinite(x).all():
                raise ValueError("reset(options={'state': x}) needs a finite 16-vector "
                                 "[qpos, qvel, act]")
            return x
        x = (self.reference_state(self._t0) if self._reference is not None
             else self._stand_state.copy())
        x[1] += self.ground_height(float(x[0]))
        s = self._reset_noise_scale
        x[QPOS] += self.np_random.uniform(low=-s, high=s, size=NQ)
        x[QVEL] += self.np_random.uniform(low=-s, high=s, size=NV)
        return x

    def _set_full_state(self, x: np.ndarray) -> None:
        """Set qpos, qvel and act (clipped to 0..1) and recompute (mj_forward)."""
        x = np.array(x, dtype=float)
        x[ACT] = np.clip(x[ACT], 0.0, 1.0)
        set_state(self.data, x)
        mujoco.mj_forward(self.model, self.data)

    def reset_model(self) -> np.ndarray:
        """Reset to the start state with noise (see Starting State); the
        observation."""
        self._set_full_state(self._start_state({}))
        _model.leapfrog_start(self.model, self.data, self._scratch)
        return self._get_obs()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset; ``options`` may hold ``pushes`` (this episode's pushes instead of
        the constructor's), ``phase`` (start at that phase of the reference) and
        ``state`` (start at that exact [qpos, qvel, act])."""
        gymnasium.Env.reset(self, seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"pushes", "phase", "state"}
        if unknown:
            raise ValueError(f"reset options {sorted(unknown)} are unknown; known: "
                             f"'pushes', 'phase', 'state'")
        mujoco.mj_resetData(self.model, self.data)
        self._substep = 0
        self._stepped = False
        self._set_full_state(self._start_state(options))
        if options.get("state") is None:      # a state of the continuous model
            _model.leapfrog_start(self.model, self.data, self._scratch)
        self.set_pushes(options.get("pushes", self._default_pushes))
        obs = self._get_obs()
        info = self._get_reset_info()
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _get_reset_info(self) -> dict:
        return self._get_info(0.0, self._state_is_finite())


CrutchGaitEnv.__doc__ = __doc__


__all__ = ["CrutchGaitEnv", "ENV_ID", "register_envs", "load_reference",
           "default_reference_path", "SolutionError", "ACCURATE_PHYSICS", "DEFAULT_PHYSICS",
           "FAST_PHYSICS", "SECOND_ORDER_PHYSICS", "IMPLICITFAST_PHYSICS", "INTEGRATORS", "SECOND_ORDER",
           "CONTROL_PERIOD"]
