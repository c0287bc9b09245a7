"""The second-order step: linearly implicit BDF2 inside ``mj_step``, blended
with the trapezoidal rule at equal steps.

``crutchenv.load_model(..., second_order=True)`` (and the environment's
``integrator="BDF2"``, ``crutchenv.env.SECOND_ORDER_PHYSICS``) adds the
``crutchgait.bdf2`` plugin instance (``crutchenv/plugins/bdf2.c``) to the model:
after MuJoCo's Euler step it replaces ``qpos``, ``qvel`` and ``act`` by a
linearly implicit two-step step of the whole ODE, so ``mj_step``,
``mujoco.rollout`` and the viewer all take it.  At a step as long as the last
it is ``(1 - BLEND)`` BDF2 ``+ BLEND`` trapezoid (second order; its error
constant, ``1/3 - BLEND/4``, about half of BDF2's at ``BLEND = 0.7``); where the
step changes, variable-step BDF2 ("BDF2" names the step in the API:
``integrator="BDF2"``).  The forces stay the other plugins'; the Jacobian the
step needs comes from the model's analytic derivatives:

- ``R_y = d(M qdd + c - tau) / dy`` at ``qdd = qacc`` (nv x nx; N or N m per
  unit of the state ``y = (qpos, qvel, act)``), and
- ``D``, the diagonal of ``d act_dot / d act`` (na, 1/s; each activation's
  dynamics are its own, which :func:`derivatives_function` checks),

the CasADi model's (``optimize.dynamics``, built from the compiled MuJoCo
model), generated as C by CasADi and compiled into a small shared library the
plugin loads (config ``library``).  The library is cached beside the plugin
library, keyed by a hash of its source, so each body compiles once (about
0.5 s); within a process a model seen before is looked up by its own hash.  The header of ``crutchenv/plugins/bdf2.c`` has the rest of the step:
variable step lengths, restarts, the activations' Euler step where the
excitations change, the friction's solve at the step's end and the friction record
(:func:`step_friction` here).  Why a second-order step and what it measures:
README, "Physics step".
"""

from __future__ import annotations

import hashlib
import subprocess
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from . import plugins
from .atomic import replacing

SECOND_ORDER = "BDF2"        # the step's name among the integrators (env, replay)
PLUGIN = "crutchgait.bdf2"
INSTANCE = "bdf2_step"
FUNCTION = "bdf2_derivatives"
MAX_STEP_RATIO = 2.4         # a step longer than this x the last restarts (BDF2_MAX_RATIO)
BLEND = 0.7                  # the trapezoid's share of an equal step (BDF2_BLEND)


def derivatives_function(model: mujoco.MjModel):
    """The CasADi function ``[y, qdd, u] -> [R, D]`` of the module docstring
    (``u``: the excitations, ``ctrl[:n_excitations]``; R dense, D the
    diagonal).  ValueError if ``d act_dot / d act`` is not structurally
    diagonal (an activation whose rate depends on another's): the step
    divides by its diagonal.

    The one import of ``optimize`` below the CLI (README, "For developers"): the
    step's derivatives are the CasADi model's, built from the compiled model,
    when a model asks for the step."""
    import casadi as ca

    from optimize.dynamics import model_functions

    mf = model_functions(model)
    y, qdd = ca.SX.sym("y", mf.nx), ca.SX.sym("qdd", mf.nv)
    u = ca.SX.sym("u", mf.nu)
    act = y[mf.nq + mf.nv:]
    residual = mf.implicit_residual(y, qdd)
    rates = ca.jacobian(mf.act_dot(act, u), act)
    if not rates.sparsity().is_diag():
        raise ValueError("the second-order step needs each activation's rate to depend on "
                         "its own activation only (d act_dot / d act diagonal)")
    return ca.Function(FUNCTION, [y, qdd, u],
                       [ca.densify(ca.jacobian(residual, y)), ca.densify(ca.diag(rates))],
                       ["y", "qdd", "u"], ["R", "D"])


def generated_source(model: mujoco.MjModel) -> str:
    """The C source CasADi generates for :func:`derivatives_function`."""
    import casadi as ca

    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator(f"{FUNCTION}.c")
        generator.add(derivatives_function(model))
        generator.generate(f"{tmp}/")
        return Path(tmp, f"{FUNCTION}.c").read_text()


_LIBRARIES: dict[str, Path] = {}      # this process's: compiled model's hash -> library


def _model_key(model: mujoco.MjModel) -> str:
    """A hash of the compiled model (its MJB bytes; about 0.1 ms)."""
    buffer = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return hashlib.sha256(buffer.tobytes()).hexdigest()


def derivatives_library(model: mujoco.MjModel) -> Path:
    """The compiled derivatives of ``model`` (a cached shared library).
    ValueError if the CasADi model does not cover ``model`` (e.g.
    ``contact="native"``), with the reason.  Within a process a model already
    seen is looked up by its hash, without generating the code again (which
    takes about 70 ms: the environment is built once per battery trial)."""
    key = _model_key(model)
    if key not in _LIBRARIES:
        _LIBRARIES[key] = _build_library(model)
    return _LIBRARIES[key]


def _build_library(model: mujoco.MjModel) -> Path:
    """Generate the derivatives' C and compile it, unless the disk cache has
    the library of that source already."""
    try:
        source = generated_source(model)
    except ValueError as err:
        raise ValueError(f"the second-order step takes its derivatives from the CasADi "
                         f"model, which does not cover this one: {err}") from None
    key = hashlib.sha256(source.encode()).hexdigest()[:16]
    target = plugins.cache_dir() / "bdf2" / f"{FUNCTION}-{key}.so"
    if target.exists():
        return target
    compiler = plugins.find_compiler()
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp, f"{FUNCTION}.c")
        c_file.write_text(source)
        with replacing(target) as out:
            built = subprocess.run([compiler, "-shared", "-fPIC", "-O2", str(c_file), "-lm",
                                    "-o", str(out)], capture_output=True, text=True)
            if built.returncode != 0:
                raise plugins.PluginError(
                    f"compiling the BDF2 step's derivatives failed ({compiler}, exit "
                    f"{built.returncode}):\n{built.stderr.strip()}")
    return target


def add_step(spec: mujoco.MjSpec, library: str | Path, excitations: int) -> None:
    """Add the BDF2 step to ``spec`` (in place) and set its integrator to Euler,
    whose result the step replaces.  ``library``: :func:`derivatives_library`
    of the model ``spec`` compiles to; ``excitations``: its number of
    excitations (``ctrl[:excitations]``; ``crutchenv.model.n_excitations``)."""
    spec.activate_plugin(PLUGIN)
    plugin = spec.add_plugin()
    plugin.name = INSTANCE
    plugin.plugin_name = PLUGIN
    plugin.config = {"library": str(library), "excitations": str(int(excitations))}
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER


def step_friction(fx, steps, max_ratio: float = MAX_STEP_RATIO,
                  blend: float = BLEND) -> np.ndarray:
    """The friction each step of a run applied, as the plugin records it
    (``crutchenv.contacts.StepFriction``), from the friction at the run's
    states: ``fx`` (M, nsite) N at the M states of a run started afresh,
    ``steps`` (M - 1,) their step lengths (s).  The mean over step n
    consistent with the step's velocity update: at a step as long as the last,
    the blend's ``mean_n = a0/a2 mean_{n-1} + b2/a2 fx[n+1] + b1/a2 fx[n]``
    (``a2 = 3/2 - blend/2``, ``a0 = (1 - blend)/2``, ``b2 = 1 - blend/2``, ``b1
    = blend/2``; blend 0: BDF2's 1/3 and 2/3); where the step changes, BDF2's
    ``w/(1+2w) mean_{n-1} + (1+w)/(1+2w) fx[n+1]`` (w the ratio of the step to
    the last); the first step, and one more than ``max_ratio`` times the last,
    ``fx[n+1]``.  Returns (M - 1, nsite)."""
    fx = np.asarray(fx, dtype=float)
    steps = np.asarray(steps, dtype=float)
    out = np.empty((len(steps), fx.shape[1]))
    a2, a0, b2, b1 = 1.5 - blend / 2, (1 - blend) / 2, 1 - blend / 2, blend / 2
    for n, h in enumerate(steps):
        w = h / steps[n - 1] if n > 0 else 0.0
        if n == 0 or w > max_ratio:
            out[n] = fx[n + 1]
        elif w == 1.0:
            out[n] = (a0 * out[n - 1] + b2 * fx[n + 1] + b1 * fx[n]) / a2
        else:
            out[n] = (w * out[n - 1] + (1 + w) * fx[n + 1]) / (1 + 2 * w)
    return out


def has_step(model: mujoco.MjModel) -> bool:
    """Whether ``model`` steps with the BDF2 plugin."""
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PLUGIN, INSTANCE) >= 0
