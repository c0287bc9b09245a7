"""Export the crutch-gait model and a gait to OpenSim 4.x.

:func:`export_opensim` writes, into one folder,

- ``<name>.osim``: the body of the compiled MuJoCo model in OpenSim's conventions,
- ``<name>.mot``: the motion (time in s, coordinates, angles in degrees),
- ``<name>_grf.mot`` and ``<name>_grf.xml``: the ground reaction forces on the foot
  and the crutch tip as an external-loads table and its ``ExternalLoads`` file,
- ``<name>_id_setup.xml``: an ``InverseDynamicsTool`` setup that runs on them
  (``opensim-cmd run-tool <name>_id_setup.xml``), writing ``<name>_id.sto``.

Nothing here imports OpenSim: the files are written as XML and text, so the export
works in the default install; the ``[opensim]`` extra is what the tests use to open
them.  Everything is read from the compiled model (``crutchenv.load_model`` and
:func:`crutchenv.model_parameters`), so a scaled or weakened body exports as it is.

Conventions
-----------
OpenSim has y up and x forward; MuJoCo's model has z up and x forward.  A vector
``(x, y, z)`` of MuJoCo is ``(x, z, -y)`` in OpenSim (:data:`MJ_TO_OSIM`, a proper
rotation), so MuJoCo's hinge axis (0, -1, 0) is OpenSim's +z: coordinates keep their
names, values and signs (counter-clockwise positive seen with x forward to the
right and up at the top).  SI units; motion files hold angles in degrees
(``inDegrees=yes``), the OpenSim convention.

What the model holds: the three segments (mass, centre of mass, inertia), the
planar joint of the trunk (coordinates ``trunk``, ``root_x``, ``root_z``) and the
pin joints ``hip`` and ``shoulder`` with the ranges of the passive stops, simple
display geometry, the sites (``foot``, ``crutch_tip``, ``hip``, ``shoulder``) as
markers, the passive joint moments exactly (``ExpressionBasedCoordinateForce``),
the four hip muscles as ``DeGrooteFregly2016Muscle`` on a ``FunctionBasedPath``
with the exact length ``L0 - d q`` (OpenSim >= 4.5; ``muscles=False`` leaves them
out for older versions) and the shoulder torques as ``CoordinateActuator`` s.
What it leaves out (the README lists why): the contact law (the measured forces
are the external loads instead), the gait2d muscle curves and the DAS3 torque
surfaces' dependence on angle and velocity.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .model import (joint_passive_parameters, actuator_parameters, contact_parameters,
                    full_controls, n_excitations,
                    load_model)
from .contacts import contact_outputs
from .solution import Solution
from .state import set_state

OPENSIM_DOCUMENT_VERSION = "40000"    # OpenSim 4.0 format (4.x reads it)
MJ_TO_OSIM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
HINGE_AXIS = np.array([0.0, -1.0, 0.0])   # MuJoCo axis of the model's hinges
UNLIMITED_ROTATION = (-math.pi, math.pi)  # rad, coordinates without a stop
UNLIMITED_TRANSLATION = (-1000.0, 1000.0)  # m
_SLIDE, _HINGE = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
_OBJ = mujoco.mjtObj


class OpenSimExportError(ValueError):
    """The model has a feature the planar OpenSim export does not map."""


@dataclass(frozen=True)
class Coordinate:
    """One OpenSim coordinate: MuJoCo joint ``name`` at ``qposadr``; ``rotational``
    (rad, degrees in motion files) or translational (m); range in rad or m."""
    name: str
    qposadr: int
    rotational: bool
    range: tuple[float, float]
    default: float


@dataclass(frozen=True)
class Joint:
    """One OpenSim joint: ``kind`` "PlanarJoint" or "PinJoint" between ``parent``
    (a body name or "ground") and ``child``; ``offset`` is the joint centre in the
    parent frame (OpenSim axes, m); coordinates in OpenSim's order."""
    name: str
    kind: str
    parent: str
    child: str
    offset: np.ndarray
    coordinates: tuple[Coordinate, ...]


@dataclass(frozen=True)
class OpenSimExport:
    """Paths of the files :func:`export_opensim` wrote."""
    model: Path
    motion: Path
    grf: Path
    external_loads: Path
    id_setup: Path
    id_output: str   # file name the ID setup writes (in its own folder)


# ----------------------------------------------------------------------------- helpers

def to_opensim(vec) -> np.ndarray:
    """A MuJoCo vector (..., 3) in OpenSim axes: (x, y, z) -> (x, z, -y)."""
    return np.asarray(vec, dtype=float) @ MJ_TO_OSIM.T


def _num(v: float) -> str:
    v = float(v)
    return "0" if v == 0.0 else repr(v)


def _vec(values) -> str:
    return " ".join(_num(v) for v in np.ravel(values))


def _el(parent: ET.Element, tag: str, text=None, **attrs) -> ET.Element:
    e = ET.SubElement(parent, tag, attrs)
    if text is not None:
        e.text = text if isinstance(text, str) else (
            _vec(text) if np.ndim(text) else _num(text))
    return e


def _name(model: mujoco.MjModel, obj, i: int) -> str:
    return mujoco.mj_id2name(model, obj, i)


def _body_joints(model: mujoco.MjModel, body: int) -> list[int]:
    return [j for j in range(model.njnt) if model.jnt_bodyid[j] == body]


def _check_body(model: mujoco.MjModel, body: int) -> None:
    if not np.allclose(model.body_quat[body], [1, 0, 0, 0]):
        raise OpenSimExportError(f"body {_name(model, _OBJ.mjOBJ_BODY, body)!r} is rotated in "
                                 f"its parent; the OpenSim export needs aligned frames")
    for j in _body_joints(model, body):
        if np.any(model.jnt_pos[j] != 0):
            raise OpenSimExportError(f"joint {_name(model, _OBJ.mjOBJ_JOINT, j)!r} is not at "
                                     f"its body's origin")


# ----------------------------------------------------------------------------- joints

def _default_pose(model: mujoco.MjModel, key: str = "stand") -> np.ndarray:
    k = mujoco.mj_name2id(model, _OBJ.mjOBJ_KEY, key)
    return np.array(model.key_qpos[k] if k >= 0 else model.qpos0)


def _coordinate(model: mujoco.MjModel, j: int, stops: dict, pose: np.ndarray) -> Coordinate:
    name = _name(model, _OBJ.mjOBJ_JOINT, j)
    adr = int(model.jnt_qposadr[j])
    rotational = model.jnt_type[j] == _HINGE
    if name in stops:
        rng = stops[name]
    elif model.jnt_limited[j]:
        rng = tuple(float(v) for v in model.jnt_range[j])
    else:
        rng = UNLIMITED_ROTATION if rotational else UNLIMITED_TRANSLATION
    return Coordinate(name, adr, bool(rotational), rng, float(pose[adr]))


def _passive_stops(model: mujoco.MjModel) -> dict[str, tuple[float, float]]:
    """{joint: (qmin, qmax) rad}: the passive plugin's stops, the joints' ranges."""
    p = joint_passive_parameters(model)
    return {j: (math.radians(lo), math.radians(hi))
            for j, lo, hi in zip(p["joints"], p["qmin_deg"], p["qmax_deg"])}


def _planar_order(model: mujoco.MjModel, joints: list[int], body_name: str) -> list[int]:
    """The joints of a floating planar body in OpenSim's PlanarJoint order
    (rotation about z, translation along x, along y), checked."""
    def find(kind, axis):
        hits = [j for j in joints if model.jnt_type[j] == kind
                and np.allclose(to_opensim(model.jnt_axis[j]), axis)]
        if len(hits) != 1:
            raise OpenSimExportError(f"body {body_name!r}: need one slide along x, one along "
                                     f"z and one hinge about -y (the sagittal plane)")
        return hits[0]
    return [find(_HINGE, [0, 0, 1]), find(_SLIDE, [1, 0, 0]), find(_SLIDE, [0, 1, 0])]


def _slide_offset(model: mujoco.MjModel, joints: list[int]) -> np.ndarray:
    """Body position at qpos = 0 of its slides (MuJoCo moves it by qpos - qpos0)."""
    pos = np.zeros(3)
    for j in joints:
        if model.jnt_type[j] == _SLIDE:
            pos -= model.jnt_axis[j] * model.qpos0[model.jnt_qposadr[j]]
    return pos


def planar_joints(model: mujoco.MjModel) -> list[Joint]:
    """The model's joints as OpenSim joints, parents before children.

    A body on the world with a slide along x, a slide along z and a hinge about
    -y becomes a ``PlanarJoint`` named ``ground_<body>``; a body with one hinge
    about -y a ``PinJoint`` named after the hinge.  Anything else raises
    :class:`OpenSimExportError`.
    """
    stops, pose, out = _passive_stops(model), _default_pose(model), []
    for b in range(1, model.nbody):
        _check_body(model, b)
        name = _name(model, _OBJ.mjOBJ_BODY, b)
        parent_id = int(model.body_parentid[b])
        parent = "ground" if parent_id == 0 else _name(model, _OBJ.mjOBJ_BODY, parent_id)
        joints = _body_joints(model, b)
        if parent_id == 0 and len(joints) == 3:
            order = _planar_order(model, joints, name)
            offset = model.body_pos[b] + _slide_offset(model, joints)
            kind, jname = "PlanarJoint", f"ground_{name}"
        elif (len(joints) == 1 and model.jnt_type[joints[0]] == _HINGE
              and np.allclose(model.jnt_axis[joints[0]], HINGE_AXIS)):
            order, offset = joints, model.body_pos[b]
            kind, jname = "PinJoint", _name(model, _OBJ.mjOBJ_JOINT, joints[0])
        else:
            raise OpenSimExportError(f"body {name!r}: only a planar floating base and hinges "
                                     f"about -y map to OpenSim here")
        if model.jnt_type[order[0]] == _HINGE and model.qpos0[model.jnt_qposadr[order[0]]]:
            raise OpenSimExportError(f"hinge of body {name!r} has a nonzero ref")
        coords = tuple(_coordinate(model, j, stops, pose) for j in order)
        out.append(Joint(jname, kind, parent, name, to_opensim(offset), coords))
    return out


def coordinate_names(model: mujoco.MjModel) -> list[str]:
    """Coordinate names in OpenSim's order (the columns of the motion file)."""
    return [c.name for j in planar_joints(model) for c in j.coordinates]


def coordinate_path(joint: Joint, coordinate: str) -> str:
    return f"/jointset/{joint.name}/{coordinate}"


# ----------------------------------------------------------------------------- the model

def _body_inertia(model: mujoco.MjModel, b: int) -> np.ndarray:
    """[Ixx Iyy Izz Ixy Ixz Iyz] about the COM in OpenSim axes (kg m^2)."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[b])
    rot = MJ_TO_OSIM @ rot.reshape(3, 3)
    inertia = rot @ np.diag(model.body_inertia[b]) @ rot.T
    return np.array([inertia[0, 0], inertia[1, 1], inertia[2, 2],
                     inertia[0, 1], inertia[0, 2], inertia[1, 2]])


def _geometry(body_el: ET.Element, model: mujoco.MjModel, b: int) -> None:
    """Capsules and spheres of body ``b`` as display geometry (Cylinder / Sphere on
    offset frames); geometry that is not in the sagittal plane is skipped."""
    comps = _el(body_el, "components")
    for g in range(model.ngeom):
        kind = int(model.geom_type[g])
        if model.geom_bodyid[g] != b or kind not in (mujoco.mjtGeom.mjGEOM_CAPSULE,
                                                      mujoco.mjtGeom.mjGEOM_SPHERE):
            continue
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        axis = to_opensim(rot.reshape(3, 3)[:, 2])
        if abs(axis[2]) > 1e-9:
            continue
        name = _name(model, _OBJ.mjOBJ_GEOM, g) or f"geom{g}"
        frame = _el(comps, "PhysicalOffsetFrame", name=f"{name}_frame")
        geom = _el(_el(frame, "attached_geometry"),
                   "Cylinder" if kind == mujoco.mjtGeom.mjGEOM_CAPSULE else "Sphere", name=name)
        _el(geom, "socket_frame", "..")
        _el(geom, "radius", model.geom_size[g, 0])
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            _el(geom, "half_height", model.geom_size[g, 1])
        rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 \
            else model.geom_rgba[g]
        _el(_el(geom, "Appearance"), "color", np.round(rgba[:3], 4))
        _el(frame, "socket_parent", "..")
        _el(frame, "translation", to_opensim(model.geom_pos[g]))
        _el(frame, "orientation", [0.0, 0.0, math.atan2(-axis[0], axis[1])])


def _bodies(root: ET.Element, model: mujoco.MjModel) -> None:
    objects = _el(_el(root, "BodySet", name="bodyset"), "objects")
    for b in range(1, model.nbody):
        body = _el(objects, "Body", name=_name(model, _OBJ.mjOBJ_BODY, b))
        _geometry(body, model, b)
        _el(body, "mass", model.body_mass[b])
        _el(body, "mass_center", to_opensim(model.body_ipos[b]))
        _el(body, "inertia", _body_inertia(model, b))


def _offset_frame(parent: ET.Element, name: str, socket: str, translation) -> None:
    frame = _el(parent, "PhysicalOffsetFrame", name=name)
    _el(frame, "socket_parent", socket)
    _el(frame, "translation", translation)
    _el(frame, "orientation", [0.0, 0.0, 0.0])


def _joints(root: ET.Element, joints: list[Joint]) -> None:
    objects = _el(_el(root, "JointSet", name="jointset"), "objects")
    for j in joints:
        el = _el(objects, j.kind, name=j.name)
        _el(el, "socket_parent_frame", f"{j.parent}_offset")
        _el(el, "socket_child_frame", f"{j.child}_offset")
        coords = _el(el, "coordinates")
        for c in j.coordinates:
            ce = _el(coords, "Coordinate", name=c.name)
            _el(ce, "default_value", c.default)
            _el(ce, "default_speed_value", 0.0)
            _el(ce, "range", list(c.range))
            _el(ce, "clamped", "false")
            _el(ce, "locked", "false")
        frames = _el(el, "frames")
        parent_path = "/ground" if j.parent == "ground" else f"/bodyset/{j.parent}"
        _offset_frame(frames, f"{j.parent}_offset", parent_path, j.offset)
        _offset_frame(frames, f"{j.child}_offset", f"/bodyset/{j.child}", np.zeros(3))


def passive_expression(k1: float, b: float, k2: float, qmin: float, qmax: float) -> str:
    """docs/model.md sec. 7 (passive joint moments) as an OpenSim (Lepton) expression in q (rad), qdot (rad/s):
    ``-K1 q - B qdot + K2 max(0, qmin - q)^2 - K2 max(0, q - qmax)^2`` (N m)."""
    return (f"-{_num(k1)}*q-{_num(b)}*qdot+{_num(k2)}*max(0,{_num(qmin)}-q)^2"
            f"-{_num(k2)}*max(0,q-{_num(qmax)})^2")


def _passive_forces(objects: ET.Element, model: mujoco.MjModel) -> None:
    p = joint_passive_parameters(model)
    for i, joint in enumerate(p["joints"]):
        f = _el(objects, "ExpressionBasedCoordinateForce", name=f"{joint}_passive")
        _el(f, "coordinate", joint)
        _el(f, "expression", passive_expression(
            p["k1"][i], p["b"][i], p["k2"][i], math.radians(p["qmin_deg"][i]),
            math.radians(p["qmax_deg"][i])))


def _muscle(objects: ET.Element, name: str, par: dict, path: str) -> None:
    """A DeGroote-Fregly muscle with rigid tendon on the exact path L0 - d q.

    Carried: Fmax, Lceopt, SEEslack (tendon slack), Vmax, Tact/Tdeact, the CE
    damping (gait2d's 0.001 Fmax per Lceopt/s is 0.001 Vmax per Vmax Lceopt/s,
    DeGroote's normalization) and the strength (as max_control: a at most
    ``strength``, the same bound on active force)."""
    m = _el(objects, "DeGrooteFregly2016Muscle", name=name)
    _el(m, "min_control", 0.0)
    _el(m, "max_control", par["strength"])
    fbp = _el(m, "FunctionBasedPath", name="path")
    _el(fbp, "coordinate_paths", path)
    poly = _el(_el(fbp, "length_function"), "MultivariatePolynomialFunction")
    _el(poly, "coefficients", [par["l0"], -par["gear"]])   # ascending powers of q
    _el(poly, "dimension", "1")
    _el(poly, "order", "1")
    _el(m, "max_isometric_force", par["fmax"])
    _el(m, "optimal_fiber_length", par["lceopt"])
    _el(m, "tendon_slack_length", par["seeslack"])
    _el(m, "pennation_angle_at_optimal", 0.0)
    _el(m, "max_contraction_velocity", par["vmax"])
    _el(m, "activation_time_constant", par["tact"])
    _el(m, "deactivation_time_constant", par["tdeact"])
    _el(m, "fiber_damping", par["damping"] * par["vmax"])
    _el(m, "ignore_tendon_compliance", "true")


def _shoulder_actuator(objects: ET.Element, name: str, par: dict) -> None:
    """A CoordinateActuator with the surface's torque at 0 deg, 0 deg/s (|p00|, N m)
    as optimal force; controls 0..strength (flexors) or -strength..0 (extensors)."""
    a = _el(objects, "CoordinateActuator", name=name)
    s = par["strength"]
    lo, hi = (0.0, s) if par["sign"] > 0 else (-s, 0.0)
    _el(a, "min_control", lo)
    _el(a, "max_control", hi)
    _el(a, "coordinate", par["joint"])
    _el(a, "optimal_force", abs(par["coef"][0]))


def _forces(root: ET.Element, model: mujoco.MjModel, joints: list[Joint],
            muscles: bool) -> None:
    objects = _el(_el(root, "ForceSet", name="forceset"), "objects")
    _passive_forces(objects, model)
    paths = {c.name: coordinate_path(j, c.name) for j in joints for c in j.coordinates}
    for i in range(n_excitations(model)):          # not the contact plugin's helpers
        name = _name(model, _OBJ.mjOBJ_ACTUATOR, i)
        par = actuator_parameters(model, name)
        if par["plugin"] == "crutchgait.muscle" and muscles:
            _muscle(objects, name, par, paths[par["joint"]])
        elif par["plugin"] == "crutchgait.shoulder":
            _shoulder_actuator(objects, name, par)


def _markers(root: ET.Element, model: mujoco.MjModel) -> None:
    objects = _el(_el(root, "MarkerSet", name="markerset"), "objects")
    for s in range(model.nsite):
        marker = _el(objects, "Marker", name=_name(model, _OBJ.mjOBJ_SITE, s))
        body = int(model.site_bodyid[s])
        _el(marker, "socket_parent_frame",
            "/ground" if body == 0 else f"/bodyset/{_name(model, _OBJ.mjOBJ_BODY, body)}")
        _el(marker, "location", to_opensim(model.site_pos[s]))
        _el(marker, "fixed", "true")


LEFT_OUT = (
    "Left out of this OpenSim model (see the crutchgait README, 'OpenSim'): the ground "
    "contact law (van den Bogert 2011 spring-damper at the foot and crutch_tip markers; "
    "the gait's contact forces come as external loads instead); the gait2d Hill muscle "
    "curves (force-length, force-velocity and passive curves here are DeGroote-Fregly "
    "2016's; Fmax, Lceopt, tendon slack, Vmax, time constants and the exact path length "
    "L0 - d q are carried); the shoulder torque surfaces' dependence on angle and "
    "velocity (CoordinateActuators with the torque at 0 deg, 0 deg/s). Contact points "
    "lump both feet and both crutches.")


def model_document(model: mujoco.MjModel, name: str = "crutch_gait",
                   muscles: bool = True) -> ET.ElementTree:
    """The ``.osim`` document of a compiled crutch-gait model (see the module doc)."""
    doc = ET.Element("OpenSimDocument", Version=OPENSIM_DOCUMENT_VERSION)
    root = _el(doc, "Model", name=name)
    root.append(ET.Comment(LEFT_OUT))
    _el(root, "credits", "exported by crutchgait (crutchenv.opensim_export)")
    _el(root, "length_units", "meters")
    _el(root, "force_units", "N")
    _el(root, "gravity", to_opensim(model.opt.gravity))
    joints = planar_joints(model)
    _bodies(root, model)
    _joints(root, joints)
    _forces(root, model, joints, muscles)
    _markers(root, model)
    return ET.ElementTree(doc)


def write_model(model: mujoco.MjModel, path, name: str = "crutch_gait",
                muscles: bool = True) -> Path:
    """Write the ``.osim`` model of ``model`` to ``path``; returns the path."""
    return _write_xml(model_document(model, name, muscles), Path(path))


def _write_xml(tree: ET.ElementTree, path: Path) -> Path:
    ET.indent(tree, space="\t")
    path.parent.mkdir(parents=True, exist_ok=True)
    tree.write(path, encoding="UTF-8", xml_declaration=True)
    return path


# ----------------------------------------------------------------------------- tables

def motion_table(solution: Solution, model: mujoco.MjModel) -> tuple[list[str], np.ndarray]:
    """(labels, rows) of the motion: time (s), then the coordinates in OpenSim's
    order at the solution's nodes, angles in degrees, positions in m."""
    cols, data = ["time"], [solution.t]
    for j in planar_joints(model):
        for c in j.coordinates:
            q = solution.qpos[:, c.qposadr]
            cols.append(c.name)
            data.append(np.degrees(q) if c.rotational else q)
    return cols, np.column_stack(data)


def node_loads(solution: Solution, model: mujoco.MjModel) -> dict[str, dict[str, np.ndarray]]:
    """Ground reaction force on the body (N) and its point (m, the contact site),
    both in OpenSim's ground axes, at every node: ``{site: {"force": (N, 3),
    "point": (N, 3)}}``.  The contact plugin's own output at each node's state."""
    forces = contact_outputs(model, solution.x, solution.u)
    data = mujoco.MjData(model)
    sites = contact_parameters(model)["sites"]
    ids = [mujoco.mj_name2id(model, _OBJ.mjOBJ_SITE, s) for s in sites]
    out = {s: {"force": [], "point": []} for s in sites}
    for k, x in enumerate(solution.x):
        set_state(data, x)
        mujoco.mj_kinematics(model, data)
        for s, i in zip(sites, ids):
            fx, fz = forces[f"grf_{s}"][k]
            out[s]["force"].append(to_opensim([fx, 0.0, fz]))
            out[s]["point"].append(to_opensim(data.site_xpos[i]))
    return {s: {k: np.array(v) for k, v in d.items()} for s, d in out.items()}


def interval_averaged(t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Each node's value as the time-weighted mean of the trapezoidal means
    (v_k + v_k+1)/2 of its two adjacent intervals, the cycle taken as periodic.

    The trapezoidal rule integrates a force through these interval means, so
    this is the force that moves the body between nodes; for the accelerations
    it gives exactly the central difference of the velocities.  It removes the
    odd-even oscillation that the nodal contact forces and accelerations of a
    trapezoidal solution carry (they cancel in the nodal dynamics, and the
    motion shows neither).  ``values`` (N, ...) at the times ``t`` (N,)."""
    h = np.diff(t)
    mean = 0.5 * (values[1:] + values[:-1])
    h_left, m_left = np.concatenate([h[-1:], h]), np.concatenate([mean[-1:], mean])
    h_right, m_right = np.concatenate([h, h[:1]]), np.concatenate([mean, mean[:1]])
    shape = (-1,) + (1,) * (values.ndim - 1)
    return ((h_left.reshape(shape) * m_left + h_right.reshape(shape) * m_right)
            / (h_left + h_right).reshape(shape))


GRF_MODES = ("interval", "nodes")


def grf_table(solution: Solution, model: mujoco.MjModel,
              mode: str = "interval") -> tuple[list[str], np.ndarray]:
    """(labels, rows) of the external loads: time, then per contact site
    ``<site>_force_v{x,y,z}`` (N), ``<site>_force_p{x,y,z}`` (m, ground) and
    ``<site>_torque_{x,y,z}`` (N m, zero: a point contact).

    ``mode="interval"`` (default) writes the forces :func:`interval_averaged`,
    ``"nodes"`` the contact law's output at each node as it is.  The points are
    the sites' positions at the nodes either way.
    """
    if mode not in GRF_MODES:
        raise ValueError(f"grf mode must be one of {GRF_MODES}, got {mode!r}")
    cols, data = ["time"], [solution.t[:, None]]
    for site, d in node_loads(solution, model).items():
        force = interval_averaged(solution.t, d["force"]) if mode == "interval" else d["force"]
        cols += [f"{site}_force_v{a}" for a in "xyz"] + [f"{site}_force_p{a}" for a in "xyz"]
        cols += [f"{site}_torque_{a}" for a in "xyz"]
        data += [force, d["point"], np.zeros_like(force)]
    return cols, np.hstack(data)


def write_mot(path, labels: list[str], table: np.ndarray, name: str,
              in_degrees: bool) -> Path:
    """An OpenSim storage file (version 1 header, tab-separated, full precision)."""
    path = Path(path)
    head = [name, "version=1", f"nRows={table.shape[0]}", f"nColumns={table.shape[1]}",
            f"inDegrees={'yes' if in_degrees else 'no'}", "endheader", "\t".join(labels)]
    rows = ["\t".join(repr(float(v)) for v in row) for row in table]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(head + rows) + "\n")
    return path


def external_loads_document(model: mujoco.MjModel, datafile: str,
                            name: str = "grf") -> ET.ElementTree:
    """``ExternalLoads`` with one ``ExternalForce`` per contact site, applied to the
    site's body, force and point in ground, read from ``datafile``."""
    doc = ET.Element("OpenSimDocument", Version=OPENSIM_DOCUMENT_VERSION)
    loads = _el(doc, "ExternalLoads", name=name)
    objects = _el(loads, "objects")
    for site in contact_parameters(model)["sites"]:
        sid = mujoco.mj_name2id(model, _OBJ.mjOBJ_SITE, site)
        f = _el(objects, "ExternalForce", name=site)
        _el(f, "applied_to_body", _name(model, _OBJ.mjOBJ_BODY, int(model.site_bodyid[sid])))
        _el(f, "force_expressed_in_body", "ground")
        _el(f, "point_expressed_in_body", "ground")
        _el(f, "force_identifier", f"{site}_force_v")
        _el(f, "point_identifier", f"{site}_force_p")
        _el(f, "torque_identifier", f"{site}_torque_")
    _el(loads, "groups")
    _el(loads, "datafile", datafile)
    return ET.ElementTree(doc)


def id_setup_document(model_file: str, coordinates_file: str, loads_file: str,
                      output: str, time_range: tuple[float, float]) -> ET.ElementTree:
    """An ``InverseDynamicsTool`` setup: all forces but the actuators (muscles,
    shoulder torques), the external loads, no filtering; result = the actuator
    moments at hip and shoulder and residuals at the trunk's coordinates."""
    doc = ET.Element("OpenSimDocument", Version=OPENSIM_DOCUMENT_VERSION)
    tool = _el(doc, "InverseDynamicsTool", name="inverse_dynamics")
    _el(tool, "results_directory", ".")
    _el(tool, "model_file", model_file)
    _el(tool, "time_range", list(time_range))
    _el(tool, "forces_to_exclude", "Actuators")
    _el(tool, "external_loads_file", loads_file)
    _el(tool, "coordinates_file", coordinates_file)
    _el(tool, "lowpass_cutoff_frequency_for_coordinates", -1.0)
    _el(tool, "output_gen_force_file", output)
    return ET.ElementTree(doc)


def export_opensim(solution: Solution | str | Path, directory, name: str | None = None,
                   model: mujoco.MjModel | None = None, muscles: bool = True,
                   grf: str = "interval") -> OpenSimExport:
    """Write the model, motion, external loads and an ID setup for ``solution``.

    Args:
        solution: a Solution or the path of a solution file.
        directory: output folder (created).
        name: file stem; default the solution file's stem, else "crutch_gait".
        model: the compiled model; default the one the solution was solved with.
        muscles: include the hip muscles (``FunctionBasedPath`` needs OpenSim >= 4.5).
        grf: ``"interval"`` (default) or ``"nodes"``, see :func:`grf_table`.
    """
    if not isinstance(solution, Solution):
        solution = Solution.load(solution)
    model = model if model is not None else load_model(solution.body)
    name = name or (Path(solution.source).stem if solution.source else "crutch_gait")
    out = Path(directory)
    files = {k: out / f"{name}{s}" for k, s in (
        ("model", ".osim"), ("motion", ".mot"), ("grf", "_grf.mot"),
        ("external_loads", "_grf.xml"), ("id_setup", "_id_setup.xml"))}
    write_model(model, files["model"], name, muscles)
    write_mot(files["motion"], *motion_table(solution, model), name=name, in_degrees=True)
    write_mot(files["grf"], *grf_table(solution, model, grf), name=f"{name}_grf",
              in_degrees=False)
    _write_xml(external_loads_document(model, files["grf"].name), files["external_loads"])
    id_output = f"{name}_id.sto"
    _write_xml(id_setup_document(files["model"].name, files["motion"].name,
                                 files["external_loads"].name, id_output,
                                 (float(solution.t[0]), float(solution.t[-1]))),
               files["id_setup"])
    return OpenSimExport(id_output=id_output, **files)


def mujoco_inverse_dynamics(solution: Solution, model: mujoco.MjModel | None = None,
                            ) -> tuple[list[str], np.ndarray]:
    """The project's own inverse dynamics at the nodes: ``mj_inverse`` with the
    solution's accelerations (``extra["qdd"]``; else central differences of qvel).

    Returns (coordinate names in qpos order, (N, nv) generalized forces: N for
    the slides, N m for the hinges).  They are what the actuators must supply:
    ``M qdd + c`` minus gravity, the contact forces and the passive joint moments
    (MuJoCo's qfrc_passive holds the plugins' forces), the same quantity as
    OpenSim's ID with the external loads and passive forces on, actuators off.
    """
    model = model if model is not None else load_model(solution.body)
    qdd = solution.extra.get("qdd")
    if qdd is None:
        qdd = np.gradient(solution.qvel, solution.t, axis=0)
    data = mujoco.MjData(model)
    out = np.empty((solution.n_nodes, model.nv))
    for k, (x, u) in enumerate(zip(solution.x, solution.u)):
        set_state(data, x)
        data.ctrl[:] = full_controls(model, u)     # the contact plugin's helpers after u
        data.qacc[:] = qdd[k]
        mujoco.mj_inverse(model, data)
        out[k] = data.qfrc_inverse
    names = [_name(model, _OBJ.mjOBJ_JOINT, j) for j in range(model.njnt)]
    return names, out


__all__ = ["export_opensim", "write_model", "model_document", "motion_table", "grf_table",
           "node_loads", "interval_averaged", "write_mot", "external_loads_document", "id_setup_document",
           "planar_joints", "coordinate_names", "mujoco_inverse_dynamics", "to_opensim",
           "OpenSimExport", "OpenSimExportError", "MJ_TO_OSIM", "passive_expression"]
