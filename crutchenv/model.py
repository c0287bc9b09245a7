"""The crutch-gait MuJoCo model: loading, variants and parameters.

``mjcf/crutch_gait.xml`` is the single source of truth for the body and every
force-law parameter.  :func:`load_model` compiles it, after editing it with
``mujoco.MjSpec`` for the SCI level, the body size, the crutch length, the
ground and the contact model.  :func:`model_parameters` reads every parameter
back from a *compiled* model; the CasADi side and the solution files use it.

Units: SI (m, kg, s, N, N m) and radians unless a name says ``_deg``.

The step.  :func:`load_model` adds, by default, the second-order step
(linearly implicit BDF2 blended with the trapezoidal rule, inside ``mj_step``,
:mod:`crutchenv.bdf2`);
``second_order=False`` keeps the MJCF's own 1 ms implicitfast.

Controls.  The six excitations are ``ctrl[:6]`` (:data:`ACTUATORS`, 0..1).  At
the MJCF's own step the model has ``nu = 10`` actuators: after the excitations,
four *friction helper* actuators (two per contact site, :func:`friction_helpers`)
whose ``ctrl`` the contact plugin writes in every evaluation: they add no force
but hand the friction's velocity derivative to MuJoCo's implicit integrator
(see ``crutchenv/plugins/contact.c``); the BDF2 model has none.  Set excitations
with ``data.ctrl[:6] = u`` (:func:`n_excitations`); whatever is written to
``ctrl[6:]`` is overwritten.  :func:`model_parameters` leaves the helpers (and
their world refsite) out, so it is the same for both.

Starting a run.  A state of the continuous model (a gait's node) starts MuJoCo's
semi-implicit stepping with its velocity moved half a step back
(:func:`leapfrog_start`); the environment's reset and the replay do this (BDF2
starts at the state itself).
"""

from __future__ import annotations

import weakref
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from . import bdf2, plugins
from .body import CONTACT_MODES, MUSCLES, REFERENCE_HEIGHT, REFERENCE_MASS, Body, _ground_config

JOINTS = ("root_x", "root_z", "trunk", "hip", "shoulder")
SHOULDER_ACTUATORS = ("shoulder_flexors", "shoulder_extensors")
ACTUATORS = MUSCLES + SHOULDER_ACTUATORS
SITES = ("foot", "crutch_tip")
CONTACT_INSTANCE = "ground_contact"
CONTACT_NSTATE = 7      # plugin_state per contact site: Fx, Fy, height, step friction,
                        # dFy/dy, dFy/dyd, ground slope (crutchenv/plugins/common.h)
PASSIVE_INSTANCE = "joint_passive"


def mjcf_path() -> Path:
    """Path of the packaged ``crutch_gait.xml``."""
    return Path(str(resources.files("crutchgait_mjcf").joinpath("crutch_gait.xml")))


# ----------------------------------------------------------------------------- editing

def _scale_body(spec: mujoco.MjSpec, s_len: float, s_mass: float) -> None:
    """Scale lengths by s_len and masses by s_mass (inertias by s_mass*s_len^2)."""
    for body in spec.bodies:
        if body.name == "world":
            continue
        body.pos = np.asarray(body.pos) * s_len
        body.ipos = np.asarray(body.ipos) * s_len
        body.mass = body.mass * s_mass
        body.inertia = np.asarray(body.inertia) * s_mass * s_len**2
    for geom in spec.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        geom.pos = np.asarray(geom.pos) * s_len
        geom.fromto = np.asarray(geom.fromto) * s_len
        geom.size = np.asarray(geom.size) * s_len
    for site in spec.sites:
        site.pos = np.asarray(site.pos) * s_len
    for joint in spec.joints:
        joint.pos = np.asarray(joint.pos) * s_len
        if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            joint.ref = joint.ref * s_len
    for cam in spec.cameras:
        cam.pos = np.asarray(cam.pos) * s_len
    slides = [i for i, name in enumerate(JOINTS) if name.startswith("root_")]
    for key in spec.keys:
        qpos = np.asarray(key.qpos, dtype=float)
        qpos[slides] *= s_len
        key.qpos = qpos


def _set_crutch_length(spec: mujoco.MjSpec, length: float) -> None:
    """Move the crutch tip to `length` m from the shoulder (mass properties kept)."""
    spec.site("crutch_tip").pos = [0.0, 0.0, -length]
    crutch = spec.geom("crutch")
    fromto = np.asarray(crutch.fromto, dtype=float)
    fromto[5] = -(length - 0.02)
    crutch.fromto = fromto
    spec.geom("tip_geom").pos = [0.0, 0.0, -(length - 0.01)]


def _set_contact_mode(spec: mujoco.MjSpec, mode: str) -> None:
    if mode not in CONTACT_MODES:
        raise ValueError(f"contact must be one of {CONTACT_MODES}, got {mode!r}")
    if mode == "plugin":
        return
    contact = _spec_plugin(spec, CONTACT_INSTANCE)
    cfg = dict(contact.config)
    n = len(cfg["sites"].split())
    cfg["stiffness"] = " ".join(["0"] * n)
    cfg["offground_stiffness"] = " ".join(["0"] * n)
    contact.config = cfg
    if mode == "native":
        spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        for name in ("floor", "foot_geom", "tip_geom"):
            g = spec.geom(name)
            g.contype, g.conaffinity = 1, 1


def _spec_plugin(spec: mujoco.MjSpec, name: str):
    for p in spec.plugins:
        if p.name == name:
            return p
    raise ValueError(f"the MJCF has no plugin instance named {name!r}")


def _body_of(body, fields: dict) -> Body:
    """The :class:`crutchenv.Body` of ``body`` with ``fields`` on top."""
    body = Body.of(body)
    return body.replace(**fields) if fields else body


def load_spec(body=None, *, xml_path: str | Path | None = None, **fields) -> mujoco.MjSpec:
    """The edited (uncompiled) MjSpec of the model; arguments as :func:`load_model`."""
    body = _body_of(body, fields)
    strengths = body.strengths
    height, mass, crutch_length = body.height, body.mass, body.crutch_length
    ground_x, ground_z = _ground_config(body.ground)
    plugins.load()
    path = Path(xml_path) if xml_path is not None else mjcf_path()
    if not path.exists():
        raise FileNotFoundError(f"MJCF file {path} does not exist")
    spec = mujoco.MjSpec.from_file(str(path))
    s_len, s_mass = height / REFERENCE_HEIGHT, mass / REFERENCE_MASS
    if s_len != 1.0 or s_mass != 1.0:
        _scale_body(spec, s_len, s_mass)
    if crutch_length is not None:
        shoulder_height = float(np.asarray(spec.site("shoulder").pos)[2]
                                + abs(float(np.asarray(spec.site("foot").pos)[2])))
        if not 0.3 * shoulder_height < crutch_length < 1.5 * shoulder_height:
            raise ValueError(f"crutch_length {crutch_length} m is implausible for a "
                             f"shoulder height of {shoulder_height:.3f} m")
        _set_crutch_length(spec, crutch_length)
    for act in spec.actuators:
        if act.name in strengths and act.plugin.active:
            cfg = dict(act.plugin.config)
            cfg["strength"] = repr(strengths[act.name])
            act.plugin.config = cfg
    if ground_x or ground_z != "0":
        contact_plugin = _spec_plugin(spec, CONTACT_INSTANCE)
        cfg = dict(contact_plugin.config)
        cfg["ground_x"], cfg["ground_z"] = ground_x, ground_z
        contact_plugin.config = cfg
    _set_contact_mode(spec, body.contact)
    return spec


def load_model(body=None, *, xml_path: str | Path | None = None,
               second_order: bool | None = None, **fields) -> mujoco.MjModel:
    """Compile the crutch-gait model.

    Args:
        body: a :class:`crutchenv.Body` (SCI level or hip strengths, mass, height,
            crutch length, ground, contact; its docstring has the table), a
            mapping of its fields, or None for the default body.
        **fields: Body fields that override ``body``'s, e.g.
            ``load_model(sci="high")`` or ``load_model(solution.body, contact="native")``.
            Segment masses scale with mass/75, lengths and centres of mass with
            height/1.8, inertias with both (docs/model.md sec. 2.3); muscle and
            contact parameters are not scaled.  ``crutch_length`` moves only the
            tip (the segment's mass properties are kept); ``contact="native"``
            uses MuJoCo's own contacts at the foot and tip spheres (robustness
            checks), ``"none"`` no ground forces at all.
        xml_path: another MJCF file to start from (default: the packaged one).
        second_order: True: step with linearly implicit BDF2 (blended with
            the trapezoidal rule at equal steps) inside ``mj_step`` (the ``crutchgait.bdf2`` plugin, :mod:`crutchenv.bdf2`;
            the integrator becomes Euler, whose result it replaces; the
            friction helpers, which it does not use, are removed); its
            derivatives compile once per body (about 0.5 s).  False: the
            MJCF's own step, implicitfast at 1 ms with the friction helpers.
            None (default): True, except with ``contact="native"``, whose
            constraint forces the step's derivatives do not cover (False).

    MuJoCo's sensor and constraint stages are switched off where the model has
    nothing for them (:func:`skip_empty_stages`): the trajectory is the same
    to the bit, a step about 10% shorter.

    Returns:
        mujoco.MjModel with qpos = [root_x, root_z, trunk, hip, shoulder].

    Raises:
        ValueError: an argument is invalid (the message names it).
        crutchenv.plugins.PluginError: the plugin library cannot be built/loaded.
    """
    spec = load_spec(body, xml_path=xml_path, **fields)
    if second_order is None:
        second_order = _body_of(body, fields).contact != "native"
    if second_order:
        _remove_friction_helpers(spec)
        model = spec.compile()
        bdf2.add_step(spec, bdf2.derivatives_library(model), n_excitations(model))
    return skip_empty_stages(spec.compile())


def has_constraints(model: mujoco.MjModel) -> bool:
    """Whether anything in ``model`` can make a constraint row: MuJoCo contacts
    (enabled), joint or tendon limits, equality constraints or dry friction
    (``frictionloss``).  The packaged model has none: its ground contact is a
    plugin force."""
    contacts = not model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return bool(contacts or model.jnt_limited.any() or model.tendon_limited.any()
                or model.neq or model.dof_frictionloss.any()
                or model.tendon_frictionloss.any() or model.nflex)


def skip_empty_stages(model: mujoco.MjModel) -> mujoco.MjModel:
    """Disable MuJoCo's sensor stages if ``model`` has no sensors, and its
    constraint stage if it has no constraints (:func:`has_constraints`); in
    place, returns ``model``.  Nothing changes but time: those stages still
    loop over the plugins and set up an empty constraint solve in every
    ``mj_forward``, about a tenth of a step of this model."""
    if model.nsensor == 0:
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    if not has_constraints(model):
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    return model


def _remove_friction_helpers(spec: mujoco.MjSpec) -> None:
    """Remove the contact plugin's friction helpers and their world refsite
    (in place): the BDF2 step, under Euler, does not use them (their slope is
    0 there and their forces exactly 0), and they cost a step about 5% of the
    environment's rate.  :func:`model_parameters`, which leaves them out, is
    the same with or without them."""
    contact = _spec_plugin(spec, CONTACT_INSTANCE)
    cfg = dict(contact.config)
    names = cfg.get("friction_actuators", "").split()
    cfg["friction_actuators"] = ""
    contact.config = cfg
    helpers = [a for a in spec.actuators if a.name in names]
    refsites = {a.refsite for a in helpers}
    for act in helpers:
        spec.delete(act)
    used = {a.refsite for a in spec.actuators} | {a.target for a in spec.actuators}
    for site in list(spec.sites):
        if site.name in refsites - used:
            spec.delete(site)


# ----------------------------------------------------------------------------- reading

def friction_helpers(model: mujoco.MjModel) -> tuple[int, ...]:
    """Actuator ids of the contact plugin's friction helpers (config
    ``friction_actuators``: a derivative actuator and a compensating motor per
    contact site), () if the model has none.  Not controls: the plugin writes
    their ``ctrl`` (see the module docstring)."""
    inst = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PLUGIN, CONTACT_INSTANCE)
    if inst < 0:
        return ()
    names = plugin_config(model, inst).get("friction_actuators", "").split()
    return tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names)


def n_excitations(model: mujoco.MjModel) -> int:
    """Number of excitation actuators (6 for the reference model): they are
    ``ctrl[:n]``, the helpers (:func:`friction_helpers`) come after them.
    ValueError if a helper sits among the excitations."""
    helpers = friction_helpers(model)
    n = model.nu - len(helpers)
    if sorted(int(model.actuator_ctrladr[i]) for i in helpers) != list(range(n, model.nu)):
        raise ValueError("the contact plugin's friction actuators must be the last "
                         "actuators of the model (after every excitation)")
    return n


def full_controls(model: mujoco.MjModel, excitations) -> np.ndarray:
    """Excitations ``(..., n_excitations)`` padded with zeros to ``(..., nu)``:
    the control array ``mujoco.rollout`` wants (the helpers' zeros are
    overwritten by the contact plugin in every step)."""
    u = np.asarray(excitations, dtype=float)
    n = n_excitations(model)
    if u.shape[-1:] != (n,):
        raise ValueError(f"excitations must have {n} columns (one per excitation "
                         f"actuator), got shape {u.shape}")
    if model.nu == n:
        return u
    out = np.zeros(u.shape[:-1] + (model.nu,))
    out[..., :n] = u
    return out


def _helper_refsites(model: mujoco.MjModel, helpers) -> set[int]:
    """The refsites of the friction helpers (the world frame ``ground_frame``)."""
    return {int(model.actuator_trnid[i, 1]) for i in helpers}

def plugin_config(model: mujoco.MjModel, instance: int) -> dict[str, str]:
    """The ``{key: value}`` config strings of plugin instance ``instance``.

    Values are stored in ``model.plugin_attr`` null-separated, in the order of
    the plugin's declared attribute names (as the plugin registered them).
    """
    start = model.plugin_attradr[instance]
    end = (model.plugin_attradr[instance + 1] if instance + 1 < model.nplugin
           else len(model.plugin_attr))
    raw = bytes(model.plugin_attr[start:end]).split(b"\0")
    keys = _plugin_attribute_names(model, instance)
    return {k: raw[i].decode() for i, k in enumerate(keys)}


_ATTRIBUTES = {
    "crutchgait.muscle": ("fmax", "lceopt", "width", "peeslack", "seeslack", "l0", "vmax",
                          "arel", "gmax", "kpee", "damping", "strength", "tact", "tdeact"),
    "crutchgait.shoulder": ("coef", "angle_range_deg", "velocity_max_deg",
                            "smooth_angle_deg", "smooth_velocity_deg", "smooth_torque",
                            "sign", "strength", "tact", "tdeact"),
    "crutchgait.contact": ("sites", "stiffness", "damping", "friction", "v0",
                           "offground_stiffness", "ground_x", "ground_z",
                           "friction_actuators"),
    "crutchgait.joint_passive": ("joints", "k1", "b", "k2", "qmin_deg", "qmax_deg"),
}


def _plugin_attribute_names(model: mujoco.MjModel, instance: int) -> tuple[str, ...]:
    return _ATTRIBUTES[_plugin_name(model, instance)]


def _plugin_name(model: mujoco.MjModel, instance: int) -> str:
    """Registered plugin name of an instance.

    The Python bindings do not expose the plugin registry, but each crutchgait
    plugin declares a distinct number of attributes, and a compiled model
    stores exactly one null-terminated value per declared attribute.
    """
    start = model.plugin_attradr[instance]
    end = (model.plugin_attradr[instance + 1] if instance + 1 < model.nplugin
           else len(model.plugin_attr))
    count = bytes(model.plugin_attr[start:end]).count(b"\0")
    for name, attrs in _ATTRIBUTES.items():
        if len(attrs) == count:
            return name
    raise ValueError(f"plugin instance {instance} is not a crutchgait plugin")


def _numbers(text: str) -> list[float]:
    return [float(v) for v in text.replace(",", " ").split()]


def _instance_by_name(model: mujoco.MjModel, name: str) -> int:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PLUGIN, name)
    if idx < 0:
        raise ValueError(f"the model has no plugin instance {name!r}")
    return idx


def actuator_parameters(model: mujoco.MjModel, name: str) -> dict:
    """Parameters of actuator ``name``: its plugin config as numbers, plus
    ``plugin``, ``joint`` and ``gear`` (the moment arm, m, for a muscle)."""
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
    if i < 0:
        raise ValueError(f"the model has no actuator {name!r}")
    inst = int(model.actuator_plugin[i])
    if inst < 0:
        raise ValueError(f"actuator {name!r} is not a crutchgait plugin actuator")
    params: dict = {"plugin": _plugin_name(model, inst),
                    "joint": mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT,
                                               int(model.actuator_trnid[i, 0])),
                    "gear": float(model.actuator_gear[i, 0])}
    for key, text in plugin_config(model, inst).items():
        vals = _numbers(text)
        params[key] = vals[0] if len(vals) == 1 else vals
    return params


def contact_parameters(model: mujoco.MjModel) -> dict:
    """The contact plugin's parameters, one list entry per site."""
    cfg = plugin_config(model, _instance_by_name(model, CONTACT_INSTANCE))
    sites = cfg["sites"].split()
    out: dict = {"sites": sites}
    for key in ("stiffness", "damping", "friction", "v0", "offground_stiffness"):
        vals = _numbers(cfg[key])
        out[key] = vals * len(sites) if len(vals) == 1 else vals
    out["ground_x"] = _numbers(cfg["ground_x"])
    out["ground_z"] = _numbers(cfg["ground_z"])
    return out


def joint_passive_parameters(model: mujoco.MjModel) -> dict:
    """The passive joint moment plugin's parameters (lists, one per joint)."""
    cfg = plugin_config(model, _instance_by_name(model, PASSIVE_INSTANCE))
    out: dict = {"joints": cfg["joints"].split()}
    for key in ("k1", "b", "k2", "qmin_deg", "qmax_deg"):
        out[key] = _numbers(cfg[key])
    return out


def model_parameters(model: mujoco.MjModel) -> dict:
    """Every parameter of a compiled model as a JSON-serializable dict.

    Enough to tell whether two models are the same (solution files store it):
    gravity, bodies (mass, centre of mass, inertia, position), joints, sites,
    actuators and the contact and passive plugins.  The friction helper
    actuators and their world refsite are left out: they add no force (the
    contact law is in ``contact``), only its derivative for the integrator.
    """
    def name(obj, i):
        return mujoco.mj_id2name(model, obj, i)

    bodies = {}
    for b in range(1, model.nbody):
        bodies[name(mujoco.mjtObj.mjOBJ_BODY, b)] = {
            "parent": name(mujoco.mjtObj.mjOBJ_BODY, int(model.body_parentid[b])),
            "mass": float(model.body_mass[b]),
            "pos": model.body_pos[b].tolist(),
            "quat": model.body_quat[b].tolist(),
            "ipos": model.body_ipos[b].tolist(),
            "iquat": model.body_iquat[b].tolist(),
            "inertia": model.body_inertia[b].tolist(),
        }
    joints = {name(mujoco.mjtObj.mjOBJ_JOINT, j): {
        "type": int(model.jnt_type[j]), "axis": model.jnt_axis[j].tolist(),
        "pos": model.jnt_pos[j].tolist(), "qpos0": float(model.qpos0[model.jnt_qposadr[j]]),
        "armature": float(model.dof_armature[model.jnt_dofadr[j]]),
        "damping": float(model.dof_damping[model.jnt_dofadr[j]]),
    } for j in range(model.njnt)}
    helpers = friction_helpers(model)
    refsites = _helper_refsites(model, helpers)
    sites = {name(mujoco.mjtObj.mjOBJ_SITE, s): {
        "body": name(mujoco.mjtObj.mjOBJ_BODY, int(model.site_bodyid[s])),
        "pos": model.site_pos[s].tolist()} for s in range(model.nsite) if s not in refsites}
    actuators = {name(mujoco.mjtObj.mjOBJ_ACTUATOR, i):
                 actuator_parameters(model, name(mujoco.mjtObj.mjOBJ_ACTUATOR, i))
                 for i in range(model.nu) if i not in helpers}
    native = bool(model.geom_contype.any() or model.geom_conaffinity.any())
    return {
        "gravity": model.opt.gravity.tolist(),
        "bodies": bodies, "joints": joints, "sites": sites, "actuators": actuators,
        "contact": contact_parameters(model),
        "native_contact": native,
        "joint_passive": joint_passive_parameters(model),
    }


_LAYOUTS: "weakref.WeakKeyDictionary[mujoco.MjModel, dict]" = weakref.WeakKeyDictionary()


def plugin_state_layout(model: mujoco.MjModel) -> dict[str, slice | int]:
    """Where the passive plugins' outputs lie in ``data.plugin_state``.

    Returns ``{name: index}`` with the names of :func:`plugin_outputs`:
    ``grf_<site>`` -> a slice of 2 ([Fx, Fy] on the body, N), ``height_<site>``
    -> an int (m above the ground, negative in contact), ``step_friction_<site>``
    -> an int (the friction Fx the last ``mj_step`` applied, N:
    :class:`crutchenv.contacts.StepFriction`), ``normal_slopes_<site>`` -> a
    slice of 3 (at the state: dFy/dy N/m and dFy/dyd N s/m, y the height above
    the ground, and the ground's slope dz/dx there; the BDF2 step's friction
    solve reads them), ``passive_<joint>`` -> an int (N m).
    ``data.plugin_state[layout["grf_foot"]]`` is then a view,
    ``float(data.plugin_state[layout["height_foot"]])`` a number.  Computed
    once per compiled model and cached (weakly: it goes with the model), so
    it costs a dictionary look-up per call.
    """
    layout = _LAYOUTS.get(model)
    if layout is None:
        layout = {}
        inst = _instance_by_name(model, CONTACT_INSTANCE)
        adr = int(model.plugin_stateadr[inst])
        for k, site in enumerate(contact_parameters(model)["sites"]):
            base = adr + CONTACT_NSTATE * k
            layout[f"grf_{site}"] = slice(base, base + 2)
            layout[f"height_{site}"] = base + 2
            layout[f"step_friction_{site}"] = base + 3
            layout[f"normal_slopes_{site}"] = slice(base + 4, base + 7)
        inst = _instance_by_name(model, PASSIVE_INSTANCE)
        adr = int(model.plugin_stateadr[inst])
        for k, joint in enumerate(joint_passive_parameters(model)["joints"]):
            layout[f"passive_{joint}"] = adr + k
        _LAYOUTS[model] = layout
    return layout


def plugin_outputs(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
    """What the passive plugins computed at the last evaluation (call
    ``mj_forward`` first): ``grf_<site>`` = [Fx, Fy] (N) and ``height_<site>``
    (m) per contact site, ``step_friction_<site>`` (N, the friction the last
    ``mj_step`` applied), and ``passive_<joint>`` moments (N m); copies.
    The addresses come from :func:`plugin_state_layout`."""
    state = data.plugin_state
    return {name: np.array(state[idx]) for name, idx in plugin_state_layout(model).items()}


def leapfrog_start(model: mujoco.MjModel, data: mujoco.MjData,
                   scratch: mujoco.MjData | None = None) -> None:
    """Turn ``data``, a state of the continuous model (``qvel`` the velocity at
    the time of ``qpos``, e.g. a gait's node), into the start of MuJoCo's
    stepping at ``model.opt.timestep``; in place, ending with ``mj_forward``.

    Euler, implicit and implicitfast update ``qvel`` first and then move
    ``qpos`` with the new velocity: a leapfrog, whose velocities belong half a
    step before the positions.  Started with the velocity at the positions'
    time, a run carries an error of ``timestep / 2`` x the start's acceleration
    in its velocities, and the forward position, which no force pulls back,
    drifts with it (README, "Physics step").  Here ``qvel`` becomes ``v - (v1 -
    v) / 2``, ``v1`` the velocity one step of the model's own integrator gives
    from ``data`` (a scratch copy is stepped, so the stiff friction's implicit
    part is the integrator's own).  RK4 keeps its velocities at the positions'
    time: with it nothing changes, nor with the BDF2 step (``load_model(...,
    second_order=True)``), a multistep method of the whole state.  ``scratch``:
    an ``MjData`` of ``model`` to step (overwritten; default a new one, which
    with the plugins costs about 0.5 ms: a caller that starts many runs keeps
    one).
    """
    if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 or bdf2.has_step(model):
        return
    if scratch is None:
        scratch = mujoco.MjData(model)
    mujoco.mj_copyData(scratch, model, data)
    mujoco.mj_step(model, scratch)
    v = data.qvel.copy()
    data.qvel[:] = v - 0.5 * (scratch.qvel - v)
    mujoco.mj_forward(model, data)
