"""Symbolic (CasADi SX) dynamics built from the compiled MuJoCo model.

:func:`model_functions` turns a compiled ``mujoco.MjModel`` of the crutch-gait
family into CasADi functions of the model of docs/model.md, so that the optimizer
and the simulator run one model: editing the MJCF, or calling
``crutchenv.load_model`` with another body, SCI level, crutch length or
ground, changes both sides.

The rigid-body part is derived generically from the model tree (any planar
chain or tree of slide and hinge joints): each body's world pose is composed
from ``body_pos``/``body_quat`` relative to its parent and its joints
(``jnt_pos``, ``jnt_axis``, displacement ``qpos - qpos0``) exactly as MuJoCo's
``mj_kinematics`` does, with 3D rotation matrices.  The mass matrix is
``M = sum_b m_b Jv_b^T Jv_b + Jw_b^T I_b Jw_b (+ armature)`` (Jv the COM
position Jacobian by ``casadi.jacobian``, Jw the angular-velocity Jacobian
from the world hinge axes) and the bias
``c = sum_b m_b Jv_b^T (dJv_b/dt qd - g) + Jw_b^T (I_b dJw_b/dt qd + w x I_b w)``
(equal to Lagrange's ``d/dq(M qd) qd - dT/dq + dV/dq``), with MuJoCo's sign
convention ``M qdd + c = tau`` (``c`` = ``qfrc_bias``).

The contact plugin's friction helper actuators (``crutchenv.model.friction_helpers``:
a slope actuator and a compensating motor per contact site, whose forces cancel)
only hand the friction's slope to MuJoCo's implicit integrator; they add no
force, so they are skipped here: ``nu`` counts the excitations only, and
``u`` is ``ctrl[:nu]``.

Forces (``tau`` = MuJoCo's ``qfrc_actuator + qfrc_passive``) are the C plugin
laws of :mod:`optimize.forces`, with the parameters read from the model's
plugin config: muscles (``crutchgait.muscle``, joint moment gear*F), shoulder
torque actuators (``crutchgait.shoulder``), the passive joint moments
(``crutchgait.joint_passive``) and the ground contact (``crutchgait.contact``,
applied at each site as ``Jp(q)^T [Fx, 0, Fz]``), plus MuJoCo's own linear
joint springs and dampers if the MJCF sets any.

The actuators' ``strength`` factors (plugin config, 0..1; the body's SCI level
and hip strength set them, and nothing else) enter the expressions as one
symbol vector: every function below has the model's values put in, and
``implicit_residual_with_strength`` keeps them an input, so that one NLP (and
IPOPT's symbolic work on it) serves every hip strength above 0 of one body.

State and control layout: ``x = [qpos (nq), qvel (nv), act (na)]``,
``u = ctrl (nu)``; ``xdot = [qvel, qacc, act_dot]``.  For the reference model
qpos = [root_x, root_z, trunk, hip, shoulder] (m, m, rad, rad, rad), the
actuators are iliopsoas, glutei, hamstrings, rectus_femoris, shoulder_flexors,
shoulder_extensors.
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import mujoco
import numpy as np

from crutchenv.model import (CONTACT_INSTANCE, PASSIVE_INSTANCE, actuator_parameters,
                             contact_parameters, joint_passive_parameters,
                             model_parameters, n_excitations)

from . import forces

SUPPORTED = ("supported: a planar tree of slide and hinge joints moving in the x-z plane "
             "(hinge axes along +-y, slide axes with no y component, body frames rotated "
             "only about y), no joint limits, equality constraints, tendons, native "
             "contacts or frictionloss; actuators must be crutchgait.muscle or "
             "crutchgait.shoulder plugins with a joint transmission and one activation "
             "(the contact plugin's friction helpers, after them, are recognised and "
             "skipped: they add no force)")

_TOL = 1e-9
_MUSCLE = "crutchgait.muscle"
_SHOULDER = "crutchgait.shoulder"


# ----------------------------------------------------------------------------- checks

def _quat_mat(quat) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (w, x, y, z)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def _name(model, obj, i) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"#{i}"


def check_model(model: mujoco.MjModel) -> None:
    """Raise ValueError if the builder cannot represent ``model`` exactly.

    The message names the offending element and says what is supported.
    """
    _check_joints(model)
    _check_bodies(model)
    _check_dofs_and_options(model)
    _check_actuators(model)


def _unsupported(what: str):
    raise ValueError(f"model_functions cannot build this model: {what}; {SUPPORTED}")


def _check_joints(model: mujoco.MjModel) -> None:
    """Hinges about +-y and slides in the x-z plane, without limits, nonlinear
    stiffness or actuator force ranges."""
    for j in range(model.njnt):
        jtype = int(model.jnt_type[j])
        name = _name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        axis = np.asarray(model.jnt_axis[j])
        if jtype in (mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_FREE):
            kind = "ball" if jtype == mujoco.mjtJoint.mjJNT_BALL else "free"
            _unsupported(f"joint {name!r} is a {kind} joint")
        if jtype == mujoco.mjtJoint.mjJNT_HINGE and abs(abs(axis[1]) - 1) > _TOL:
            _unsupported(f"hinge {name!r} has axis {axis.tolist()}, not along +-y")
        if jtype == mujoco.mjtJoint.mjJNT_SLIDE and abs(axis[1]) > _TOL:
            _unsupported(f"slide {name!r} has axis {axis.tolist()} with a y component")
        if model.jnt_limited[j]:
            _unsupported(f"joint {name!r} has a range (a MuJoCo limit constraint); use the "
                         f"crutchgait.joint_passive stops instead")
        if np.any(model.jnt_stiffnesspoly[j] != 0):
            _unsupported(f"joint {name!r} has a nonlinear stiffness (stiffnesspoly)")
        if model.jnt_actfrclimited[j]:
            _unsupported(f"joint {name!r} has actuatorfrcrange")


def _check_bodies(model: mujoco.MjModel) -> None:
    """Body frames in the x-z plane (rotated about y only), no gravity compensation."""
    for b in range(1, model.nbody):
        name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        rot = _quat_mat(model.body_quat[b])
        if abs(abs(rot[1, 1]) - 1) > _TOL:
            _unsupported(f"body {name!r} has a frame rotated out of the x-z plane "
                         f"(quat {np.asarray(model.body_quat[b]).tolist()})")
        if model.body_gravcomp[b] != 0:
            _unsupported(f"body {name!r} has gravcomp")


def _check_dofs_and_options(model: mujoco.MjModel) -> None:
    """No constraints (friction loss, equalities, tendons, native contacts), no
    nonlinear damping, no fluid forces, and springs, dampers and actuation on."""
    if model.nq != model.nv:
        _unsupported("nq != nv")
    for k in range(model.nv):
        if model.dof_frictionloss[k] != 0:
            _unsupported("a dof has frictionloss (a constraint)")
        if np.any(model.dof_dampingpoly[k] != 0):
            _unsupported("a dof has a nonlinear damping (dampingpoly)")
    if model.neq or model.ntendon:
        _unsupported("the model has equality constraints or tendons")
    if model.geom_contype.any() or model.geom_conaffinity.any():
        _unsupported("the model has native MuJoCo contacts (load it with contact='plugin' or "
                     "'none')")
    if model.opt.density != 0 or model.opt.viscosity != 0:
        _unsupported("the model has fluid forces (density/viscosity)")
    off = mujoco.mjtDisableBit
    for bit in (off.mjDSBL_SPRING, off.mjDSBL_DAMPER, off.mjDSBL_ACTUATION):
        if model.opt.disableflags & int(bit):
            _unsupported(f"the disable flag {bit.name} is set")


def _check_actuators(model: mujoco.MjModel) -> None:
    """The excitations drive crutchgait plugin actuators on joints, with one
    activation and one control each and no damping, armature or delay."""
    try:
        n_exc = n_excitations(model)
    except ValueError as err:
        _unsupported(str(err))
    for i in range(n_exc):
        name = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
        if int(model.actuator_plugin[i]) < 0:
            _unsupported(f"actuator {name!r} is not a crutchgait plugin actuator")
        if (int(model.actuator_trntype[i]) != mujoco.mjtTrn.mjTRN_JOINT
                or model.actuator_actnum[i] != 1 or model.actuator_ctrlnum[i] != 1):
            _unsupported(f"actuator {name!r} needs a joint transmission, one activation and "
                         f"one control")
        if (model.actuator_damping[i] != 0 or model.actuator_armature[i] != 0
                or model.actuator_delay[i] != 0):
            _unsupported(f"actuator {name!r} has damping, armature or delay")


# ----------------------------------------------------------------------------- kinematics

def _axis_rotation(axis: np.ndarray, angle):
    """Rotation matrix (SX 3x3) by ``angle`` (rad) about the unit ``axis``
    (Rodrigues: I + sin K + (1 - cos) K^2, K = skew(axis))."""
    k = ca.DM([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * ca.mtimes(k, k)


class _Frames:
    """World poses of every body as SX expressions of q (MuJoCo's mj_kinematics).

    ``rot[b]`` (3x3) and ``pos[b]`` (3) are the body frame; ``jac_w[b]`` (3 x nv)
    maps qvel to the body's world angular velocity (rad/s).
    """

    def __init__(self, model: mujoco.MjModel, q):
        nv = model.nv
        self.rot = [ca.SX(ca.DM.eye(3))]
        self.pos = [ca.SX.zeros(3)]
        self.jac_w = [ca.SX.zeros(3, nv)]
        for b in range(1, model.nbody):
            par = int(model.body_parentid[b])
            rot = ca.mtimes(self.rot[par], ca.DM(_quat_mat(model.body_quat[b])))
            pos = self.pos[par] + ca.mtimes(self.rot[par], ca.DM(model.body_pos[b]))
            jac_w = ca.SX(self.jac_w[par])
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                axis = np.asarray(model.jnt_axis[j], dtype=float)
                anchor_local = ca.DM(model.jnt_pos[j])
                qadr, dadr = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
                disp = q[qadr] - float(model.qpos0[qadr])
                axis_w = ca.mtimes(rot, ca.DM(axis))
                if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
                    pos = pos + axis_w * disp
                else:  # hinge: rotate about the anchor
                    anchor = pos + ca.mtimes(rot, anchor_local)
                    rot = ca.mtimes(rot, _axis_rotation(axis, disp))
                    pos = anchor - ca.mtimes(rot, anchor_local)
                    jac_w[:, dadr] = jac_w[:, dadr] + axis_w
            self.rot.append(rot)
            self.pos.append(pos)
            self.jac_w.append(jac_w)

    def point(self, body: int, local) -> ca.SX:
        """World position (3) of a point fixed in ``body`` at local coordinates."""
        return self.pos[body] + ca.mtimes(self.rot[body], ca.DM(np.asarray(local, float)))


# ----------------------------------------------------------------------------- builder

_FUNCTION_OPTIONS = {"cse": True}  # common subexpression elimination: ~15% fewer ops


def _function(name, inputs, outputs, names_in, names_out) -> ca.Function:
    """An SX Function with named inputs/outputs and the module's options."""
    return ca.Function(name, inputs, outputs, names_in, names_out, _FUNCTION_OPTIONS)


class ModelFunctions:
    """CasADi SX functions of one compiled crutch-gait MuJoCo model.

    Sizes: ``nq``, ``nv``, ``na``, ``nu``, ``nx = nq + nv + na`` (5, 5, 6, 6, 16
    for the reference model).  ``x = [qpos, qvel, act]``, ``u = ctrl``.
    Each function is built once, on first access, and cached.

    Functions (inputs -> outputs):
        xdot [x, u] -> [xdot]: [qvel, qacc, act_dot], qacc = M^-1 (tau - c).
        mass_matrix [q] -> [M (nv x nv)];  bias [q, qd] -> [c (nv)] (qfrc_bias).
        generalized_forces [x, u] -> [tau]: qfrc_actuator + qfrc_passive
            (independent of u: forces depend on the activations).
        implicit_residual [x, qdd] -> [M qdd + c - tau] (N or N m per row).
        act_dot [act, u] -> [adot] (1/s); act_dot_smooth the same without the
            clamp of u to [0, 1] (equal on [0, 1]; the collocation uses it).
        contact_kinematics [q, qd] -> [pos (ns x 2), vel (ns x 2)]: rows are the
            contact sites (foot, crutch_tip), columns world x, z (m, m/s).
        ground_reaction_forces [q, qd] -> [F (ns x 2)]: columns Fx, Fy (N, on
            the body, forward and up +).
        contact_heights [q] -> [y (ns)]: height above the ground profile (m).
        muscle_forces [q, qd, act] -> [F (n_muscles)] (N, = actuator_force).
        shoulder_torque [q, qd, act] -> [T]: generalized torque of the
            actuators at the shoulder joint (N m, flexion +).
        joint_moments [x] -> [4]: hip moment of the actuators (muscles), shoulder
            torque of the actuators, passive hip moment, passive shoulder moment
            (N m, flexion +; qfrc_actuator and the joint_passive plugin's moments
            at the joints named ``hip`` and ``shoulder``).
        com [q] -> [x, z]: whole-body centre of mass (m).
        site_position(name) -> Function [q] -> [x, z] of any site (m).
    """

    def __init__(self, model: mujoco.MjModel):
        check_model(model)
        self.model = model
        self.nq, self.nv, self.na = model.nq, model.nv, model.na
        self.nu = n_excitations(model)      # the friction helpers are no controls
        self.nx = self.nq + self.nv + self.na
        J, A = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
        self.joint_names = [_name(model, J, j) for j in range(model.njnt)]
        self.actuator_names = [_name(model, A, i) for i in range(self.nu)]
        self._q = ca.SX.sym("q", self.nq)
        self._qd = ca.SX.sym("qd", self.nv)
        self._act = ca.SX.sym("act", self.na)
        self._u = ca.SX.sym("u", self.nu)
        self._qdd = ca.SX.sym("qdd", self.nv)
        self._strength = ca.SX.sym("strength", self.nu)
        self._x = ca.vertcat(self._q, self._qd, self._act)
        self._frames = _Frames(model, self._q)
        self._site_functions: dict[str, ca.Function] = {}
        self._actuators = [actuator_parameters(model, n) for n in self.actuator_names]
        self.strength = actuator_strengths(model)
        self._contact = (contact_parameters(model) if self._has_instance(CONTACT_INSTANCE)
                         else None)
        self._passive = (joint_passive_parameters(model)
                         if self._has_instance(PASSIVE_INSTANCE) else None)

    def _function(self, name, inputs, outputs, names_in, names_out) -> ca.Function:
        """:func:`_function` with the model's actuator strengths put in."""
        fixed = ca.DM(self.strength)
        outputs = [ca.substitute(o, self._strength, fixed) for o in outputs]
        return _function(name, inputs, outputs, names_in, names_out)

    def _has_instance(self, name: str) -> bool:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_PLUGIN, name) >= 0

    def __repr__(self) -> str:
        return (f"ModelFunctions(nq={self.nq}, nv={self.nv}, na={self.na}, nu={self.nu}, "
                f"joints={self.joint_names}, actuators={self.actuator_names})")

    @cached_property
    def params(self) -> dict:
        """``crutchenv.model.model_parameters`` of the model."""
        return model_parameters(self.model)

    # ------------------------------------------------------------------ rigid body
    def _joint_id(self, name: str) -> int:
        j = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"the model has no joint {name!r}; joints: {self.joint_names}")
        return j

    def _site_id(self, name: str) -> int:
        s = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
        if s < 0:
            names = [_name(self.model, mujoco.mjtObj.mjOBJ_SITE, i)
                     for i in range(self.model.nsite)]
            raise ValueError(f"the model has no site {name!r}; sites: {names}")
        return s

    def _site_pos3(self, name: str) -> ca.SX:
        s = self._site_id(name)
        return self._frames.point(int(self.model.site_bodyid[s]), self.model.site_pos[s])

    @cached_property
    def _inertial(self) -> list[tuple[float, ca.SX, ca.SX, ca.SX, int]]:
        """Per body: (mass, world COM (3), COM position Jacobian (3 x nv),
        world inertia about the COM (3x3), body id)."""
        m, fr, out = self.model, self._frames, []
        for b in range(1, m.nbody):
            com = fr.point(b, m.body_ipos[b])
            rot = ca.mtimes(fr.rot[b], ca.DM(_quat_mat(m.body_iquat[b])))
            inertia = ca.mtimes([rot, ca.DM(np.diag(m.body_inertia[b])), rot.T])
            out.append((float(m.body_mass[b]), com, ca.jacobian(com, self._q), inertia, b))
        return out

    @cached_property
    def _mass_matrix_expr(self) -> ca.SX:
        mass = ca.SX(ca.DM(np.diag(self.model.dof_armature)))
        for mb, _, jv, inertia, b in self._inertial:
            jw = self._frames.jac_w[b]
            mass = mass + mb * ca.mtimes(jv.T, jv) + ca.mtimes([jw.T, inertia, jw])
        return mass

    @cached_property
    def _gravity(self) -> np.ndarray:
        if self.model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY):
            return np.zeros(3)
        return np.asarray(self.model.opt.gravity, dtype=float)

    @cached_property
    def _bias_expr(self) -> ca.SX:
        """c(q, qd) = sum_b m Jv^T (dJv/dt qd - g) + Jw^T (I dJw/dt qd + w x I w):
        the generalized forces of the velocity-product accelerations and of
        gravity (the Lagrange c = d/dq(M qd) qd - dT/dq + dV/dq, in a cheaper
        form; equal to MuJoCo's qfrc_bias)."""
        q, qd = self._q, self._qd
        g = ca.DM(self._gravity)
        c = ca.SX.zeros(self.nv)
        for mb, _, jv, inertia, b in self._inertial:
            jw = self._frames.jac_w[b]
            v, w = ca.mtimes(jv, qd), ca.mtimes(jw, qd)
            acc = ca.mtimes(ca.jacobian(v, q), qd)      # COM acceleration at qdd = 0
            alpha = ca.mtimes(ca.jacobian(w, q), qd)    # angular acceleration at qdd = 0
            c += mb * ca.mtimes(jv.T, acc - g) + ca.mtimes(
                jw.T, ca.mtimes(inertia, alpha) + ca.cross(w, ca.mtimes(inertia, w)))
        return c

    # ------------------------------------------------------------------ forces
    @cached_property
    def _actuator_exprs(self) -> tuple[list[ca.SX], ca.SX]:
        """(actuator_force per actuator, qfrc_actuator (nv))."""
        m, q, qd, act = self.model, self._q, self._qd, self._act
        outputs, tau = [], ca.SX.zeros(self.nv)
        for i, p in enumerate(self._actuators):
            j = int(m.actuator_trnid[i, 0])
            qj, qdj = q[int(m.jnt_qposadr[j])], qd[int(m.jnt_dofadr[j])]
            a = act[int(m.actuator_actadr[i])]
            p = dict(p, strength=self._strength[i])
            if p["plugin"] == _MUSCLE:
                f = forces.muscle_force(qj, qdj, a, p)
            elif p["plugin"] == _SHOULDER:
                f = forces.shoulder_force(qj, qdj, a, p)
            else:
                raise ValueError(f"actuator {self.actuator_names[i]!r}: plugin "
                                 f"{p['plugin']!r} is not a crutchgait actuator; {SUPPORTED}")
            if m.actuator_forcelimited[i]:
                lo, hi = m.actuator_forcerange[i]
                f = ca.fmin(ca.fmax(f, lo), hi)
            outputs.append(f)
            tau[int(m.jnt_dofadr[j])] += float(m.actuator_gear[i, 0]) * f
        return outputs, tau

    @cached_property
    def _joint_passive_exprs(self) -> ca.SX:
        """The joint_passive plugin's moment at each dof (nv), N m."""
        tau = ca.SX.zeros(self.nv)
        if self._passive is None:
            return tau
        p, m = self._passive, self.model
        for k, name in enumerate(p["joints"]):
            j = self._joint_id(name)
            dof = int(m.jnt_dofadr[j])
            tau[dof] += forces.joint_passive_moment(
                self._q[int(m.jnt_qposadr[j])], self._qd[dof], p["k1"][k], p["b"][k],
                p["k2"][k], p["qmin_deg"][k], p["qmax_deg"][k])
        return tau

    @cached_property
    def _contact_exprs(self) -> dict[str, ca.SX]:
        """Per contact site: world x-z position and velocity, height, [Fx, Fy] and
        the generalized force Jp^T [Fx, 0, Fy]; stacked as matrices."""
        names = self._contact["sites"] if self._contact else []
        rows = {"pos": [], "vel": [], "height": [], "grf": []}
        tau = ca.SX.zeros(self.nv)
        c = self._contact
        for s, name in enumerate(names):
            pos = self._site_pos3(name)
            jac = ca.jacobian(pos, self._q)
            vel = ca.mtimes(jac, self._qd)
            ground, slope = forces.ground_profile(pos[0], c["ground_x"], c["ground_z"])
            y = pos[2] - ground
            yd = vel[2] - slope * vel[0]
            fx, fy = forces.contact_force(y, yd, vel[0], c["stiffness"][s], c["damping"][s],
                                          c["friction"][s], c["v0"][s],
                                          c["offground_stiffness"][s])
            tau += ca.mtimes(jac.T, ca.vertcat(fx, 0, fy))
            rows["pos"].append(ca.horzcat(pos[0], pos[2]))
            rows["vel"].append(ca.horzcat(vel[0], vel[2]))
            rows["height"].append(y)
            rows["grf"].append(ca.horzcat(fx, fy))
        out = {k: (ca.vertcat(*v) if v else ca.SX(0, 2 if k != "height" else 1))
               for k, v in rows.items()}
        out["tau"] = tau
        return out

    @cached_property
    def _joint_spring_damper(self) -> ca.SX:
        """MuJoCo's own linear joint springs and dampers (0 in the reference MJCF)."""
        m, tau = self.model, ca.SX.zeros(self.nv)
        for j in range(m.njnt):
            qadr, dof = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
            if m.jnt_stiffness[j]:
                tau[dof] -= float(m.jnt_stiffness[j]) * (self._q[qadr]
                                                         - float(m.qpos_spring[qadr]))
            if m.dof_damping[dof]:
                tau[dof] -= float(m.dof_damping[dof]) * self._qd[dof]
        return tau

    @cached_property
    def _tau_expr(self) -> ca.SX:
        return (self._actuator_exprs[1] + self._joint_passive_exprs
                + self._contact_exprs["tau"] + self._joint_spring_damper)

    def _act_dot(self, clamp: bool) -> ca.SX:
        m, adot = self.model, ca.SX.zeros(self.na)
        for i, p in enumerate(self._actuators):
            adr = int(m.actuator_actadr[i])
            adot[adr] = forces.activation_rate(self._u[int(m.actuator_ctrladr[i])],
                                               self._act[adr], p["tact"], p["tdeact"], clamp)
        return adot

    @cached_property
    def _act_dot_expr(self) -> ca.SX:
        return self._act_dot(clamp=True)

    # ------------------------------------------------------------------ functions
    @cached_property
    def mass_matrix(self) -> ca.Function:
        """[q] -> [M (nv x nv)], the joint-space inertia matrix (kg, kg m, kg m^2)."""
        return self._function("mass_matrix", [self._q], [self._mass_matrix_expr],
                              ["q"], ["M"])

    @cached_property
    def bias(self) -> ca.Function:
        """[q, qd] -> [c]: Coriolis/centrifugal + gravity, MuJoCo's qfrc_bias
        (M qdd + c = tau)."""
        return self._function("bias", [self._q, self._qd], [self._bias_expr],
                              ["q", "qd"], ["c"])

    @cached_property
    def generalized_forces(self) -> ca.Function:
        """[x, u] -> [tau]: qfrc_actuator + qfrc_passive (u is not used)."""
        return self._function("generalized_forces", [self._x, self._u], [self._tau_expr],
                              ["x", "u"], ["tau"])

    @cached_property
    def act_dot(self) -> ca.Function:
        """[act, u] -> [adot] (1/s), He et al. activation dynamics."""
        return self._function("act_dot", [self._act, self._u], [self._act_dot_expr],
                              ["act", "u"], ["adot"])

    @cached_property
    def act_dot_smooth(self) -> ca.Function:
        """act_dot without the clamp of u to [0, 1]: equal to it on [0, 1] and
        smooth at the bounds (what the collocation uses)."""
        return self._function("act_dot_smooth", [self._act, self._u], [self._act_dot(clamp=False)],
                              ["act", "u"], ["adot"])

    @cached_property
    def xdot(self) -> ca.Function:
        """[x, u] -> [xdot] = [qvel, qacc, act_dot], qacc = M^-1 (tau - c)."""
        qacc = ca.solve(self._mass_matrix_expr, self._tau_expr - self._bias_expr)
        return self._function("xdot", [self._x, self._u],
                              [ca.vertcat(self._qd, qacc, self._act_dot_expr)],
                              ["x", "u"], ["xdot"])

    @cached_property
    def implicit_residual(self) -> ca.Function:
        """[x, qdd] -> [r] = M(q) qdd + c(q, qd) - tau(x) (N or N m per dof)."""
        return self._function("implicit_residual", [self._x, self._qdd],
                              [self._residual_expr], ["x", "qdd"], ["r"])

    @cached_property
    def implicit_residual_with_strength(self) -> ca.Function:
        """[x, qdd, strength] -> [r]: ``implicit_residual`` with the actuators'
        strength factors (nu, 0..1; ``self.strength`` are the model's) an input."""
        return _function("implicit_residual_with_strength",
                         [self._x, self._qdd, self._strength], [self._residual_expr],
                         ["x", "qdd", "strength"], ["r"])

    @cached_property
    def _residual_expr(self) -> ca.SX:
        return ca.mtimes(self._mass_matrix_expr, self._qdd) + self._bias_expr - self._tau_expr

    @cached_property
    def contact_kinematics(self) -> ca.Function:
        """[q, qd] -> [pos, vel] of the contact sites (rows in the contact plugin's
        order, foot then crutch_tip; columns world x, z; m and m/s)."""
        e = self._contact_exprs
        return self._function("contact_kinematics", [self._q, self._qd], [e["pos"], e["vel"]],
                              ["q", "qd"], ["pos", "vel"])

    @cached_property
    def ground_reaction_forces(self) -> ca.Function:
        """[q, qd] -> [F]: rows contact sites, columns Fx, Fy (N, on the body)."""
        return self._function("ground_reaction_forces", [self._q, self._qd],
                              [self._contact_exprs["grf"]], ["q", "qd"], ["F"])

    @cached_property
    def contact_heights(self) -> ca.Function:
        """[q] -> [y]: each contact site's height above the ground profile (m)."""
        return self._function("contact_heights", [self._q], [self._contact_exprs["height"]],
                              ["q"], ["y"])

    @property
    def contact_sites(self) -> list[str]:
        """Names of the contact sites, the row order of the contact functions."""
        return list(self._contact["sites"]) if self._contact else []

    def _muscle_indices(self) -> list[int]:
        return [i for i, p in enumerate(self._actuators) if p["plugin"] == _MUSCLE]

    @cached_property
    def muscle_forces(self) -> ca.Function:
        """[q, qd, act] -> [F]: force of each muscle actuator (N, tension +)."""
        f = self._actuator_exprs[0]
        out = ca.vertcat(*[f[i] for i in self._muscle_indices()]) if f else ca.SX(0, 1)
        return self._function("muscle_forces", [self._q, self._qd, self._act], [out],
                              ["q", "qd", "act"], ["F"])

    def _dof(self, joint: str) -> int:
        return int(self.model.jnt_dofadr[self._joint_id(joint)])

    @cached_property
    def shoulder_torque(self) -> ca.Function:
        """[q, qd, act] -> [T]: actuator torque at the ``shoulder`` joint (N m,
        flexion +; sum of gear x actuator_force)."""
        tau = self._actuator_exprs[1][self._dof("shoulder")]
        return self._function("shoulder_torque", [self._q, self._qd, self._act], [tau],
                              ["q", "qd", "act"], ["T"])

    @cached_property
    def joint_moments(self) -> ca.Function:
        """[x] -> [hip actuator (muscle) moment, shoulder actuator torque, passive
        hip moment, passive shoulder moment] (N m, flexion +)."""
        hip, sh = self._dof("hip"), self._dof("shoulder")
        act, pas = self._actuator_exprs[1], self._joint_passive_exprs
        return self._function("joint_moments", [self._x],
                              [ca.vertcat(act[hip], act[sh], pas[hip], pas[sh])],
                              ["x"], ["moments"])

    @cached_property
    def com(self) -> ca.Function:
        """[q] -> [x, z]: the whole-body centre of mass (m)."""
        total = sum(mb for mb, *_ in self._inertial)
        c = sum(mb * com for mb, com, *_ in self._inertial) / total
        return self._function("com", [self._q], [ca.vertcat(c[0], c[2])], ["q"], ["com"])

    def site_position(self, name: str) -> ca.Function:
        """Function [q] -> [x, z] (m) of the site ``name`` (foot, crutch_tip, hip,
        shoulder or any other)."""
        if name not in self._site_functions:
            pos = self._site_pos3(name)
            self._site_functions[name] = _function(
                f"site_{name}", [self._q], [ca.vertcat(pos[0], pos[2])], ["q"], ["pos"])
        return self._site_functions[name]


def actuator_strengths(model: mujoco.MjModel) -> np.ndarray:
    """The ``strength`` factor (0..1) of each excitation's actuator, from the
    plugin config, in actuator order (nu)."""
    A = mujoco.mjtObj.mjOBJ_ACTUATOR
    return np.array([float(actuator_parameters(model, _name(model, A, i))["strength"])
                     for i in range(n_excitations(model))])


def model_functions(model: mujoco.MjModel) -> ModelFunctions:
    """CasADi functions of the compiled crutch-gait model ``model``.

    Raises ValueError for a model the builder cannot represent exactly (a ball
    or free joint, a hinge not about +-y, a slide with a y component, ...): the
    message says what is supported.  See :class:`ModelFunctions`.
    """
    if not isinstance(model, mujoco.MjModel):
        raise ValueError(f"model_functions needs a compiled mujoco.MjModel, got "
                         f"{type(model).__name__} (use crutchenv.load_model(...))")
    return ModelFunctions(model)
