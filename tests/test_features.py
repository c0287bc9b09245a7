"""Gait features (crutchenv.features) and the ``compare`` command, on every
shipped reference gait (globbed, as in test_references.py).

Each feature is recomputed here from the solution's arrays and from physics
(the CasADi contact law of optimize.dynamics for the forces, docs/model.md sec. 9.2
for the effort), never from the code under test.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import crutchenv
from crutchenv import cli
from crutchenv.features import LOADED_N, format_table, gait_features
from crutchenv.model import ACTUATORS, load_model
from crutchenv.solution import Solution
from optimize import model_functions

DATA = Path(crutchenv.__file__).parent / "data"
SHIPPED = sorted(DATA.glob("*.npz"))
G = 9.81


@pytest.fixture(scope="module", params=SHIPPED, ids=[p.stem for p in SHIPPED])
def gait(request):
    solution = Solution.load(request.param)
    return solution, gait_features(solution)


def test_timing_features(gait):
    sol, f = gait
    T = sol.t[-1] - sol.t[0]
    stride = sol.x[-1, 0] - sol.x[0, 0]
    assert f["cycle_time_s"] == pytest.approx(T, rel=1e-12)
    assert f["stride_m"] == pytest.approx(stride, rel=1e-12)
    # the speed the solve was asked for; stride = speed x cycle time
    assert f["speed_m_s"] == pytest.approx(sol.options["speed"], rel=1e-6)
    assert f["stride_m"] == pytest.approx(f["speed_m_s"] * f["cycle_time_s"], rel=1e-9)
    # phase durations from the node times at the phase boundaries
    bounds = sol.t[sol.phase_start_nodes]
    durations = dict(zip(sol.phase_names, np.diff(bounds)))
    assert f["phase_durations_s"] == pytest.approx(durations, rel=1e-9)
    assert f["double_support_s"] == pytest.approx(
        {k: v for k, v in durations.items() if k.startswith("double_support")}, rel=1e-9)
    # crutch stance: the phases in which the tips are down, by name (crutch
    # strike opens the first double support, lift-off closes the second)
    tips_down = sum(v for k, v in durations.items() if k != "foot_stance")
    assert f["crutch_stance_fraction"] == pytest.approx(tips_down / T, rel=1e-9)
    assert 0.3 < f["crutch_stance_fraction"] < 0.9


def test_kinematic_and_activation_features(gait):
    sol, f = gait
    for key, col in (("trunk_range_deg", 2), ("hip_range_deg", 3), ("shoulder_range_deg", 4)):
        q = np.degrees(sol.x[:, col])
        assert f[key] == pytest.approx([q.min(), q.max()], abs=1e-9), key
    act = sol.x[:, 10:]
    T = sol.t[-1]
    mean = np.sum(0.5 * (act[1:] + act[:-1]) * np.diff(sol.t)[:, None], axis=0) / T
    assert f["peak_activation"] == pytest.approx(dict(zip(ACTUATORS, act.max(axis=0))))
    assert f["mean_activation"] == pytest.approx(dict(zip(ACTUATORS, mean)), rel=1e-9)
    if sol.options["sci"] == "high":
        # no hip muscle control: the hip activations stay at (near) zero
        assert max(f["peak_activation"][a] for a in ACTUATORS[:4]) < 0.05
    # the effort is docs/model.md's J = (1/T) integral sum a^2 dt (trapezoid over the
    # nodes, as the NLP; measured: the stored J equals it to 1e-15 relative)
    effort = np.sum(0.5 * ((act[1:] ** 2).sum(1) + (act[:-1] ** 2).sum(1)) * np.diff(sol.t)) / T
    assert f["effort_J"] == sol.objective
    assert f["effort_J"] == pytest.approx(effort, rel=1e-6)


def test_force_features_follow_the_contact_law(gait):
    """Peak vertical forces from the CasADi contact law at the nodes (the
    optimizer's), in N and in body weights.  The weight is what the ground
    carries on average over a periodic cycle: the person (options' mass) with
    2 KAFOs (2.0 kg each) and 2 crutches (0.6 kg each, docs/model.md sec. 2.1)."""
    sol, f = gait
    model = load_model(sol.body)
    fn = model_functions(model)
    x = sol.x
    grf = np.asarray(fn.ground_reaction_forces.map(len(x))(x[:, :5].T, x[:, 5:10].T))
    grf = grf.reshape(2, len(x), 2)   # rows sites, mapped columns: sites x nodes x [Fx, Fy]
    row = {s: fn.contact_sites.index(s) for s in ("foot", "crutch_tip")}
    peak_foot = grf[row["foot"], :, 1].max()
    peak_tip = grf[row["crutch_tip"], :, 1].max()
    assert f["peak_foot_force_N"] == pytest.approx(peak_foot, rel=1e-6)
    assert f["peak_tip_force_N"] == pytest.approx(peak_tip, rel=1e-6)
    # momentum is periodic, so the mean vertical force over the cycle is the
    # weight (measured within 6e-5 on the three shipped gaits)
    fy = grf[:, :, 1].sum(axis=0)
    mean_fy = np.sum(0.5 * (fy[1:] + fy[:-1]) * np.diff(sol.t)) / sol.t[-1]
    weight = (sol.options["mass"] + 2 * 2.0 + 2 * 0.6) * G
    assert mean_fy == pytest.approx(weight, rel=1e-3)
    assert f["peak_foot_force_bw"] == pytest.approx(peak_foot / weight, rel=1e-3)
    assert f["peak_tip_force_bw"] == pytest.approx(peak_tip / weight, rel=1e-3)
    assert max(f["peak_foot_force_bw"], f["peak_tip_force_bw"]) > 0.5
    # sliding: dissipated work >= 0; with the stance contacts held below
    # max_slip, a loaded point slides at most max_slip x its loaded time
    for site in ("foot", "crutch_tip"):
        assert f["friction_work_J"][site] >= 0
        assert f["loaded_slide_m"][site] >= 0
    if sol.options.get("max_slip") is not None:
        for site in ("foot", "crutch_tip"):
            fy_site = grf[row[site], :, 1]
            loaded = np.sum(np.diff(sol.t) * (fy_site[1:] > LOADED_N))
            assert f["loaded_slide_m"][site] <= sol.options["max_slip"] * (loaded + 0.05)


def test_compare_command(tmp_path, capsys):
    out = tmp_path / "out" / "compare.json"
    files = [str(p) for p in SHIPPED]
    labels = [f"g{k}" for k in range(len(SHIPPED))]
    assert cli.main(["compare", *files, "--labels", ",".join(labels), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert list(data) == labels
    table = format_table([gait_features(Solution.load(p)) for p in SHIPPED], labels)
    assert table in printed and f"wrote {out}" in printed
    for label, path in zip(labels, SHIPPED):
        want = json.loads(json.dumps(gait_features(Solution.load(path))))
        assert data[label] == want, label
    header = printed.splitlines()[0].split()
    assert header == labels
    stride = next(line for line in printed.splitlines() if line.startswith("stride_m"))
    assert stride.split()[1:] == [f"{data[k]['stride_m']:.3f}" for k in labels]
    # default labels: the file stems; no temporary files left
    assert cli.main(["compare", files[0]]) == 0
    assert capsys.readouterr().out.splitlines()[0].split() == [SHIPPED[0].stem]
    assert [p.name for p in out.parent.iterdir()] == ["compare.json"]
    # bad input: exit 2
    assert cli.main(["compare", *files, "--labels", "a"]) == 2
    assert "--labels" in capsys.readouterr().err
    assert cli.main(["compare", str(tmp_path / "missing.npz")]) == 2
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a solution")
    assert cli.main(["compare", files[0], str(bad)]) == 2
