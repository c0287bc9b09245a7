"""The C plugins against an independent numpy implementation of docs/model.md.

For random states (z, zdot, a) and controls u, with the foot and the crutch tip
above and below the ground, the generalized forces MuJoCo gets from the plugins
(``qfrc_actuator``, ``qfrc_passive``) and ``act_dot`` must equal docs/model.md's
formulas (sections 3-7) to 1e-10 relative.  The reference below is written from
docs/model.md, not from the C sources; it takes its parameter *values* from
``crutchenv.model_parameters(m)`` (so the test binds the equations) and the site
positions, velocities and Jacobians from its own planar forward kinematics (so
MuJoCo's kinematics are checked too).  ``test_model.py`` checks the values.

Also here: the plugin library's build, cache and load errors.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest

import crutchenv
from crutchenv import plugins
from crutchenv.model import ACTUATORS, JOINTS, MUSCLES

RTOL = 1e-10
STEP_GROUND = ([-0.5, 0.0, 0.4, 0.42, 1.0], [0.0, 0.0, 0.08, 0.2, 0.2])  # ramp, then a step

VARIANTS = {
    "low": {},
    "high": {"sci": "high"},
    "hip_half": {"hip_strength": 0.5},
    "per_muscle": {"hip_strength": [1.0, 0.3, 0.7, 0.0]},
    "per_muscle_map": {"hip_strength": {"glutei": 0.25}},
    "small_body": {"mass": 60.0, "height": 1.65},
    "short_crutch": {"crutch_length": 1.30},
    "raised_ground": {"ground": 0.1},
    "step_ground": {"ground": STEP_GROUND},
}


# ------------------------------------------------------------------ planar kinematics

def _rot(theta: float, v) -> np.ndarray:
    """Rotate the sagittal vector v = (x, z) by theta (rad) about the -y axis
    (counter-clockwise seen with x to the right and z up)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _perp(v) -> np.ndarray:
    """d/dtheta of R(theta) r where v = R(theta) r: (-v_z, v_x)."""
    return np.array([-v[1], v[0]])


def _xz(vec3) -> np.ndarray:
    vec3 = np.asarray(vec3, dtype=float)
    assert vec3[1] == 0.0, "the model must be planar (no y offsets)"
    return vec3[[0, 2]]


def site_kinematics(params: dict, q, qd) -> dict:
    """Sagittal position (m), velocity (m/s) and Jacobian (2 x 5) of the sites
    ``foot`` and ``crutch_tip`` from the body/site offsets of ``params``
    (model_parameters) and qpos = [root_x, root_z, trunk, hip, shoulder].

    Slides move the trunk origin by (q - qpos0); the trunk hinge turns the trunk
    by q[2]; legs (hip, q[3]) and arms (shoulder, q[4]) hang from the trunk.
    """
    bodies, sites, joints = params["bodies"], params["sites"], params["joints"]
    for b in ("trunk", "legs", "arms"):
        assert bodies[b]["quat"] == [1.0, 0.0, 0.0, 0.0]
    assert bodies["legs"]["parent"] == "trunk" and bodies["arms"]["parent"] == "trunk"
    for j in JOINTS:
        assert joints[j]["pos"] == [0.0, 0.0, 0.0]
    origin = _xz(bodies["trunk"]["pos"]) + np.array(
        [q[0] - joints["root_x"]["qpos0"], q[1] - joints["root_z"]["qpos0"]])
    out = {}
    for site, body, k in (("foot", "legs", 3), ("crutch_tip", "arms", 4)):
        assert sites[site]["body"] == body
        child = origin + _rot(q[2], _xz(bodies[body]["pos"]))
        pos = child + _rot(q[2] + q[k], _xz(sites[site]["pos"]))
        jac = np.zeros((2, 5))
        jac[:, 0] = [1.0, 0.0]
        jac[:, 1] = [0.0, 1.0]
        jac[:, 2] = _perp(pos - origin)
        jac[:, k] = _perp(pos - child)
        out[site] = (pos, jac @ qd, jac)
    return out


# ------------------------------------------------------------- docs/model.md laws

def ground_height(contact: dict, x: float) -> tuple[float, float]:
    """Ground height (m) and slope dz/dx at x: piecewise linear through the
    breakpoints, constant beyond the ends; one flat height if no breakpoints."""
    gx, gz = np.asarray(contact["ground_x"]), np.asarray(contact["ground_z"])
    if gx.size == 0:
        return float(gz[0]), 0.0
    j = np.searchsorted(gx, x, side="right")
    slope = 0.0 if j == 0 or j == gx.size else (gz[j] - gz[j - 1]) / (gx[j] - gx[j - 1])
    return float(np.interp(x, gx, gz)), float(slope)


def contact_force(contact: dict, s: int, y: float, xd: float, yd: float):
    """docs/model.md sec. 3 at site index s: (Fx, Fy) in N, up and forward +.
    ``y`` m (negative = penetration), ``yd`` its rate, ``xd`` sliding speed."""
    k, b = contact["stiffness"][s], contact["damping"][s]
    mu, v0 = contact["friction"][s], contact["v0"][s]
    c = contact["offground_stiffness"][s]
    d = max(0.0, -y)
    fy = (k * d**3 - c * y) * (1.0 - b * yd)
    fx = -mu * fy * np.tanh(xd / (2.0 * v0))
    return fx, fy


def muscle_force(p: dict, q_hip: float, qd_hip: float, a: float) -> float:
    """docs/model.md sec. 4 Hill muscle with rigid tendon: force (N, tension +)."""
    d = p["gear"]
    lce = (p["l0"] - d * q_hip - p["seeslack"]) / p["lceopt"]
    vce = -d * qd_hip / p["lceopt"]
    f1 = np.exp(-(((lce - 1.0) / p["width"]) ** 2))
    vmax, arel, gmax = p["vmax"], p["arel"], p["gmax"]
    if vce < 0:
        f2 = (vmax + vce) / (vmax - vce / arel)
    else:
        c3 = vmax * arel * (gmax - 1.0) / (arel + 1.0)
        f2 = (gmax * vce + c3) / (vce + c3)
    fpee = p["kpee"] * max(0.0, lce - p["peeslack"]) ** 2
    return p["fmax"] * (p["strength"] * a * f1 * f2 + fpee + p["damping"] * vce)


def _softplus(y, eps):
    """Smooth max(0, y): 0.5 (y + sqrt(y^2 + eps^2))."""
    return 0.5 * (y + np.sqrt(y * y + eps * eps))


def _softclamp(x, lo, hi, eps):
    return lo + _softplus(x - lo, eps) - _softplus(x - hi, eps)


def shoulder_polynomial(coef, q_deg, w_deg):
    """docs/model.md sec. 5 torque surface (N m), q in deg, w in deg/s, unclamped."""
    p00, p10, p01, p20, p11, p02, p21, p12, p03 = coef
    q, w = q_deg, w_deg
    return (p00 + p10 * q + p01 * w + p20 * q**2 + p11 * q * w + p02 * w**2
            + p21 * q**2 * w + p12 * q * w**2 + p03 * w**3)


def shoulder_max_torque(p: dict, q: float, qd: float) -> float:
    """Sign-safe surface: arguments held smoothly to the fit's box, the result
    kept smoothly on the side of ``sign`` (flexor >= 0, extensor <= 0); N m."""
    qd_deg = np.rad2deg(qd)
    lo, hi = p["angle_range_deg"]
    wmax = p["velocity_max_deg"]
    qc = _softclamp(np.rad2deg(q), lo, hi, p["smooth_angle_deg"])
    wc = _softclamp(qd_deg, -wmax, wmax, p["smooth_velocity_deg"])
    t = shoulder_polynomial(p["coef"], qc, wc)
    return p["sign"] * _softplus(p["sign"] * t, p["smooth_torque"])


def activation_rate(p: dict, u: float, a: float) -> float:
    """docs/model.md sec. 6: adot (1/s), u clamped to [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return (u - a) * (u / p["tact"] + (1.0 - u) / p["tdeact"])


def passive_moment(jp: dict, j: int, q: float, qd: float) -> float:
    """docs/model.md sec. 7 passive moment (N m) of joint index j of the plugin."""
    qmin, qmax = np.deg2rad(jp["qmin_deg"][j]), np.deg2rad(jp["qmax_deg"][j])
    return (-jp["k1"][j] * q - jp["b"][j] * qd
            + jp["k2"][j] * max(0.0, qmin - q) ** 2 - jp["k2"][j] * max(0.0, q - qmax) ** 2)


def reference(params: dict, q, qd, act, ctrl) -> dict:
    """Generalized forces of docs/model.md at one state, with per-dof scales.

    Returns qfrc_actuator, qfrc_passive (N or N m per dof), act_dot (1/s),
    grf {site: (Fx, Fy)}, height {site: y}, passive {joint: M}, and for each
    generalized force the sum of the absolute contributions (for the relative
    tolerance of a sum that may cancel).
    """
    nv = len(JOINTS)
    qa, qa_abs = np.zeros(nv), np.zeros(nv)
    qp, qp_abs = np.zeros(nv), np.zeros(nv)
    act_dot = np.zeros(len(ACTUATORS))
    for i, name in enumerate(ACTUATORS):
        p = params["actuators"][name]
        dof = JOINTS.index(p["joint"])
        if name in MUSCLES:
            f = muscle_force(p, q[dof], qd[dof], act[i])
        else:
            f = p["strength"] * act[i] * shoulder_max_torque(p, q[dof], qd[dof])
        qa[dof] += p["gear"] * f
        qa_abs[dof] += abs(p["gear"] * f)
        act_dot[i] = activation_rate(p, ctrl[i], act[i])
    contact = params["contact"]
    kin = site_kinematics(params, q, qd)
    grf, height, slopes = {}, {}, {}
    for s, site in enumerate(contact["sites"]):
        pos, vel, jac = kin[site]
        g, slope = ground_height(contact, pos[0])
        y = pos[1] - g
        f = np.array(contact_force(contact, s, y, vel[0], vel[1] - slope * vel[0]))
        qp += jac.T @ f
        qp_abs += np.abs(jac.T) @ np.abs(f)
        grf[site], height[site], slopes[site] = f, y, slope
    jp = params["joint_passive"]
    passive = {}
    for j, joint in enumerate(jp["joints"]):
        dof = JOINTS.index(joint)
        m = passive_moment(jp, j, q[dof], qd[dof])
        qp[dof] += m
        qp_abs[dof] += abs(m)
        passive[joint] = m
    return {"qfrc_actuator": qa, "qfrc_actuator_abs": qa_abs, "qfrc_passive": qp,
            "qfrc_passive_abs": qp_abs, "act_dot": act_dot, "grf": grf,
            "height": height, "slope": slopes, "passive": passive}


# ------------------------------------------------------------------ random states

def random_states(params: dict, rng, n: int):
    """n random (q, qd, act, ctrl); each puts the foot or the crutch tip (in
    turn) between 4 cm below and 3 cm above the ground under it, so both
    contacts are seen on and off.  Hip and shoulder angles reach past their
    passive ranges and the muscles' PEE slack lengths."""
    contact = params["contact"]
    for i in range(n):
        q = np.array([rng.uniform(-1.0, 1.5), 0.0, rng.uniform(-1.0, 0.6),
                      rng.uniform(-1.3, 3.0), rng.uniform(-1.4, 2.5)])
        qd = rng.uniform(-1, 1, 5) * np.array([2.0, 1.0, 5.0, 8.0, 8.0])
        site = ("foot", "crutch_tip")[i % 2]
        pos = site_kinematics(params, q, qd)[site][0]
        g, _ = ground_height(contact, pos[0])
        q[1] = rng.uniform(-0.04, 0.03) - (pos[1] - g)   # site height target
        act = rng.uniform(0.0, 1.0, len(ACTUATORS))
        ctrl = rng.uniform(-0.1, 1.1, len(ACTUATORS))
        yield q, qd, act, ctrl


def evaluate(m, d, q, qd, act, ctrl):
    """mj_forward at a state; returns crutchenv.plugin_outputs."""
    d.qpos[:], d.qvel[:], d.act[:] = q, qd, act
    d.ctrl[:len(ctrl)] = ctrl          # the excitations (the friction helpers follow)
    mujoco.mj_forward(m, d)
    return crutchenv.plugin_outputs(m, d)


def helper_scale(m, d) -> np.ndarray:
    """Per dof, the sum of |moment x force| of the contact plugin's friction
    helpers (crutchenv.model.friction_helpers: pairs whose forces cancel)."""
    moment = np.zeros((m.nu, m.nv))
    mujoco.mju_sparse2dense(moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr,
                            d.moment_colind)
    helpers = list(crutchenv.model.friction_helpers(m))
    return np.abs(moment[helpers]).T @ np.abs(d.actuator_force[helpers])


def assert_close(actual, expected, scale, what):
    """|actual - expected| <= RTOL * scale elementwise (scale: sum of |terms|)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    tol = RTOL * (np.asarray(scale) + 1e-3)
    bad = np.abs(actual - expected) > tol
    assert not bad.any(), f"{what}: MuJoCo {actual} vs docs/model.md {expected}"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_plugin_forces_equal_model_md(variant, rng):
    """qfrc_actuator, qfrc_passive, act_dot and the plugin outputs equal the
    numpy docs/model.md reference at random states, for every model variant."""
    m = crutchenv.load_model(**VARIANTS[variant])
    d = mujoco.MjData(m)
    params = crutchenv.model_parameters(m)
    seen = {("foot", True): 0, ("foot", False): 0,
            ("crutch_tip", True): 0, ("crutch_tip", False): 0}
    on_slope = 0
    for q, qd, act, ctrl in random_states(params, rng, 160):
        out = evaluate(m, d, q, qd, act, ctrl)
        ref = reference(params, q, qd, act, ctrl)
        # qfrc_actuator also sums the friction helpers' cancelling pairs: their
        # magnitudes belong to the scale of the sum (round-off)
        assert_close(d.qfrc_actuator, ref["qfrc_actuator"],
                     ref["qfrc_actuator_abs"] + helper_scale(m, d), "qfrc_actuator")
        assert_close(d.qfrc_passive, ref["qfrc_passive"], ref["qfrc_passive_abs"],
                     "qfrc_passive")
        assert_close(d.act_dot, ref["act_dot"], np.abs(ref["act_dot"]), "act_dot")
        for site in ("foot", "crutch_tip"):
            f = ref["grf"][site]
            assert_close(out[f"grf_{site}"], f, np.abs(f).max(), f"grf_{site}")
            assert abs(out[f"height_{site}"] - ref["height"][site]) < 1e-12
            seen[site, ref["height"][site] < 0] += 1
            on_slope += ref["height"][site] < 0 and ref["slope"][site] != 0
        for joint, moment in ref["passive"].items():
            assert_close(out[f"passive_{joint}"], moment, abs(moment), f"passive_{joint}")
    assert min(seen.values()) >= 20, f"contact on/off coverage too thin: {seen}"
    if variant == "step_ground":
        assert on_slope >= 10, "too few contacts on the ramp or the step"


def test_site_kinematics_match_mujoco(model, rng):
    """The planar kinematics of this module agree with MuJoCo's site_xpos and
    mj_jacSite (so the reference is independent but describes the same body)."""
    d = mujoco.MjData(model)
    params = crutchenv.model_parameters(model)
    jacp = np.zeros((3, model.nv))
    for q, qd, _, _ in random_states(params, rng, 20):
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        for site, (pos, vel, jac) in site_kinematics(params, q, qd).items():
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
            mujoco.mj_jacSite(model, d, jacp, None, sid)
            np.testing.assert_allclose(d.site_xpos[sid][[0, 2]], pos, atol=1e-13)
            np.testing.assert_allclose(jacp[[0, 2]], jac, atol=1e-13)
            np.testing.assert_allclose(jacp[1], 0.0, atol=1e-15)


def test_contact_forces_sign_and_magnitude(model):
    """At rest 15 mm deep the lumped foot point carries k_foot d^3 (about body
    weight, docs/model.md sec. 3.2); off the ground it feels the 1 N/m pull only."""
    d = mujoco.MjData(model)
    q = np.array([0.0, 0.954 - 0.015, 0.0, 0.0, 0.0])
    out = evaluate(model, d, q, np.zeros(5), np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(out["grf_foot"], [0.0, 2.0e8 * 0.015**3 + 0.015], rtol=1e-9)
    tip_y = out["height_crutch_tip"]
    assert tip_y > 0
    np.testing.assert_allclose(out["grf_crutch_tip"], [0.0, -1.0 * tip_y], rtol=1e-9)


# ------------------------------------------------------------------ shoulder safety

def test_shoulder_sign_safe_outside_the_box(model, rng):
    """Flexor torque >= 0 and extensor <= 0 at any state, also far outside the
    fit's box (z5 in [-60, 120] deg, |z5dot| <= 500 deg/s), and equal to the
    reference there; inside the box, away from its edges, the torque is the
    plain docs/model.md polynomial up to the smoothing (< 0.1 N m)."""
    d = mujoco.MjData(model)
    params = crutchenv.model_parameters(model)
    i_flex = ACTUATORS.index("shoulder_flexors")
    i_ext = ACTUATORS.index("shoulder_extensors")
    grid_q = np.deg2rad(np.r_[np.linspace(-300, 400, 36), 120.0])
    grid_w = np.deg2rad(np.r_[np.linspace(-3000, 3000, 31), 500.0])
    raw_ext_max = -np.inf
    for q5 in grid_q:
        for w5 in grid_w:
            q = np.array([0.0, 2.0, 0.0, 0.0, q5])   # high in the air: no contact
            qd = np.array([0.0, 0.0, 0.0, 0.0, w5])
            act = np.full(6, rng.uniform(0.05, 1.0))
            evaluate(model, d, q, qd, act, np.zeros(6))
            f_flex, f_ext = d.actuator_force[i_flex], d.actuator_force[i_ext]
            assert f_flex > 0 and f_ext < 0, (np.rad2deg(q5), np.rad2deg(w5))
            for i, f in ((i_flex, f_flex), (i_ext, f_ext)):
                p = params["actuators"][ACTUATORS[i]]
                ref = p["strength"] * act[i] * shoulder_max_torque(p, q5, w5)
                assert abs(f - ref) <= RTOL * abs(ref)
            ext = params["actuators"]["shoulder_extensors"]
            raw_ext_max = max(raw_ext_max, shoulder_polynomial(
                ext["coef"], np.rad2deg(q5), np.clip(np.rad2deg(w5), -500, 500)))
    assert raw_ext_max > 5.0, "the grid should reach where the raw extensor fit turns +"

    inside_q = np.deg2rad(np.linspace(-40, 100, 15))
    inside_w = np.deg2rad(np.linspace(-400, 400, 17))
    for q5 in inside_q:
        for w5 in inside_w:
            evaluate(model, d, np.array([0.0, 2.0, 0.0, 0.0, q5]),
                     np.array([0.0, 0.0, 0.0, 0.0, w5]), np.ones(6), np.zeros(6))
            for name in ("shoulder_flexors", "shoulder_extensors"):
                p = params["actuators"][name]
                raw = shoulder_polynomial(p["coef"], np.rad2deg(q5), np.rad2deg(w5))
                if p["sign"] * raw > 5.0:
                    f = d.actuator_force[ACTUATORS.index(name)]
                    assert abs(f - raw) < 0.1, (name, np.rad2deg(q5), np.rad2deg(w5))


# ------------------------------------------------------------------ SCI presets

def _muscle_forces(m, act_value, rng_states):
    """Muscle forces (N, n_states x 4) at the given hip states and activation."""
    d = mujoco.MjData(m)
    out = []
    for qh, qdh in rng_states:
        d.qpos[:] = [0.0, 2.0, 0.0, qh, 0.0]
        d.qvel[:] = [0.0, 0.0, 0.0, qdh, 0.0]
        d.act[:] = act_value
        mujoco.mj_forward(m, d)
        out.append(d.actuator_force[:4].copy())
    return np.array(out)


def test_sci_high_has_no_active_hip_force_and_half_strength_halves_it(model, rng):
    """sci='high': the muscle force at a=1 equals the passive force at a=0 at
    every hip state.  hip_strength=0.5: the active part is half of low SCI's."""
    states = list(zip(rng.uniform(-1.3, 3.0, 40), rng.uniform(-8, 8, 40)))
    high = crutchenv.load_model(sci="high")
    half = crutchenv.load_model(hip_strength=0.5)
    np.testing.assert_array_equal(_muscle_forces(high, 1.0, states),
                                  _muscle_forces(high, 0.0, states))
    low_active = _muscle_forces(model, 1.0, states) - _muscle_forces(model, 0.0, states)
    half_active = _muscle_forces(half, 1.0, states) - _muscle_forces(half, 0.0, states)
    assert np.all(np.abs(low_active) > 1.0)
    np.testing.assert_allclose(half_active, 0.5 * low_active, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(_muscle_forces(half, 0.0, states),
                               _muscle_forces(model, 0.0, states), rtol=1e-12)
    # the shoulders are always fully available
    for m in (high, half):
        p = crutchenv.model_parameters(m)["actuators"]
        assert p["shoulder_flexors"]["strength"] == p["shoulder_extensors"]["strength"] == 1


# ------------------------------------------------------------------ build and load errors

def _fresh_python(code: str, env=None, timeout=120) -> subprocess.CompletedProcess:
    """Run code in a fresh interpreter (this venv's python); returns the result."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)],
                          capture_output=True, text=True, env=env, timeout=timeout)


def test_model_without_plugin_library_fails_with_mujoco_error():
    """A fresh interpreter that imports mujoco but not crutchenv cannot compile
    the MJCF: MuJoCo says the plugin is not found."""
    r = _fresh_python(f"""
        import mujoco
        try:
            mujoco.MjModel.from_xml_path({str(crutchenv.mjcf_path())!r})
        except ValueError as e:
            print("ERROR", e)
        else:
            print("COMPILED")
        """)
    assert r.returncode == 0, r.stderr
    assert "ERROR" in r.stdout and "plugin" in r.stdout and "not found" in r.stdout, r.stdout


def test_missing_or_broken_library_raises_plugin_error(tmp_path):
    """load() of a missing file or of a file that is not a library: PluginError."""
    with pytest.raises(plugins.PluginError, match="does not exist"):
        plugins.load(tmp_path / "no_such_library.so")
    junk = tmp_path / "junk.so"
    junk.write_text("not an ELF file")
    with pytest.raises(plugins.PluginError, match="could not load"):
        plugins.load(junk)
    # the good library is still loaded: models still compile
    assert crutchenv.model.n_excitations(crutchenv.load_model()) == 6


def test_no_compiler_says_install_one(tmp_path):
    """With no C compiler and an empty cache, ``import crutchenv`` still works
    (it builds nothing; ``crutchgait doctor`` must run), ``plugin_error()``
    reports the problem, and load_model raises PluginError telling the user to
    install a compiler."""
    empty_bin = tmp_path / "bin"
    empty_bin.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "PATH")}
    env.update(CC=str(tmp_path / "no-such-cc"), PATH=str(empty_bin),
               CRUTCHGAIT_CACHE=str(tmp_path / "cache"))
    r = _fresh_python("""
        import crutchenv
        print("RECORDED |", crutchenv.plugin_error())
        try:
            crutchenv.load_model()
        except Exception as e:
            print(type(e).__name__, "|", e)
        else:
            print("LOADED")
        """, env=env)
    assert r.returncode == 0, r.stderr
    recorded, raised = r.stdout.strip().split("\n")[-2:]
    assert recorded.startswith("RECORDED |") and "no C compiler" in recorded, r.stdout
    assert raised.startswith("PluginError |"), r.stdout
    assert "no C compiler" in raised and "Install" in raised, r.stdout
    assert not any((tmp_path / "cache").rglob("*.so"))


def test_cache_key_has_mujoco_version_and_source_hash(tmp_path, monkeypatch):
    """library_path() contains the mujoco version and the C sources' hash; an
    edited source changes the hash and therefore the path, and build() then
    compiles a new library there (without touching the loaded one)."""
    path = plugins.library_path()
    assert f"mujoco-{mujoco.__version__}-{plugins.source_hash()}" in str(path)
    assert plugins.load() == path   # what this process loaded is the current key
    if shutil.which(os.environ.get("CC", "cc")) is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler to rebuild with")
    tree = tmp_path / "src"
    shutil.copytree(plugins.SOURCE_DIR, tree, ignore=shutil.ignore_patterns("__*"))
    monkeypatch.setattr(plugins, "SOURCE_DIR", tree)
    monkeypatch.setenv("CRUTCHGAIT_CACHE", str(tmp_path / "cache"))
    assert plugins.source_hash() == path.parent.name.rsplit("-", 1)[1]
    with open(tree / "contact.c", "a") as f:
        f.write("\n// an edit\n")
    new_hash = plugins.source_hash()
    assert new_hash not in str(path)
    new_path = plugins.library_path()
    assert new_path.parent.name == f"mujoco-{mujoco.__version__}-{new_hash}"
    assert plugins.build() == new_path and new_path.exists()
