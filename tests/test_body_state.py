"""The Body value and the state/gait layer (crutchenv.body, crutchenv.state,
crutchenv.contacts, Solution.state_at): one spelling of the body everywhere,
one state layout, one gait clock, one way to get ground forces at many states."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import crutchenv
from crutchenv import state
from crutchenv.body import RECORDED_FIELDS, Body
from crutchenv.contacts import contact_outputs, site_velocities
from crutchenv.env import CrutchGaitEnv
from crutchenv.model import load_model, model_parameters, plugin_outputs
from crutchenv.references import load_reference
from crutchenv.solution import STATE_NAMES
from optimize.solve import OPTION_NAMES, SolveOptions


@pytest.fixture(scope="module")
def gait():
    return load_reference("low")


# ----------------------------------------------------------------------------- Body

def test_body_defaults_and_normalisation():
    b = Body()
    assert (b.sci, b.hip_strength, b.mass, b.height, b.crutch_length, b.ground, b.contact) == \
        ("low", None, 75.0, 1.8, None, None, "plugin")
    assert Body(hip_strength=[1, 0.5, 0.5, 1]).hip_strength == (1.0, 0.5, 0.5, 1.0)
    assert Body(hip_strength={"glutei": 0.25}).hip_strength == (1.0, 0.25, 1.0, 1.0)
    assert Body(ground=([0, 1], [0, 0.1])).ground == ((0.0, 1.0), (0.0, 0.1))
    assert Body(mass=80) == Body(mass=80.0)          # a value: equal fields, equal bodies
    assert hash(Body(mass=80)) == hash(Body(mass=80.0))
    assert Body(height=1.62).scale == pytest.approx(0.9)


@pytest.mark.parametrize("fields, name", [
    ({"sci": "T6"}, "sci"), ({"mass": -1}, "mass"), ({"height": 0}, "height"),
    ({"hip_strength": 1.5}, "hip_strength"), ({"sci": "high", "hip_strength": 0.5}, "hip_strength"),
    ({"crutch_length": float("nan")}, "crutch_length"), ({"ground": ([0, 0], [0, 1])}, "ground"),
    ({"contact": "soft"}, "contact")])
def test_body_refuses_bad_fields_by_name(fields, name):
    with pytest.raises(ValueError, match=name):
        Body(**fields)


def test_body_of_and_replace():
    assert Body.of(None) == Body()
    assert Body.of({"sci": "high"}) == Body(sci="high")
    with pytest.raises(ValueError, match="unknown fields"):
        Body.of({"body_height": 1.7})
    with pytest.raises(ValueError, match="unknown Body fields"):
        Body().replace(p=3)
    assert Body().replace(mass=60).mass == 60.0


def test_load_model_takes_a_body_or_its_fields():
    """load_model(Body(...)) == load_model(**fields); fields given beside a body
    override it."""
    body = Body(hip_strength=0.5, mass=80.0, height=1.7, crutch_length=1.3)
    a = model_parameters(load_model(body))
    b = model_parameters(load_model(hip_strength=0.5, mass=80.0, height=1.7, crutch_length=1.3))
    assert a == b
    native = load_model(body, contact="native")
    assert native.geom_contype.any() and not load_model(body).geom_contype.any()


def test_solution_records_the_body_flat(gait):
    """A solution's options hold the body's recorded fields under their own names,
    and solution.body rebuilds the Body; its model is the one the file was solved on."""
    assert set(RECORDED_FIELDS) <= set(gait.options)
    assert gait.body == Body(sci="low")
    gait.check_model(model_parameters(load_model(gait.body)))


def test_solve_options_carry_a_body():
    opts = SolveOptions(Body(sci="high"), speed=0.4)
    flat = opts.to_dict()
    assert list(flat)[:len(RECORDED_FIELDS)] == list(RECORDED_FIELDS)
    assert tuple(flat) == OPTION_NAMES
    assert SolveOptions.from_dict(flat) == opts
    assert opts.replace(sci="low", hip_strength=0.5).body == Body(hip_strength=0.5)
    with pytest.raises(ValueError, match="unknown options"):
        SolveOptions.from_dict({"body_height": 1.7}, strict=True)
    with pytest.raises(ValueError, match="flat ground"):
        SolveOptions(Body(ground=0.1))
    with pytest.raises(ValueError, match="crutchenv.Body"):
        SolveOptions({"sci": "high"})


def test_environment_takes_the_body(gait):
    env = CrutchGaitEnv({"sci": "low", "mass": 60.0}, reference=gait)
    assert env.body == Body(mass=60.0)
    assert env.total_mass == pytest.approx(float(np.sum(load_model(mass=60.0).body_mass)))
    env.close()


def test_one_spelling_of_the_body_quantities():
    """No module spells the body height `body_height`, and no CLI command uses
    --height for an image: the body's names are the same everywhere."""
    import pathlib
    root = pathlib.Path(crutchenv.__file__).parents[1]
    for path in [*root.glob("crutchenv/**/*.py"), *root.glob("optimize/*.py")]:
        text = path.read_text()
        assert "body_height" not in text, path
        assert "effort_exponent" not in text, path
        assert "model_kwargs" not in text, path
    video = (root / "crutchenv/commands/video.py").read_text()
    assert '"--height"' not in video and '"--size"' in video


# ----------------------------------------------------------------------------- state layout

def test_layout_matches_the_model_and_the_file_format():
    m = load_model()
    assert (m.nq, m.nv, m.na) == (state.NQ, state.NV, state.NA)
    assert STATE_NAMES[state.QPOS][0] == "root_x" and STATE_NAMES[state.ACT][0].startswith("act_")
    x = np.arange(16.0)
    q, v, a = state.split(x)
    assert (q.tolist(), v.tolist(), a.tolist()) == (list(range(5)), list(range(5, 10)),
                                                    list(range(10, 16)))
    assert np.array_equal(state.join(q, v, a), x)
    d = mujoco.MjData(m)
    state.set_state(d, x / 100)
    assert np.array_equal(state.get_state(d), x / 100)     # act included


def test_locate_and_interp():
    t = np.array([0.0, 1.0, 3.0])
    j, w = state.locate(t, [0.0, 0.5, 1.0, 2.0, 3.0, -1.0, 4.0])
    assert j.tolist() == [0, 0, 1, 1, 1, 0, 1]
    assert w.tolist() == [0.0, 0.5, 0.0, 0.5, 1.0, 0.0, 1.0]
    values = np.array([[0.0, 10.0], [1.0, 20.0], [5.0, 0.0]])
    assert state.interp(t, values, [2.0]).tolist() == [[3.0, 10.0]]
    assert state.slope(t, values, [2.0]).tolist() == [[2.0, -10.0]]
    n, tc = state.cycles([0.0, 1.25, -0.25, 3.0], 1.0)
    assert n.tolist() == [0, 1, -1, 3] and tc.tolist() == [0.0, 0.25, 0.75, 0.0]


def test_state_at_is_periodic_with_the_stride_shift(gait):
    T, L = gait.cycle_time, gait.stride_length
    assert np.array_equal(gait.state_at(0.0), gait.x[0])
    for k in (5, 37, gait.n_nodes - 2):
        assert np.allclose(gait.state_at(gait.t[k]), gait.x[k], atol=1e-12)
    mid = 0.5 * (gait.t[10] + gait.t[11])
    assert np.allclose(gait.state_at(mid), 0.5 * (gait.x[10] + gait.x[11]))
    later = gait.state_at(mid + 2 * T)
    assert later[0] == pytest.approx(gait.state_at(mid)[0] + 2 * L)
    assert np.allclose(later[1:], gait.state_at(mid)[1:])
    batch = gait.state_at(np.array([mid, mid + T]))
    assert batch.shape == (2, 16) and batch[1, 0] == pytest.approx(batch[0, 0] + L)
    assert np.allclose(gait.control_at(mid + 3 * T), 0.5 * (gait.u[10] + gait.u[11]))


def test_environment_reference_is_the_gait_on_its_clock(gait):
    """The environment's reference at gait time t: the gait's nodes interpolated
    with np.interp at t modulo the cycle, root_x one stride further per cycle
    (computed here independently of crutchenv.state)."""
    env = CrutchGaitEnv(reference=gait)
    T, L = gait.cycle_time, gait.stride_length
    for t in (0.0, 0.123, T * 2.7, T * 5 + 0.5 * (gait.t[40] + gait.t[41])):
        n, tc = divmod(t, T)
        x = np.array([np.interp(tc, gait.t, gait.x[:, j]) for j in range(16)])
        x[0] += n * L
        u = np.array([np.interp(tc, gait.t, gait.u[:, j]) for j in range(6)])
        assert np.allclose(env.reference_state(t), x, atol=1e-9), t
        assert np.allclose(env.reference_control(t), u, atol=1e-12), t
    env.close()


# ----------------------------------------------------------------------------- ground forces

def test_contact_outputs_equal_plugin_outputs_at_each_state(gait):
    """The batched evaluation gives, state by state, what mj_forward and the
    plugin's outputs give (the forces *at* the state, not one step later)."""
    m = load_model(gait.body)
    x, u = gait.x[::9], gait.u[::9]
    out = contact_outputs(m, x, u)
    d = mujoco.MjData(m)
    for k in range(x.shape[0]):
        state.set_state(d, x[k])
        d.ctrl[:6] = u[k]
        mujoco.mj_forward(m, d)
        ref = plugin_outputs(m, d)
        for key in ("grf_foot", "grf_crutch_tip", "height_foot", "height_crutch_tip"):
            assert np.allclose(out[key][k], ref[key], rtol=1e-9, atol=1e-9), (key, k)
    assert out["grf_crutch_tip"][:, 1].max() > 100        # the crutches carry the body


@pytest.mark.parametrize("ground", [None, ([-5.0, 5.0], [-0.25, 0.25])])
def test_the_normal_force_slopes_the_contact_exports_are_its_derivatives(gait, ground):
    """``normal_slopes_<site>`` (the BDF2 step's friction solve reads them):
    dFy/dy and dFy/dyd equal central differences of the plugin's own Fy in the
    site's height above the ground and its rate (root_z moved, every site's
    height moves with it; on a slope too, where the ground's slope is the third
    entry), at every loaded site along the gait."""
    body = gait.body if ground is None else gait.body.replace(ground=ground)
    m = load_model(body)
    d = mujoco.MjData(m)
    layout = crutchenv.model.plugin_state_layout(m)
    checked = 0

    def fy(x, site):
        state.set_state(d, x)
        mujoco.mj_forward(m, d)
        return float(d.plugin_state[layout[f"grf_{site}"]][1])

    for x0 in gait.x[::7]:
        x0 = x0.copy()
        if ground is not None:
            x0[1] += np.interp(x0[0], *ground)       # the gait onto the slope
        for site in ("foot", "crutch_tip"):
            if fy(x0, site) < 50:
                continue
            slopes = np.array(d.plugin_state[layout[f"normal_slopes_{site}"]])
            assert slopes[2] == pytest.approx(0.0 if ground is None else 0.05)
            for index, slope in ((1, slopes[0]), (6, slopes[1])):     # root_z, its rate
                e = 1e-7
                hi, lo = x0.copy(), x0.copy()
                hi[index] += e
                lo[index] -= e
                assert (fy(hi, site) - fy(lo, site)) / (2 * e) == pytest.approx(slope, rel=1e-5)
            checked += 1
    assert checked > 5


def test_site_velocities_are_the_contact_points_speed(gait):
    """Horizontal site velocity = d/dt of the site's x along the gait (finite
    differences of the node positions, trapezoidal mesh)."""
    m = load_model(gait.body)
    vel = site_velocities(m, gait.x)
    d = mujoco.MjData(m)
    xs = []
    for x in gait.x:
        state.set_state(d, x)
        mujoco.mj_kinematics(m, d)
        xs.append(d.site("foot").xpos[0])
    fd = np.diff(xs) / np.diff(gait.t)
    mean_v = 0.5 * (vel["foot"][1:] + vel["foot"][:-1])
    assert np.abs(fd - mean_v).max() < 0.05 * np.abs(fd).max()
