"""The CasADi model (optimize.model_functions) against MuJoCo with the C plugins.

Random states and controls, every model variant the OCP uses (contact on and
off, both SCI presets and a partial one, a scaled body, another crutch length,
a stepped and sloped ground), vectorized with Function.map; the AD Jacobian of
xdot against central finite differences of mj_forward; models the builder must
reject; and a model with an extra segment (a foot on an ankle hinge).
"""

from __future__ import annotations

import casadi as ca
import mujoco
import numpy as np
import pytest

import crutchenv
from crutchenv.model import load_model, load_spec, plugin_outputs
from optimize import ModelFunctions, model_functions
from optimize.dynamics import actuator_strengths

N_STATES = 1000
RTOL = 1e-9

VARIANTS = {
    "low": {},
    "no_contact": {"contact": "none"},
    "high": {"sci": "high"},
    "hip_half": {"hip_strength": 0.5},
    "scaled_body": {"mass": 60.0, "height": 1.65},
    "short_crutch": {"crutch_length": 1.30},
    "raised_ground": {"ground": 0.05},
    "stepped_ground": {"ground": ([-0.6, 0.0, 0.4, 0.42, 1.0, 1.6],
                                  [0.02, 0.0, 0.08, 0.16, 0.16, -0.05])},
}

# sampling ranges per joint (m or rad; velocities m/s or rad/s, std dev)
Q_RANGE = {"root_x": (-1.0, 1.8), "trunk": (-0.8, 0.6), "hip": (-0.75, 1.2),
           "shoulder": (-1.3, 2.3)}
QD_STD = {"root_x": 1.0, "root_z": 0.4, "trunk": 1.5, "hip": 3.0, "shoulder": 5.0}


# ----------------------------------------------------------------------------- helpers

def close(actual, expected, rtol=RTOL, scale=None):
    """|actual - expected| <= rtol * max(1, |expected|) elementwise (or * scale)."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    ref = np.maximum(1.0, np.abs(expected) if scale is None else scale)
    err = np.abs(actual - expected) / ref
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= rtol, (f"max relative error {err.max():.3g} at {worst}: "
                               f"{actual[worst]!r} vs {expected[worst]!r}")


def batch(fun: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    """Evaluate ``fun`` at n points (each arg (n, k)) with fun.map(n); outputs
    come back as (n, rows) for vectors and (n, rows, cols) for matrices."""
    n = args[0].shape[0]
    outs = fun.map(n)(*[a.T for a in args])
    outs = outs if isinstance(outs, tuple) else (outs,)
    result = []
    for k, out in enumerate(outs):
        rows, cols = fun.size_out(k)
        arr = np.array(out).reshape(rows, n, cols).transpose(1, 0, 2)
        result.append(arr[:, :, 0] if cols == 1 else arr)
    return result


def sample(mf: ModelFunctions, n: int, rng: np.random.Generator,
           height=(-0.03, 0.1), u_range=(0.0, 1.0)):
    """n random (x, u): the lowest contact site at a height in ``height`` (m);
    about a third have the lowest site in the ground and the other within 3 cm
    above it (double support)."""
    m, pool = mf.model, 20 * n
    q = np.zeros((pool, mf.nq))
    qd = np.zeros((pool, mf.nv))
    for j, name in enumerate(mf.joint_names):
        lo, hi = Q_RANGE.get(name, (-0.6, 0.6))
        q[:, m.jnt_qposadr[j]] = rng.uniform(lo, hi, pool)
        qd[:, m.jnt_dofadr[j]] = rng.normal(0.0, QD_STD.get(name, 2.0), pool)
    pick = np.arange(n)
    if mf.contact_sites:
        iz = m.jnt_qposadr[mf.joint_names.index("root_z")]
        y = batch(mf.contact_heights, q)[0]
        both = np.flatnonzero(y.max(axis=1) - y.min(axis=1) < 0.03)[: n // 3]
        target = rng.uniform(*height, pool)
        target[both] = rng.uniform(height[0], 0.0, both.size)
        q[:, iz] += target - y.min(axis=1)
        pick = np.concatenate([both, np.setdiff1d(np.arange(pool), both)[: n - both.size]])
    act = rng.uniform(0.0, 1.0, (n, mf.na))
    u = rng.uniform(*u_range, (n, mf.nu))
    return np.hstack([q[pick], qd[pick], act]), u


def mujoco_reference(m: mujoco.MjModel, x: np.ndarray, u: np.ndarray) -> dict:
    """mj_forward at each state: every quantity the CasADi functions compute."""
    d = mujoco.MjData(m)
    nq, nv = m.nq, m.nv
    out: dict[str, list] = {}
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in ("foot", "crutch_tip",
                                                                       "hip", "shoulder")]
    jac = np.zeros((3, nv))
    dof = {name: m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]
           for name in ("hip", "shoulder")}
    for xi, ui in zip(x, u):
        d.qpos[:], d.qvel[:], d.act[:] = xi[:nq], xi[nq:nq + nv], xi[nq + nv:]
        d.ctrl[:len(ui)] = ui                   # the excitations (friction helpers follow)
        mujoco.mj_forward(m, d)
        mass = np.zeros((nv, nv))
        mujoco.mj_fullM(m, d, mass)
        po = plugin_outputs(m, d)
        vel = []
        for s in sites[:2]:
            mujoco.mj_jacSite(m, d, jac, None, s)
            vel.append((jac @ d.qvel)[[0, 2]])
        row = {
            "qacc": d.qacc.copy(), "act_dot": d.act_dot.copy(), "M": mass,
            "bias": d.qfrc_bias.copy(), "tau": d.qfrc_actuator + d.qfrc_passive,
            "grf": np.array([po["grf_foot"], po["grf_crutch_tip"]]),
            "height": np.array([po["height_foot"], po["height_crutch_tip"]]),
            "actuator_force": d.actuator_force.copy(),
            "moments": np.array([d.qfrc_actuator[dof["hip"]], d.qfrc_actuator[dof["shoulder"]],
                                 po["passive_hip"], po["passive_shoulder"]]),
            "site_pos": d.site_xpos[sites][:, [0, 2]].copy(),
            "site_vel": np.array(vel), "com": d.subtree_com[0][[0, 2]].copy(),
        }
        for k, v in row.items():
            out.setdefault(k, []).append(v)
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module", params=list(VARIANTS))
def case(request):
    """(ModelFunctions, x, u, MuJoCo reference) for one model variant."""
    m = load_model(**VARIANTS[request.param])
    mf = model_functions(m)
    rng = np.random.default_rng(list(VARIANTS).index(request.param))
    x, u = sample(mf, N_STATES, rng)
    return mf, x, u, mujoco_reference(m, x, u)


# ----------------------------------------------------------------------------- API

def test_api_sizes_and_names():
    mf = model_functions(load_model())
    assert (mf.nq, mf.nv, mf.na, mf.nu, mf.nx) == (5, 5, 6, 6, 16)
    assert mf.joint_names == list(crutchenv.JOINTS)
    assert mf.actuator_names == list(crutchenv.ACTUATORS)
    assert mf.contact_sites == ["foot", "crutch_tip"]
    assert mf.params["actuators"]["glutei"]["gear"] == pytest.approx(-0.062)
    assert mf.xdot is mf.xdot  # built once, cached
    assert mf.xdot.size_in(0) == (16, 1) and mf.xdot.size_in(1) == (6, 1)
    assert mf.implicit_residual.name_in() == ["x", "qdd"]
    assert mf.contact_kinematics.size_out(0) == (2, 2)
    assert mf.ground_reaction_forces.size_out(0) == (2, 2)
    assert mf.site_position("hip") is mf.site_position("hip")
    with pytest.raises(ValueError, match="no site"):
        mf.site_position("nose")
    with pytest.raises(ValueError, match="MjModel"):
        model_functions(load_spec())


# ----------------------------------------------------------------------------- values

def test_xdot_matches_mujoco(case):
    mf, x, u, ref = case
    xdot = batch(mf.xdot, x, u)[0]
    close(xdot[:, :mf.nq], x[:, mf.nq:mf.nq + mf.nv])
    close(xdot[:, mf.nq:mf.nq + mf.nv], ref["qacc"])
    close(xdot[:, mf.nq + mf.nv:], ref["act_dot"])
    close(batch(mf.act_dot, x[:, mf.nq + mf.nv:], u)[0], ref["act_dot"])
    # the collocation's unclamped version: the same on [0, 1] (u here is in [0, 1])
    assert np.all((u >= 0) & (u <= 1))
    close(batch(mf.act_dot_smooth, x[:, mf.nq + mf.nv:], u)[0], ref["act_dot"])


def test_rigid_body_matches_mujoco(case):
    mf, x, _, ref = case
    q, qd = x[:, :mf.nq], x[:, mf.nq:mf.nq + mf.nv]
    close(batch(mf.mass_matrix, q)[0], ref["M"])
    close(batch(mf.bias, q, qd)[0], ref["bias"])
    close(batch(mf.com, q)[0], ref["com"])
    for k, name in enumerate(("foot", "crutch_tip", "hip", "shoulder")):
        close(batch(mf.site_position(name), q)[0], ref["site_pos"][:, k])


def test_forces_match_plugins(case):
    mf, x, u, ref = case
    nq, nv = mf.nq, mf.nv
    q, qd, act = x[:, :nq], x[:, nq:nq + nv], x[:, nq + nv:]
    tau = batch(mf.generalized_forces, x, u)[0]
    close(tau, ref["tau"])
    close(batch(mf.ground_reaction_forces, q, qd)[0], ref["grf"])
    close(batch(mf.contact_heights, q)[0], ref["height"])
    pos, vel = batch(mf.contact_kinematics, q, qd)
    close(pos, ref["site_pos"][:, :2])
    close(vel, ref["site_vel"])
    close(batch(mf.muscle_forces, q, qd, act)[0], ref["actuator_force"][:, :4])
    close(batch(mf.shoulder_torque, q, qd, act)[0][:, 0],
          ref["actuator_force"][:, 4] + ref["actuator_force"][:, 5])
    close(batch(mf.joint_moments, x)[0], ref["moments"])
    # the implicit form holds at MuJoCo's accelerations
    r = batch(mf.implicit_residual, x, ref["qacc"])[0]
    scale = np.abs(tau) + np.abs(ref["bias"]) + np.abs(ref["M"] @ ref["qacc"][..., None])[..., 0]
    close(r, np.zeros_like(r), scale=scale)


@pytest.mark.parametrize("variant", ["high", "hip_half"])
def test_one_residual_serves_every_strength(variant):
    """The OCP's residual (implicit_residual_with_strength), built from the
    full-strength model and given another body's actuator strengths, holds at
    that body's MuJoCo accelerations: one NLP serves every SCI level and hip
    strength (optimize/ocp.py).  At the builder's own strengths it is
    implicit_residual."""
    full = model_functions(load_model())
    m = load_model(**VARIANTS[variant])
    strength = actuator_strengths(m)
    assert not np.array_equal(strength, full.strength)
    x, u = sample(full, 200, np.random.default_rng(7))
    ref = mujoco_reference(m, x, u)
    r = np.array(full.implicit_residual_with_strength.map(len(x))(
        x.T, ref["qacc"].T, strength)).T
    scale = (np.abs(ref["tau"]) + np.abs(ref["bias"])
             + np.abs(ref["M"] @ ref["qacc"][..., None])[..., 0])
    close(r, np.zeros_like(r), scale=scale)
    own = np.array(full.implicit_residual_with_strength.map(len(x))(
        x.T, ref["qacc"].T, full.strength)).T
    assert np.array_equal(own, batch(full.implicit_residual, x, ref["qacc"])[0])


def test_samples_cover_contact_and_shoulder_box(case):
    """The random states exercise what the tests claim: contact on and off,
    both passive stops, shoulder arguments outside the fit's box."""
    mf, x, _, ref = case
    y = ref["height"]
    assert 0.25 < (y < 0).mean() < 0.6 and (y < 0).all(axis=1).sum() > 100
    if mf.contact_sites and mf.params["contact"]["stiffness"][0] > 0:
        assert np.abs(ref["grf"][:, :, 1]).max() > 500
    hip, sh = x[:, 3], x[:, 4]
    assert (hip < np.radians(-30)).any() and (sh > np.radians(120)).any()
    assert (sh < np.radians(-60)).any() and (np.abs(x[:, 9]) > np.radians(500)).any()


# ----------------------------------------------------------------------------- derivatives

def _mujoco_fd_jacobian(m, x, u, h=1e-6):
    """Central differences of [qvel, qacc, act_dot] from mj_forward, wrt x and u."""
    d = mujoco.MjData(m)
    nq, nv = m.nq, m.nv

    def f(xv, uv):
        d.qpos[:], d.qvel[:], d.act[:] = xv[:nq], xv[nq:nq + nv], xv[nq + nv:]
        d.ctrl[:len(uv)] = uv
        mujoco.mj_forward(m, d)
        return np.concatenate([d.qvel, d.qacc, d.act_dot])

    jx = np.zeros((x.size, x.size))
    ju = np.zeros((x.size, u.size))
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        jx[:, i] = (f(x + e, u) - f(x - e, u)) / (2 * h)
    for i in range(u.size):
        e = np.zeros(u.size)
        e[i] = h
        ju[:, i] = (f(x, u + e) - f(x, u - e)) / (2 * h)
    return jx, ju


@pytest.mark.parametrize("variant", ["low", "high"])
def test_jacobian_matches_mujoco_finite_differences(variant):
    m = load_model(**VARIANTS[variant])
    mf = model_functions(m)
    xs, us = ca.SX.sym("x", mf.nx), ca.SX.sym("u", mf.nu)
    f = mf.xdot(xs, us)
    jac = ca.Function("xdot_jac", [xs, us], [ca.jacobian(f, xs), ca.jacobian(f, us)])
    x, u = sample(mf, 10, np.random.default_rng(7), height=(-0.025, 0.05),
                  u_range=(0.05, 0.95))
    for xi, ui in zip(x, u):
        jx, ju = (np.array(v) for v in jac(xi, ui))
        fx, fu = _mujoco_fd_jacobian(m, xi, ui)
        close(jx, fx, rtol=1e-5)
        close(ju, fu, rtol=1e-5)


# ----------------------------------------------------------------------------- other trees

def _mjcf(joint: str) -> str:
    return f"""<mujoco><worldbody><body pos="0 0 1">
      {joint}<geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.05"/>
    </body></worldbody></mujoco>"""


@pytest.mark.parametrize("joint, message", [
    ('<joint type="ball"/>', "ball joint"),
    ('<freejoint/>', "free joint"),
    ('<joint type="hinge" axis="0 0 1"/>', "not along"),
    ('<joint type="hinge" axis="1 0 0"/>', "not along"),
    ('<joint type="slide" axis="0 1 0"/>', "y component"),
    ('<joint type="hinge" axis="0 1 0" range="-1 1"/>', "range"),
])
def test_unsupported_models_are_rejected(joint, message):
    m = mujoco.MjModel.from_xml_string(_mjcf(joint))
    with pytest.raises(ValueError, match=message) as err:
        model_functions(m)
    assert "supported" in str(err.value)


@pytest.mark.parametrize("edit, message", [
    (lambda x: x.replace('pos="0 0 1"', 'pos="0 0 1" gravcomp="1"'), "gravcomp"),
    (lambda x: x.replace('axis="0 1 0"', 'axis="0 1 0" frictionloss="1"'), "frictionloss"),
    (lambda x: x.replace("<mujoco>", '<mujoco><option density="1.2"/>'), "fluid"),
    (lambda x: x.replace("<mujoco>", '<mujoco><option><flag damper="disable"/></option>'),
     "mjDSBL_DAMPER"),
])
def test_unsupported_bodies_dofs_and_options_are_rejected(edit, message):
    xml = edit(_mjcf('<joint type="hinge" axis="0 1 0"/>').replace(
        '<geom ', '<geom contype="0" conaffinity="0" '))      # no native contacts
    with pytest.raises(ValueError, match=message) as err:
        model_functions(mujoco.MjModel.from_xml_string(xml))
    assert "supported" in str(err.value)


def test_tilted_body_frame_and_native_contact_are_rejected():
    xml = _mjcf('<joint type="hinge" axis="0 1 0"/>').replace(
        'pos="0 0 1"', 'pos="0 0 1" euler="0.3 0 0"')
    with pytest.raises(ValueError, match="x-z plane"):
        model_functions(mujoco.MjModel.from_xml_string(xml))
    with pytest.raises(ValueError, match="native"):
        model_functions(load_model(contact="native"))


def _model_with_foot() -> mujoco.MjModel:
    """The reference model plus a foot segment on an ankle hinge (axis +y, a
    body frame and inertia frame rotated about y), with armature, damping and a
    joint spring: no plugin changed."""
    spec = load_spec()
    legs = spec.body("legs")
    foot = legs.add_body(name="foot_segment", pos=[0.01, 0.0, -0.90],
                         quat=[np.cos(0.2), 0.0, np.sin(0.2), 0.0])
    foot.mass = 1.2
    foot.ipos = [0.06, 0.0, -0.03]
    foot.iquat = [np.cos(0.4), 0.0, np.sin(0.4), 0.0]
    foot.inertia = [0.004, 0.006, 0.003]
    foot.add_joint(name="ankle", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0],
                   pos=[0.0, 0.0, 0.02], ref=0.1, armature=0.01, damping=[0.5, 0.0, 0.0],
                   stiffness=[3.0, 0.0, 0.0], springref=0.05)
    foot.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.05, 0.02],
                  contype=0, conaffinity=0)
    spec.joint("trunk").armature = 0.05
    return spec.compile()


def test_extra_segment_matches_mujoco():
    m = _model_with_foot()
    mf = model_functions(m)
    assert (mf.nq, mf.nx) == (6, 18) and "ankle" in mf.joint_names
    assert m.dof_damping.any() and m.jnt_stiffness.any() and m.dof_armature.any()
    x, u = sample(mf, 300, np.random.default_rng(3))
    ref = mujoco_reference(m, x, u)
    q, qd = x[:, :mf.nq], x[:, mf.nq:mf.nq + mf.nv]
    close(batch(mf.mass_matrix, q)[0], ref["M"])
    close(batch(mf.bias, q, qd)[0], ref["bias"])
    close(batch(mf.generalized_forces, x, u)[0], ref["tau"])
    close(batch(mf.xdot, x, u)[0][:, mf.nq:], np.hstack([ref["qacc"], ref["act_dot"]]))
    close(batch(mf.com, q)[0], ref["com"])
