"""The OpenSim export (crutchenv.opensim_export), checked with the real OpenSim 4.x
(the ``[opensim]`` extra) against the compiled MuJoCo model: the model's mass
properties and coordinates, the motion played through OpenSim's kinematics, and
OpenSim's inverse dynamics against the project's own (``mj_inverse``) at the
nodes of the shipped gaits.  The first tests need no OpenSim."""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

import crutchenv
from crutchenv import opensim_export as ox
from crutchenv.model import load_model_for
from crutchenv.references import reference_path
from crutchenv.solution import Solution

COORDS = ("trunk", "root_x", "root_z", "hip", "shoulder")   # OpenSim's order


@pytest.fixture(scope="module")
def gaits():
    return {name: Solution.load(reference_path(name)) for name in ("low", "high")}


@pytest.fixture(scope="module")
def exported(gaits, tmp_path_factory):
    """Each shipped gait exported once: {name: (solution, model, OpenSimExport)}."""
    out = {}
    for name, sol in gaits.items():
        model = load_model_for(sol)
        out[name] = (sol, model, ox.export_opensim(sol, tmp_path_factory.mktemp(name),
                                                   name=name, model=model))
    return out


def read_mot(path):
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    header = dict(line.split("=", 1) for line in lines[1:end] if "=" in line)
    labels = lines[end + 1].split("\t")
    return header, labels, np.loadtxt(lines[end + 2:], ndmin=2)


# ----------------------------------------------------------------------------- no OpenSim

def test_files_and_units(exported):
    sol, model, files = exported["low"]
    for path in (files.model, files.external_loads, files.id_setup):
        ET.parse(path)                                    # well-formed XML
    header, labels, table = read_mot(files.motion)
    assert header["inDegrees"] == "yes" and int(header["nRows"]) == sol.n_nodes
    assert labels == ["time", *COORDS]
    names = crutchenv.JOINTS
    for col, name in enumerate(labels[1:], start=1):
        q = sol.qpos[:, names.index(name)]
        expect = np.degrees(q) if name in ("trunk", "hip", "shoulder") else q
        np.testing.assert_array_equal(table[:, col], expect)
    header, labels, grf = read_mot(files.grf)
    assert header["inDegrees"] == "no" and labels[1:4] == ["foot_force_vx", "foot_force_vy",
                                                          "foot_force_vz"]
    assert np.all(grf[:, labels.index("foot_force_vz")] == 0)   # the sagittal plane


def test_axes_are_a_rotation():
    r = ox.MJ_TO_OSIM
    np.testing.assert_allclose(r @ r.T, np.eye(3))
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_array_equal(ox.to_opensim([0, -1, 0]), [0, 0, 1])   # hinge axis -> +z
    np.testing.assert_array_equal(ox.to_opensim([0, 0, 1]), [0, 1, 0])    # up -> y


def test_interval_average_of_accelerations_is_central_difference(gaits):
    """What grf="interval" does to the forces it does to the accelerations: the
    trapezoidal rule makes it the central difference of the velocities."""
    sol = gaits["low"]
    smooth = ox.interval_averaged(sol.t, sol.extra["qdd"])
    central = (sol.qvel[2:] - sol.qvel[:-2]) / (sol.t[2:] - sol.t[:-2])[:, None]
    np.testing.assert_allclose(smooth[1:-1], central, atol=1e-6)


def test_passive_expression_is_the_plugin_law(model, rng):
    """The ExpressionBasedCoordinateForce text, evaluated here, equals the C plugin."""
    par = crutchenv.model_parameters(model)["joint_passive"]
    d = mujoco.MjData(model)
    out = crutchenv.plugin_outputs
    for _ in range(20):
        d.qpos[:] = model.key("stand").qpos + rng.uniform(-1.5, 2.5, 5) * [0, 0, 0, 1, 1]
        d.qvel[:] = rng.uniform(-5, 5, 5)
        mujoco.mj_forward(model, d)
        for i, joint in enumerate(par["joints"]):
            expr = ox.passive_expression(par["k1"][i], par["b"][i], par["k2"][i],
                                         math.radians(par["qmin_deg"][i]),
                                         math.radians(par["qmax_deg"][i]))
            adr = model.jnt_qposadr[model.joint(joint).id]
            value = eval(expr.replace("^", "**"), {"max": max},   # noqa: S307 (our text)
                         {"q": d.qpos[adr], "qdot": d.qvel[adr]})
            assert value == pytest.approx(out(model, d)[f"passive_{joint}"], rel=1e-12,
                                          abs=1e-9)


def test_cli_writes_the_set(tmp_path, capsys):
    from crutchenv.cli import main
    assert main(["export", str(reference_path("high")), "--opensim", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["high.mot", "high.osim", "high_grf.mot", "high_grf.xml",
                     "high_id_setup.xml"]
    assert main(["export", str(reference_path("high"))]) == 2     # nothing to write


def test_refuses_a_non_planar_model():
    spec = crutchenv.load_spec()
    spec.joint("hip").axis = [1, 0, 0]
    with pytest.raises(ox.OpenSimExportError, match="hinges about -y"):
        ox.model_document(spec.compile())


# ----------------------------------------------------------------------------- OpenSim

@pytest.fixture(scope="module")
def osim():
    osim = pytest.importorskip("opensim", reason="the [opensim] extra is not installed")
    osim.Logger.setLevelString("warn")
    return osim


def vec(v) -> np.ndarray:
    return np.array([v.get(i) for i in range(v.size())])


def test_model_matches_the_mjcf(osim, exported):
    sol, model, files = exported["low"]
    par = crutchenv.model_parameters(model)
    m = osim.Model(str(files.model))
    s = m.initSystem()
    assert m.getTotalMass(s) == pytest.approx(sum(b["mass"] for b in par["bodies"].values()))
    for name, b in par["bodies"].items():
        body = m.getBodySet().get(name)
        assert body.getMass() == pytest.approx(b["mass"], rel=1e-15)
        np.testing.assert_allclose(vec(body.getMassCenter()), ox.to_opensim(b["ipos"]),
                                   atol=1e-15)
        inertia = body.getInertia()
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, b["iquat"])
        rot = ox.MJ_TO_OSIM @ rot.reshape(3, 3)
        full = rot @ np.diag(b["inertia"]) @ rot.T
        np.testing.assert_allclose(vec(inertia.getMoments()), np.diag(full), rtol=1e-14)
        np.testing.assert_allclose(vec(inertia.getProducts()), full[[0, 0, 1], [1, 2, 2]],
                                   atol=1e-14)
    assert vec(m.getGravity()) == pytest.approx(ox.to_opensim(par["gravity"]))
    coords = m.getCoordinateSet()
    assert sorted(coords.get(i).getName() for i in range(coords.getSize())) == \
        sorted(par["joints"])
    stops = par["joint_passive"]
    for i, joint in enumerate(stops["joints"]):
        c = coords.get(joint)
        assert c.getMotionType() == osim.Coordinate.Rotational
        assert (c.getRangeMin(), c.getRangeMax()) == pytest.approx(
            (math.radians(stops["qmin_deg"][i]), math.radians(stops["qmax_deg"][i])))
    for name in ("root_x", "root_z"):
        assert coords.get(name).getMotionType() == osim.Coordinate.Translational
    markers = m.getMarkerSet()
    assert {markers.get(i).getName() for i in range(markers.getSize())} >= set(crutchenv.SITES)


def test_muscle_paths_and_actuators(osim, exported):
    sol, model, files = exported["low"]
    m = osim.Model(str(files.model))
    s = m.initSystem()
    hip = m.getCoordinateSet().get("hip")
    hip.setValue(s, 0.4)
    m.realizeVelocity(s)
    for name in crutchenv.MUSCLES:
        par = crutchenv.model.actuator_parameters(model, name)
        mus = m.getMuscles().get(name)
        assert mus.getLength(s) == pytest.approx(par["l0"] - par["gear"] * 0.4, rel=1e-14)
        assert mus.getPath().computeMomentArm(s, hip) == pytest.approx(par["gear"], rel=1e-9)
        assert mus.getMaxIsometricForce() == par["fmax"]
    assert m.getActuators().getSize() == 6


def test_motion_plays_through_opensim_kinematics(osim, exported):
    """The .mot read by OpenSim and set on its model puts every marker where MuJoCo
    puts the site, at every node (signs, offsets, units and the axis change)."""
    sol, model, files = exported["low"]
    m = osim.Model(str(files.model))
    s = m.initSystem()
    motion = osim.Storage(str(files.motion))
    m.getSimbodyEngine().convertDegreesToRadians(motion)
    labels = list(motion.getColumnLabels().get(i) for i in range(motion.getColumnLabels().size()))
    d = mujoco.MjData(model)
    worst = 0.0
    for k in range(motion.getSize()):
        row = motion.getStateVector(k).getData()
        for j, name in enumerate(labels[1:]):
            m.getCoordinateSet().get(name).setValue(s, row.get(j), False)
        m.realizePosition(s)
        d.qpos[:] = sol.qpos[k]
        mujoco.mj_kinematics(model, d)
        for site in ("foot", "crutch_tip", "shoulder", "hip"):
            p = vec(m.getMarkerSet().get(site).getLocationInGround(s))
            worst = max(worst, np.abs(p - ox.to_opensim(d.site(site).xpos)).max())
    assert motion.getSize() == sol.n_nodes
    assert worst < 1e-12


def opensim_inverse_dynamics(osim, files, sol):
    """OpenSim's InverseDynamicsSolver at the nodes with the solution's own
    accelerations, the exported external loads and passive forces, actuators off:
    (N, 5) in qpos order."""
    m = osim.Model(str(files.model))
    cwd = os.getcwd()
    os.chdir(files.external_loads.parent)       # the loads file names its data file
    try:
        m.addModelComponent(osim.ExternalLoads(files.external_loads.name, True))
        s = m.initSystem()
    finally:
        os.chdir(cwd)
    for i in range(m.getActuators().getSize()):
        m.getActuators().get(i).setAppliesForce(s, False)
    solver, coords = osim.InverseDynamicsSolver(m), m.getCoordinateSet()
    names = list(crutchenv.JOINTS)
    for i, name in enumerate(names):            # which mobility is which coordinate
        coords.get(name).setSpeedValue(s, i + 1.0)
    order = [names[int(round(u)) - 1] for u in vec(s.getU())]
    out = np.empty((sol.n_nodes, 5))
    for k in range(sol.n_nodes):
        s.setTime(float(sol.t[k]))
        for name in order:
            coords.get(name).setValue(s, float(sol.qpos[k, names.index(name)]), False)
            coords.get(name).setSpeedValue(s, float(sol.qvel[k, names.index(name)]))
        m.realizeVelocity(s)
        udot = osim.Vector([float(sol.extra["qdd"][k, names.index(n)]) for n in order])
        tau = vec(solver.solve(s, udot))
        out[k, [names.index(n) for n in order]] = tau
    return out


@pytest.mark.parametrize("name", ["low", "high"])
def test_inverse_dynamics_solver_equals_mj_inverse(osim, exported, name):
    """Same accelerations in, same generalized forces out: the .osim and the
    external loads carry the model's inertia, gravity, contact forces and passive
    moments exactly.  Exported with the raw nodal forces (grf="nodes") for this."""
    sol, model, files = exported[name]
    files = ox.export_opensim(sol, files.model.parent / "nodes", name=name, model=model,
                              grf="nodes")
    _, own = ox.mujoco_inverse_dynamics(sol, model)
    theirs = opensim_inverse_dynamics(osim, files, sol)
    assert np.abs(theirs - own).max() < 1e-8      # N, N m (measured: 5e-12)


@pytest.mark.parametrize("name", ["low", "high"])
def test_inverse_dynamics_tool_on_the_files(osim, exported, name):
    """OpenSim's InverseDynamicsTool from the exported setup (its accelerations come
    from splines through the motion's nodes) against the project's own hip and
    shoulder moments: measured on the shipped gaits, median |error| 0.3-0.6 N m,
    RMS 3-8 N m, largest 15-43 N m right after foot strike (an impact that 100
    nodes sample coarsely)."""
    sol, model, files = exported[name]
    tool = osim.InverseDynamicsTool(str(files.id_setup))
    cwd = os.getcwd()
    os.chdir(files.id_setup.parent)
    try:
        assert tool.run()
    finally:
        os.chdir(cwd)
    result = osim.TimeSeriesTable(str(files.id_setup.parent / files.id_output))
    np.testing.assert_allclose(np.array(result.getIndependentColumn()), sol.t, atol=1e-7)
    names, own = ox.mujoco_inverse_dynamics(sol, model)
    for joint in ("hip", "shoulder"):
        err = result.getDependentColumn(f"{joint}_moment").to_numpy() - own[:, names.index(joint)]
        assert np.median(np.abs(err)) < 1.0
        assert np.sqrt(np.mean(err**2)) < 10.0
