"""The OpenSim export (crutchenv.opensim_export), checked with the real OpenSim 4.x
(the ``[opensim]`` extra) against the compiled MuJoCo model: the model's mass
properties and coordinates, the motion played through OpenSim's kinematics, and
OpenSim's inverse dynamics against the project's own (``mj_inverse``) at the
nodes of the shipped gaits.  The first tests need no OpenSim.

OpenSim runs in a child process (this file run as a script, :func:`opensim_side`):
the opensim wheel bundles its own CasADi library under the same soname as the
casadi wheel's (libcasadi.so.3.7), so a process that has imported one cannot
import the other, and the test session imports casadi (``optimize``) at
collection.  The child imports crutchenv and opensim only; it reports what
OpenSim computed as JSON, and the tests here compare it with MuJoCo."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

import crutchenv
from crutchenv import opensim_export as ox
from crutchenv.model import load_model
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
        model = load_model(sol.body)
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


def test_a_scaled_body_exports_as_it_is(tmp_path):
    """Masses, lengths and the crutch tip come from the compiled model."""
    model = crutchenv.load_model(mass=60, height=1.65, crutch_length=1.30)
    path = ox.write_model(model, tmp_path / "small.osim")
    root = ET.parse(path).getroot()
    masses = [float(e.text) for e in root.iter("mass")]
    assert sum(masses) == pytest.approx(float(model.body_mass.sum()))
    tip = next(e for e in root.iter("Marker") if e.get("name") == "crutch_tip")
    assert [float(v) for v in tip.find("location").text.split()] == pytest.approx(
        [0.0, -1.30, 0.0])


def test_refuses_a_non_planar_model():
    spec = crutchenv.load_spec()
    spec.joint("hip").axis = [1, 0, 0]
    with pytest.raises(ox.OpenSimExportError, match="hinges about -y"):
        ox.model_document(spec.compile())


# ----------------------------------------------------------------------------- OpenSim

SITE_MARKERS = ("foot", "crutch_tip", "shoulder", "hip")


def _vec(v) -> list:
    return [v.get(i) for i in range(v.size())]


def _model_facts(osim, path: Path) -> dict:
    """Mass properties, coordinates, markers, muscle paths of the .osim."""
    m = osim.Model(str(path))
    s = m.initSystem()
    bodies = {}
    for i in range(m.getBodySet().getSize()):
        b = m.getBodySet().get(i)
        inertia = b.getInertia()
        bodies[b.getName()] = {"mass": b.getMass(), "com": _vec(b.getMassCenter()),
                               "moments": _vec(inertia.getMoments()),
                               "products": _vec(inertia.getProducts())}
    coords = m.getCoordinateSet()
    coordinates = {coords.get(i).getName(): {
        "rotational": coords.get(i).getMotionType() == osim.Coordinate.Rotational,
        "range": [coords.get(i).getRangeMin(), coords.get(i).getRangeMax()]}
        for i in range(coords.getSize())}
    hip = coords.get("hip")
    hip.setValue(s, 0.4)
    m.realizeVelocity(s)
    muscles = {}
    for i in range(m.getMuscles().getSize()):
        mus = m.getMuscles().get(i)
        muscles[mus.getName()] = {"length_at_0.4": mus.getLength(s),
                                  "moment_arm": mus.getPath().computeMomentArm(s, hip),
                                  "fmax": mus.getMaxIsometricForce()}
    markers = m.getMarkerSet()
    return {"version": osim.__version__, "total_mass": m.getTotalMass(s), "bodies": bodies,
            "gravity": _vec(m.getGravity()), "coordinates": coordinates,
            "markers": [markers.get(i).getName() for i in range(markers.getSize())],
            "muscles": muscles, "n_actuators": m.getActuators().getSize()}


def _play_motion(osim, model_path: Path, motion_path: Path) -> dict:
    """Marker positions in ground at every row of the .mot, as OpenSim reads it."""
    m = osim.Model(str(model_path))
    s = m.initSystem()
    motion = osim.Storage(str(motion_path))
    m.getSimbodyEngine().convertDegreesToRadians(motion)
    labels = [motion.getColumnLabels().get(i) for i in range(motion.getColumnLabels().size())]
    out = {site: [] for site in SITE_MARKERS}
    for k in range(motion.getSize()):
        row = motion.getStateVector(k).getData()
        for j, name in enumerate(labels[1:]):
            m.getCoordinateSet().get(name).setValue(s, row.get(j), False)
        m.realizePosition(s)
        for site in SITE_MARKERS:
            out[site].append(_vec(m.getMarkerSet().get(site).getLocationInGround(s)))
    return out


def _id_solver(osim, files: dict, sol: Solution) -> list:
    """OpenSim's InverseDynamicsSolver at the nodes with the solution's own
    accelerations, the exported external loads and passive forces, actuators off:
    (N, 5) in qpos order."""
    m = osim.Model(files["model"])
    cwd = os.getcwd()
    os.chdir(Path(files["external_loads"]).parent)   # the loads file names its data file
    try:
        m.addModelComponent(osim.ExternalLoads(Path(files["external_loads"]).name, True))
        s = m.initSystem()
    finally:
        os.chdir(cwd)
    for i in range(m.getActuators().getSize()):
        m.getActuators().get(i).setAppliesForce(s, False)
    solver, coords = osim.InverseDynamicsSolver(m), m.getCoordinateSet()
    names = list(crutchenv.JOINTS)
    for i, name in enumerate(names):                 # which mobility is which coordinate
        coords.get(name).setSpeedValue(s, i + 1.0)
    order = [names[int(round(u)) - 1] for u in _vec(s.getU())]
    out = np.empty((sol.n_nodes, 5))
    for k in range(sol.n_nodes):
        s.setTime(float(sol.t[k]))
        for name in order:
            coords.get(name).setValue(s, float(sol.qpos[k, names.index(name)]), False)
            coords.get(name).setSpeedValue(s, float(sol.qvel[k, names.index(name)]))
        m.realizeVelocity(s)
        udot = osim.Vector([float(sol.extra["qdd"][k, names.index(n)]) for n in order])
        out[k, [names.index(n) for n in order]] = _vec(solver.solve(s, udot))
    return out.tolist()


def _id_tool(osim, setup: Path, output: str) -> dict:
    """Run the InverseDynamicsTool from the exported setup; its output table."""
    cwd = os.getcwd()
    os.chdir(setup.parent)
    try:
        ok = osim.InverseDynamicsTool(setup.name).run()
    finally:
        os.chdir(cwd)
    table = osim.TimeSeriesTable(str(setup.parent / output))
    labels = list(table.getColumnLabels())
    return {"ok": bool(ok), "time": list(table.getIndependentColumn()),
            "columns": {lab: table.getDependentColumn(lab).to_numpy().tolist()
                        for lab in labels}}


def opensim_side(args: dict) -> dict:
    """Everything OpenSim computes for one exported gait (in the child process)."""
    import opensim as osim
    osim.Logger.setLevelString("warn")
    sol = Solution.load(args["solution"])
    files, nodes = args["files"], args["nodes_files"]
    return {"model": _model_facts(osim, Path(files["model"])),
            "markers": _play_motion(osim, Path(files["model"]), Path(files["motion"])),
            "id_solver": _id_solver(osim, nodes, sol),
            "id_tool": _id_tool(osim, Path(files["id_setup"]), files["id_output"])}


def _paths(files: ox.OpenSimExport) -> dict:
    return {k: str(v) for k, v in vars(files).items()}


@pytest.fixture(scope="module")
def opensim_results(exported):
    """{gait: what OpenSim computed}, from one child process per gait.  Skipped
    only if the opensim package is not installed (CI installs the extra)."""
    if importlib.util.find_spec("opensim") is None:
        pytest.skip("the [opensim] extra is not installed")
    out = {}
    for name, (sol, model, files) in exported.items():
        nodes = ox.export_opensim(sol, files.model.parent / "nodes", name=name, model=model,
                                  grf="nodes")
        args = {"solution": str(reference_path(name)), "files": _paths(files),
                "nodes_files": _paths(nodes)}
        proc = subprocess.run([sys.executable, __file__, json.dumps(args)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


def test_model_matches_the_mjcf(opensim_results, exported):
    sol, model, _ = exported["low"]
    facts = opensim_results["low"]["model"]
    par = crutchenv.model_parameters(model)
    assert facts["version"].startswith("4.")
    assert facts["total_mass"] == pytest.approx(sum(b["mass"] for b in par["bodies"].values()))
    assert set(facts["bodies"]) == set(par["bodies"])
    for name, b in par["bodies"].items():
        body = facts["bodies"][name]
        assert body["mass"] == pytest.approx(b["mass"], rel=1e-15)
        np.testing.assert_allclose(body["com"], ox.to_opensim(b["ipos"]), atol=1e-15)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, b["iquat"])
        rot = ox.MJ_TO_OSIM @ rot.reshape(3, 3)
        full = rot @ np.diag(b["inertia"]) @ rot.T
        np.testing.assert_allclose(body["moments"], np.diag(full), rtol=1e-14)
        np.testing.assert_allclose(body["products"], full[[0, 0, 1], [1, 2, 2]], atol=1e-14)
    np.testing.assert_allclose(facts["gravity"], ox.to_opensim(par["gravity"]))
    coords = facts["coordinates"]
    assert sorted(coords) == sorted(par["joints"])
    stops = par["joint_passive"]
    for i, joint in enumerate(stops["joints"]):
        assert coords[joint]["rotational"]
        assert coords[joint]["range"] == pytest.approx(
            [math.radians(stops["qmin_deg"][i]), math.radians(stops["qmax_deg"][i])])
    assert coords["trunk"]["rotational"]
    assert not coords["root_x"]["rotational"] and not coords["root_z"]["rotational"]
    assert set(facts["markers"]) >= set(crutchenv.SITES)


def test_muscle_paths_and_actuators(opensim_results, exported):
    sol, model, _ = exported["low"]
    facts = opensim_results["low"]["model"]
    assert sorted(facts["muscles"]) == sorted(crutchenv.MUSCLES)
    for name, got in facts["muscles"].items():
        par = crutchenv.model.actuator_parameters(model, name)
        assert got["length_at_0.4"] == pytest.approx(par["l0"] - par["gear"] * 0.4, rel=1e-14)
        assert got["moment_arm"] == pytest.approx(par["gear"], rel=1e-9)
        assert got["fmax"] == par["fmax"]
    assert facts["n_actuators"] == 6


def test_motion_plays_through_opensim_kinematics(opensim_results, exported):
    """The .mot read by OpenSim and set on its model puts every marker where MuJoCo
    puts the site, at every node (signs, offsets, units and the axis change)."""
    sol, model, _ = exported["low"]
    markers = opensim_results["low"]["markers"]
    d = mujoco.MjData(model)
    for site in SITE_MARKERS:
        assert len(markers[site]) == sol.n_nodes
    worst = 0.0
    for k in range(sol.n_nodes):
        d.qpos[:] = sol.qpos[k]
        mujoco.mj_kinematics(model, d)
        for site in SITE_MARKERS:
            err = np.abs(np.array(markers[site][k]) - ox.to_opensim(d.site(site).xpos))
            worst = max(worst, float(err.max()))
    assert worst < 1e-12                            # m (measured 7e-16)


@pytest.mark.parametrize("name", ["low", "high"])
def test_inverse_dynamics_solver_equals_mj_inverse(opensim_results, exported, name):
    """Same accelerations in, same generalized forces out: the .osim and the
    external loads carry the model's inertia, gravity, contact forces and passive
    moments exactly.  Exported with the raw nodal forces (grf="nodes") for this."""
    sol, model, _ = exported[name]
    _, own = ox.mujoco_inverse_dynamics(sol, model)
    theirs = np.array(opensim_results[name]["id_solver"])
    assert np.abs(theirs - own).max() < 1e-8      # N, N m (measured: 9e-12)


@pytest.mark.parametrize("name", ["low", "high"])
def test_inverse_dynamics_tool_on_the_files(opensim_results, exported, name):
    """OpenSim's InverseDynamicsTool from the exported setup (its accelerations come
    from splines through the motion's nodes) against the project's own hip and
    shoulder moments: measured on the shipped gaits, median |error| 0.3-0.6 N m,
    RMS 3-8 N m, largest 15-43 N m right after foot strike (an impact that 100
    nodes sample coarsely)."""
    sol, model, _ = exported[name]
    result = opensim_results[name]["id_tool"]
    assert result["ok"]
    np.testing.assert_allclose(result["time"], sol.t, atol=1e-7)
    names, own = ox.mujoco_inverse_dynamics(sol, model)
    for joint in ("hip", "shoulder"):
        err = np.array(result["columns"][f"{joint}_moment"]) - own[:, names.index(joint)]
        assert np.median(np.abs(err)) < 1.0
        assert np.sqrt(np.mean(err**2)) < 10.0


if __name__ == "__main__":           # the child process of opensim_results
    print(json.dumps(opensim_side(json.loads(sys.argv[1]))))
