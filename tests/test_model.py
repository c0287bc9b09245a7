"""The compiled crutch-gait model: docs/model.md's parameter tables, body scaling,
statics of quiet standing, free fall, argument checks, and the MuJoCo
machinery (copy, rollout, reset) with the plugins.

``test_plugins.py`` binds the force laws to docs/model.md at random states; this
module checks the *numbers* in the compiled model and whole-body behaviour.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
from mujoco import rollout

import crutchenv
from crutchenv.model import ACTUATORS, JOINTS

G = 9.81
HINGES = ("trunk", "hip", "shoulder")

# docs/model.md sec. 2, 4, 5: the tables, typed in again on purpose (this is the check).
SEGMENTS = {  # mass kg, COM distance from the proximal joint m, inertia kg m^2
    "trunk": (43.35, 0.333, 2.786), "legs": (28.15, 0.404, 2.403),
    "arms": (8.70, 0.407, 0.901)}
MUSCLE_TABLE = {  # Fmax, Lceopt, W, PEEslack, SEEslack, L0, d_hip
    "iliopsoas": (1500, 0.102, 1.298, 1.2, 0.142, 0.248, 0.050),
    "glutei": (3000, 0.200, 0.625, 1.2, 0.157, 0.271, -0.062),
    "hamstrings": (3000, 0.104, 1.197, 1.2, 0.334, 0.383, -0.072),
    "rectus_femoris": (1200, 0.081, 1.443, 1.4, 0.398, 0.474, 0.034)}
SHOULDER_P = {
    "shoulder_flexors": (9.12584e+01, 5.57984e-01, -9.53369e-02, -7.31144e-03, -8.62739e-04,
                         -8.28730e-06, 9.72236e-06, -1.30303e-07, 5.49080e-08),
    "shoulder_extensors": (-1.02188e+02, -2.86101e-01, -1.28396e-01, 8.79501e-03,
                           1.09402e-04, 1.40830e-05, 9.16030e-06, 9.481595e-09,
                           7.315675e-08)}


# ------------------------------------------------------------------ parameter table

def test_compiled_parameters_equal_model_md_tables(model):
    """Key numbers of the compiled model equal docs/model.md's tables."""
    p = crutchenv.model_parameters(model)
    assert p["gravity"] == [0.0, 0.0, -G]
    for seg, (mass, com, inertia) in SEGMENTS.items():
        b = p["bodies"][seg]
        assert b["mass"] == pytest.approx(mass, rel=1e-12)
        assert np.linalg.norm(b["ipos"]) == pytest.approx(com, rel=1e-12)
        assert b["inertia"][1] == pytest.approx(inertia, rel=1e-12)   # about the hinge axis
    assert p["sites"]["shoulder"]["pos"][2] == pytest.approx(0.504)
    assert p["sites"]["foot"]["pos"][2] == pytest.approx(-0.954)
    assert p["sites"]["crutch_tip"]["pos"][2] == pytest.approx(-1.42)
    for name, (fmax, lceopt, w, pee, see, l0, dhip) in MUSCLE_TABLE.items():
        a = p["actuators"][name]
        assert (a["plugin"], a["joint"]) == ("crutchgait.muscle", "hip")
        assert [a["fmax"], a["lceopt"], a["width"], a["peeslack"], a["seeslack"], a["l0"],
                a["gear"]] == pytest.approx([fmax, lceopt, w, pee, see, l0, dhip], rel=1e-12)
        assert [a["vmax"], a["arel"], a["gmax"], a["kpee"], a["damping"], a["strength"]] \
            == pytest.approx([10, 0.25, 1.8, 1.0, 0.001, 1.0], rel=1e-12)
    for name, coef in SHOULDER_P.items():
        a = p["actuators"][name]
        assert (a["plugin"], a["joint"], a["gear"]) == ("crutchgait.shoulder", "shoulder", 1)
        assert a["coef"] == pytest.approx(coef, rel=1e-12)
        assert a["angle_range_deg"] == [-60, 120] and a["velocity_max_deg"] == 500
        assert a["sign"] == (1 if name == "shoulder_flexors" else -1)
    for name in ACTUATORS:
        a = p["actuators"][name]
        assert (a["tact"], a["tdeact"]) == (0.010, 0.040)
    c = p["contact"]
    assert c["sites"] == ["foot", "crutch_tip"]
    assert c["stiffness"] == [2.0e8, 1.0e8]
    assert c["damping"] == [0.85, 0.85] and c["friction"] == [1.0, 1.0]
    assert c["v0"] == [0.01, 0.01] and c["offground_stiffness"] == [1.0, 1.0]
    assert c["ground_x"] == [] and c["ground_z"] == [0.0]
    assert not p["native_contact"]
    jp = p["joint_passive"]
    assert jp == {"joints": ["hip", "shoulder"], "k1": [1, 1], "b": [1, 1],
                  "k2": [10000, 10000], "qmin_deg": [-30, -60], "qmax_deg": [160, 120]}
    assert model.opt.timestep == 1e-3
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER      # BDF2's base
    mjcf = crutchenv.load_model(second_order=False)      # the MJCF's own step
    assert mjcf.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert crutchenv.model_parameters(mjcf) == p
    n = crutchenv.model.n_excitations(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(n)]
    assert tuple(names) == ACTUATORS and tuple(p["actuators"]) == ACTUATORS
    assert crutchenv.model.friction_helpers(mjcf) == tuple(range(n, mjcf.nu))
    assert [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(model.njnt)] == list(JOINTS)
    assert list(model.actuator_ctrlrange[:n].ravel()) == [0, 1] * 6 and model.na == 6


def test_static_penetration_estimates_of_model_md(model):
    """docs/model.md sec. 3.2: at full body weight about 15 mm (foot) and 20 mm (tip)."""
    weight = sum(b["mass"] for b in crutchenv.model_parameters(model)["bodies"].values()) * G
    assert weight == pytest.approx(80.2 * G)
    assert 0.015 < (weight / 2.0e8) ** (1 / 3) < 0.016
    assert 0.019 < (weight / 1.0e8) ** (1 / 3) < 0.021


def test_scaled_body_and_crutch_length():
    """mass 60, height 1.65: masses x M/75, lengths and COMs x H/1.8, inertias
    x (M/75)(H/1.8)^2; the crutch follows the height unless crutch_length is given,
    which moves only the tip.  Muscle and contact parameters are not scaled."""
    ref = crutchenv.model_parameters(crutchenv.load_model())
    sm, sl = 60.0 / 75.0, 1.65 / 1.80
    small = crutchenv.model_parameters(crutchenv.load_model(mass=60.0, height=1.65))
    for seg in SEGMENTS:
        a, b = ref["bodies"][seg], small["bodies"][seg]
        assert b["mass"] == pytest.approx(a["mass"] * sm, rel=1e-12)
        np.testing.assert_allclose(b["ipos"], np.multiply(a["ipos"], sl), rtol=1e-12)
        np.testing.assert_allclose(b["pos"], np.multiply(a["pos"], sl), rtol=1e-12)
        np.testing.assert_allclose(b["inertia"], np.multiply(a["inertia"], sm * sl**2),
                                   rtol=1e-12)
    for site in ("foot", "crutch_tip", "shoulder"):
        np.testing.assert_allclose(small["sites"][site]["pos"],
                                   np.multiply(ref["sites"][site]["pos"], sl), rtol=1e-12)
    assert small["joints"]["root_z"]["qpos0"] == pytest.approx(0.94 * sl)
    assert small["actuators"] == ref["actuators"] and small["contact"] == ref["contact"]

    short = crutchenv.model_parameters(crutchenv.load_model(crutch_length=1.30))
    assert short["sites"]["crutch_tip"]["pos"] == [0.0, 0.0, -1.30]
    assert short["bodies"] == ref["bodies"]
    both = crutchenv.model_parameters(crutchenv.load_model(height=1.65, crutch_length=1.25))
    assert both["sites"]["crutch_tip"]["pos"] == [0.0, 0.0, -1.25]


def test_sci_presets_set_strengths():
    """sci / hip_strength land in the muscles' strength config; shoulders stay 1."""
    def strengths(**kw):
        acts = crutchenv.model_parameters(crutchenv.load_model(**kw))["actuators"]
        return [acts[n]["strength"] for n in ACTUATORS]
    assert strengths() == [1, 1, 1, 1, 1, 1]
    assert strengths(sci="high") == [0, 0, 0, 0, 1, 1]
    assert strengths(sci="high", hip_strength=0) == [0, 0, 0, 0, 1, 1]
    assert strengths(hip_strength=0.5) == [0.5] * 4 + [1, 1]
    assert strengths(hip_strength=[1.0, 0.3, 0.7, 0.0]) == [1.0, 0.3, 0.7, 0.0, 1, 1]
    assert strengths(hip_strength={"glutei": 0.25}) == [1.0, 0.25, 1.0, 1.0, 1, 1]


def test_contact_modes():
    """'none' zeroes the plugin's stiffnesses; 'native' also turns MuJoCo
    collisions on for the foot and tip spheres and the floor."""
    none = crutchenv.model_parameters(crutchenv.load_model(contact="none"))
    assert none["contact"]["stiffness"] == [0, 0]
    assert none["contact"]["offground_stiffness"] == [0, 0]
    assert not none["native_contact"]
    native_model = crutchenv.load_model(contact="native")
    assert crutchenv.model_parameters(native_model)["native_contact"]
    d = mujoco.MjData(native_model)
    mujoco.mj_resetDataKeyframe(native_model, d, 0)
    d.qpos[1] -= 0.01
    mujoco.mj_forward(native_model, d)
    assert d.ncon == 2
    assert np.all(d.qfrc_passive[:2] == 0)   # no plugin ground force


@pytest.mark.parametrize("kw", [{}, {"second_order": True}, {"sci": "high"}],
                         ids=["default", "bdf2", "high"])
def test_empty_stages_skipped_change_no_bit(kw, rng):
    """load_model switches off MuJoCo's sensor and constraint stages (the
    model has neither sensors nor constraint rows); a rollout with random
    excitations through contact, falls and resets is the same to the bit as
    with the stages on.  With native contacts the constraint stage stays."""
    flags = mujoco.mjtDisableBit
    fast = crutchenv.load_model(**kw)
    assert fast.opt.disableflags & flags.mjDSBL_SENSOR
    assert fast.opt.disableflags & flags.mjDSBL_CONSTRAINT
    full = crutchenv.load_model(**kw)
    full.opt.disableflags &= ~int(flags.mjDSBL_SENSOR | flags.mjDSBL_CONSTRAINT)
    controls = rng.uniform(0.0, 1.0, (150, 6))
    runs = []
    for m in (fast, full):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, 0)
        states = []
        for u in controls:
            d.ctrl[:6] = u
            mujoco.mj_step(m, d, nstep=10)
            states.append(np.r_[d.qpos, d.qvel, d.act, d.qfrc_passive, d.plugin_state])
            if not 0.5 < d.qpos[1] < 1.5:
                mujoco.mj_resetDataKeyframe(m, d, 0)
        runs.append(np.array(states))
    assert np.array_equal(runs[0], runs[1])
    native = crutchenv.load_model(contact="native")
    assert crutchenv.model.has_constraints(native)
    assert not native.opt.disableflags & flags.mjDSBL_CONSTRAINT


# ------------------------------------------------------------------ statics

def _locked(pose: dict, **kw) -> mujoco.MjModel:
    """The model with its three hinges held at ``pose`` (rad) by stiff joint
    equality constraints: a rigid body on the two root slides."""
    spec = crutchenv.load_spec(**kw)
    for joint in HINGES:
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.name1 = joint
        data = np.zeros(mujoco.mjNEQDATA)
        data[0] = pose[joint]        # q - qpos0 = data[0]; qpos0 = 0 for the hinges
        eq.data = data
        eq.solref = [0.002, 1.0]
        eq.solimp = [0.9999, 0.9999, 0.001, 0.5, 2.0]
    return spec.compile()


def _static_depth(k: float, c: float, load: float) -> float:
    """Root d > 0 of k d^3 + c d = load (N): the static penetration (m) of the
    contact law with yd = 0.  Newton from above (the cubic is convex for d > 0)."""
    d = (load / k) ** (1 / 3) + 1e-3
    for _ in range(100):
        step = (k * d**3 + c * d - load) / (3 * k * d**2 + c)
        d -= step
        if abs(step) < 1e-17:
            break
    return d


def _settle(m: mujoco.MjModel, q: np.ndarray, seconds: float = 8.0) -> mujoco.MjData:
    """Start at rest at q and simulate (no controls) for ``seconds``."""
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_step(m, d, nstep=int(round(seconds / m.opt.timestep)))
    mujoco.mj_forward(m, d)
    return d


def _heights(m, q):
    """Site heights (m) of foot and tip at q, from MuJoCo kinematics."""
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    return {s: d.site(s).xpos[2] for s in ("foot", "crutch_tip")}


def test_quiet_standing_on_the_feet(model):
    """Upright, arms hanging: the tip is off the ground, the feet carry the
    weight plus the tip's 1 N/m pull.  The rest penetration is the root of
    k_foot d^3 + c d = load, and the vertical forces sum to the weight."""
    pose = dict(trunk=0.0, hip=0.0, shoulder=0.0)
    m = _locked(pose)
    p = crutchenv.model_parameters(m)
    weight = sum(b["mass"] for b in p["bodies"].values()) * G
    hip_to_sole = -p["sites"]["foot"]["pos"][2]
    q = np.array([0.0, hip_to_sole, 0.0, 0.0, 0.0])       # soles just touching
    h = _heights(m, q)
    assert h["foot"] == pytest.approx(0.0, abs=1e-15)
    gap = h["crutch_tip"] - h["foot"]
    assert gap > 0.01
    (kf, kt), (cf, ct) = p["contact"]["stiffness"], p["contact"]["offground_stiffness"]
    # foot: kf d^3 + cf d;  tip at height gap - d pulls down by ct (gap - d)
    depth = _static_depth(kf, cf + ct, weight + ct * gap)
    d = _settle(m, q)
    out = crutchenv.plugin_outputs(m, d)
    assert np.abs(d.qvel).max() < 1e-9
    assert -out["height_foot"] == pytest.approx(depth, rel=1e-9)
    assert out["grf_foot"][1] + out["grf_crutch_tip"][1] == pytest.approx(weight, rel=1e-10)
    assert out["grf_foot"][1] == pytest.approx(kf * depth**3 + cf * depth, rel=1e-9)
    assert abs(out["grf_foot"][0]) < 1e-9 and abs(d.qpos[0]) < 1e-12
    np.testing.assert_allclose(d.qpos[2:], 0.0, atol=1e-12)
    assert 0.015 < depth < 0.016


@pytest.mark.parametrize("kw", [{}, {"mass": 60.0, "height": 1.65}], ids=["ref", "small"])
def test_quiet_standing_on_feet_and_crutches(kw):
    """Leaning forward with legs vertical and the crutch tip at the sole's
    height, all hinges locked: feet and tips sink equally, by the root of
    (k_foot + k_tip) d^3 + 2 c d = weight; the forces sum to the weight."""
    base = crutchenv.load_model(**kw)
    p = crutchenv.model_parameters(base)
    trunk = -0.4
    leg = -p["sites"]["foot"]["pos"][2]
    upper = p["bodies"]["arms"]["pos"][2]
    arm = -p["sites"]["crutch_tip"]["pos"][2]
    absolute_arm = np.arccos((leg + upper * np.cos(trunk)) / arm)   # tip at sole height
    pose = dict(trunk=trunk, hip=-trunk, shoulder=absolute_arm - trunk)
    m = _locked(pose, **kw)
    q = np.array([0.0, leg, pose["trunk"], pose["hip"], pose["shoulder"]])
    h = _heights(m, q)
    assert h["foot"] == pytest.approx(0.0, abs=1e-14)
    assert h["crutch_tip"] == pytest.approx(0.0, abs=1e-14)
    weight = sum(b["mass"] for b in p["bodies"].values()) * G
    k = sum(p["contact"]["stiffness"])
    c = sum(p["contact"]["offground_stiffness"])
    depth = _static_depth(k, c, weight)
    d = _settle(m, q)
    out = crutchenv.plugin_outputs(m, d)
    assert np.abs(d.qvel).max() < 1e-9
    np.testing.assert_allclose(d.qpos[2:], q[2:], atol=1e-8)       # the locks hold
    # the locks leave ~4e-9 rad of compliance: 1e-8 relative in the depths
    assert -out["height_foot"] == pytest.approx(depth, rel=1e-7)
    assert -out["height_crutch_tip"] == pytest.approx(depth, rel=1e-7)
    fy = out["grf_foot"][1] + out["grf_crutch_tip"][1]
    assert fy == pytest.approx(weight, rel=1e-10)
    kt, ct = p["contact"]["stiffness"][1], p["contact"]["offground_stiffness"][1]
    share = (kt * depth**3 + ct * depth) / weight
    assert out["grf_crutch_tip"][1] / fy == pytest.approx(share, rel=1e-7)


# ------------------------------------------------------------------ free fall

def test_free_fall_without_contact_gains_exactly_g(rng):
    """contact='none': from the stand pose with some joint motion, the centre of
    mass accelerates at exactly -g (velocity -g T, height -g T^2 / 2); with zero
    controls the activations stay 0."""
    m = crutchenv.load_model(contact="none", second_order=False)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4   # exact for constant acceleration
    m.opt.timestep = 1e-3
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qvel[2:] = rng.uniform(-1.0, 1.0, 3)
    mujoco.mj_forward(m, d)
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSubtreeCom(m, d, jac, 1)
    v0 = jac @ d.qvel
    com0 = d.subtree_com[1].copy()
    t_end = 0.5
    mujoco.mj_step(m, d, nstep=int(round(t_end / m.opt.timestep)))
    mujoco.mj_forward(m, d)
    mujoco.mj_jacSubtreeCom(m, d, jac, 1)
    v = jac @ d.qvel
    assert d.time == pytest.approx(t_end)
    np.testing.assert_allclose(v - v0, [0.0, 0.0, -G * t_end], atol=1e-11)
    np.testing.assert_allclose(d.subtree_com[1] - com0,
                               v0 * t_end + [0.0, 0.0, -0.5 * G * t_end**2], atol=1e-11)
    assert np.all(d.act == 0.0)
    out = crutchenv.plugin_outputs(m, d)
    assert np.all(out["grf_foot"] == 0) and np.all(out["grf_crutch_tip"] == 0)
    assert out["height_foot"] < -0.5     # it fell through the floor: nothing stopped it
    assert np.abs(d.qpos[2:] - m.key_qpos[0, 2:]).max() > 0.05   # the joints moved


# ------------------------------------------------------------------ argument errors

@pytest.mark.parametrize("kw, name", [
    ({"mass": -75.0}, "mass"),
    ({"mass": "heavy"}, "mass"),
    ({"height": float("nan")}, "height"),
    ({"crutch_length": 0.0}, "crutch_length"),
    ({"crutch_length": 5.0}, "crutch_length"),
    ({"hip_strength": 1.5}, "hip_strength"),
    ({"hip_strength": -0.1}, "hip_strength"),
    ({"hip_strength": "weak"}, "hip_strength"),
    ({"hip_strength": [1, 1, 1]}, "hip_strength"),
    ({"hip_strength": {"quadriceps": 0.5}}, "hip_strength"),
    ({"hip_strength": [1, 1, 1, float("nan")]}, "hip_strength"),
    ({"sci": "medium"}, "sci"),
    ({"sci": "high", "hip_strength": 0.5}, "hip_strength"),
    ({"ground": float("inf")}, "ground"),
    ({"ground": "flat"}, "ground"),
    ({"ground": [0.0, 0.1, 0.2]}, "ground"),
    ({"ground": ([0.0, 1.0], [0.0])}, "ground"),
    ({"ground": ([1.0, 0.0], [0.0, 0.1])}, "ground"),
    ({"ground": ([0.0, 1.0], [0.0, float("nan")])}, "ground"),
    ({"contact": "mujoco"}, "contact"),
])
def test_bad_arguments_raise_value_error_naming_them(kw, name):
    """Every invalid load_model argument is a ValueError whose message starts
    with (or names) the argument."""
    with pytest.raises(ValueError, match=name):
        crutchenv.load_model(**kw)


def test_missing_mjcf_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        crutchenv.load_model(xml_path=tmp_path / "nothing.xml")


# ------------------------------------------------------------------ MuJoCo machinery

def _drive(m, d, n, ctrl):
    """n mj_steps with a constant control."""
    d.ctrl[:] = ctrl
    mujoco.mj_step(m, d, nstep=n)


def test_copy_rollout_and_reset(model, rng):
    """copy.copy(MjData) and mujoco.rollout reproduce mj_step bit for bit with
    the plugins; mj_resetData zeroes activations and the plugin state."""
    ctrl = rng.uniform(0, 1, model.nu)
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    _drive(model, d, 50, ctrl)
    assert np.all(d.act > 0)
    twin = copy.copy(d)
    deep = copy.deepcopy(d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, state0, spec)
    n = 200
    trajectory = []
    for _ in range(n):
        _drive(model, d, 1, ctrl)
        s = np.empty_like(state0)
        mujoco.mj_getState(model, d, s, spec)
        trajectory.append(s)
    for other in (twin, deep):
        _drive(model, other, n, ctrl)
        np.testing.assert_array_equal(other.qpos, d.qpos)
        np.testing.assert_array_equal(other.qvel, d.qvel)
        np.testing.assert_array_equal(other.act, d.act)
        np.testing.assert_array_equal(other.plugin_state, d.plugin_state)
    states, _ = rollout.rollout(model, mujoco.MjData(model), state0,
                                np.tile(ctrl, (n, 1)))
    np.testing.assert_array_equal(states[0], np.array(trajectory))
    assert crutchenv.plugin_outputs(model, d)["grf_foot"][1] > 100   # it stood on its feet

    mujoco.mj_resetData(model, d)
    assert np.all(d.act == 0) and np.all(d.plugin_state == 0) and d.time == 0
    np.testing.assert_array_equal(d.qpos, model.qpos0)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    np.testing.assert_array_equal(d.qpos, model.key_qpos[0])
    assert np.all(d.act == 0)


def test_mjb_round_trip(model, tmp_path):
    """A saved and reloaded binary model gives the same forces."""
    path = tmp_path / "crutch.mjb"
    mujoco.mj_saveModel(model, str(path), None)
    loaded = mujoco.MjModel.from_binary_path(str(path))
    a, b = mujoco.MjData(model), mujoco.MjData(loaded)
    for d in (a, b):
        d.qpos[:] = [0.1, 0.93, -0.3, 0.5, 0.4]
        d.qvel[:] = [0.5, -0.2, 1.0, -2.0, 3.0]
        d.act[:] = 0.3
        d.ctrl[:] = 0.6
    mujoco.mj_forward(model, a)
    mujoco.mj_forward(loaded, b)
    np.testing.assert_array_equal(a.qacc, b.qacc)
    np.testing.assert_array_equal(a.act_dot, b.act_dot)
