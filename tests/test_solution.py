"""Tests of crutchenv.solution: the solution file format and its helpers."""

from __future__ import annotations

import json
import os
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from crutchenv import solution as sm
from crutchenv.solution import (
    CONTROL_NAMES,
    FORMAT_KIND,
    FORMAT_VERSION,
    NU,
    NX,
    STATE_NAMES,
    Solution,
    SolutionError,
    compare_params,
)

N = 21
PHASES4 = ["double_support_1", "crutch_stance", "double_support_2", "foot_stance"]
CONTACTS4 = [(True, True), (True, False), (True, True), (False, True)]
NODES4 = [0, 3, 10, 13, 20]


def make_solution(
    names=PHASES4, contacts=CONTACTS4, nodes=NODES4, n=N, cycle=1.3, **overrides
) -> Solution:
    """A small self-consistent synthetic solution (no physics)."""
    # non-uniform mesh: phases of different durations, uniform nodes inside each
    bounds = np.cumsum([0.0] + [0.1 * (k + 1) for k in range(len(names))])
    bounds *= cycle / bounds[-1]
    t = np.concatenate(
        [np.linspace(bounds[k], bounds[k + 1], nodes[k + 1] - nodes[k] + 1)[:-1]
         for k in range(len(names))] + [[bounds[-1]]]
    )
    t[0] = 0.0
    s = 2 * np.pi * t / cycle
    x = np.column_stack([np.sin(s * (j + 1) + j) * 0.3 for j in range(NX)])
    x[:, 0] = 0.9 * t  # root_x moves forward
    x[:, 10:] = 0.5 + 0.4 * np.sin(s[:, None] + np.arange(6))
    u = 0.5 + 0.45 * np.cos(s[:, None] * 2 + np.arange(NU))
    fields = dict(
        t=t, x=x, u=u,
        phase_names=list(names), phase_contacts=list(contacts),
        phase_durations=np.diff(t[nodes]), phase_start_nodes=np.array(nodes),
        objective=12.345678901234567, status="Solve_Succeeded", success=True,
        iterations=87, solve_time=3.25,
        options={"sci": "T6", "hip_strength": 0.5, "mass": 70.0, "height": 1.75,
                 "crutch_length": 1.2, "speed": None, "p": 2, "nodes": n,
                 "method": "hermite_simpson", "phases": len(names),
                 "weights": [1.0, 0.1, 1e-3]},
        model_params={"body": {"trunk": {"mass": 40.25, "inertia": [1.5, 2.0, 0.3]}},
                      "muscle": {"names": list(CONTROL_NAMES), "fmax": [1000.0] * 6},
                      "gravity": -9.81, "timestep": 0.002},
        versions={"crutchgait": "0.1.0", "numpy": np.__version__, "ipopt": "3.14.16"},
        extra={"x_mid": 0.5 * (x[1:] + x[:-1]), "u_mid": 0.5 * (u[1:] + u[:-1]),
               "lam": np.arange(7, dtype=np.int32)},
    )
    fields.update(overrides)
    return Solution(**fields)


def make_two_phase() -> Solution:
    return make_solution(["crutch_stance", "foot_stance"], [(True, False), (False, True)],
                         [0, 8, 20])


@pytest.fixture
def sol() -> Solution:
    return make_solution()


def rewrite(src, dst, meta_changes=None, drop=(), **arrays):
    """Copy the npz ``src`` to ``dst`` changing metadata and/or arrays."""
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files if k not in drop}
    if meta_changes is not None:
        meta = json.loads(data["meta"].item())
        meta.update(meta_changes)
        data["meta"] = np.array(json.dumps(meta))
    data.update(arrays)
    np.savez(dst, **data)
    return dst


def listing(d):
    return sorted(p.name for p in d.iterdir())


# ---------------------------------------------------------------- basics


def test_constants():
    assert len(STATE_NAMES) == NX == 16 and len(set(STATE_NAMES)) == 16
    assert STATE_NAMES[:5] == ["root_x", "root_z", "trunk", "hip", "shoulder"]
    assert STATE_NAMES[5] == "root_x_vel" and STATE_NAMES[10] == "act_iliopsoas"
    assert CONTROL_NAMES[3] == "rectus_femoris" and NU == 6
    assert FORMAT_KIND == "crutchgait.solution" and FORMAT_VERSION == 1
    assert issubclass(SolutionError, ValueError)


def test_module_imports_no_heavy_dependencies():
    src = Path(sm.__file__).read_text()
    for mod in ("mujoco", "casadi", "matplotlib", "optimize"):
        assert f"import {mod}" not in src and f"from {mod}" not in src


def test_views_and_properties(sol):
    assert sol.n_nodes == N and sol.n_phases == 4
    assert np.shares_memory(sol.qpos, sol.x) and sol.qpos.shape == (N, 5)
    assert sol.qvel.shape == (N, 5) and sol.act.shape == (N, 6)
    assert np.array_equal(sol.act, sol.x[:, 10:])
    assert sol.cycle_time == pytest.approx(1.3)
    assert sol.stride_length == pytest.approx(0.9 * 1.3)
    assert sol.speed == pytest.approx(0.9)


def test_construction_copies_and_normalizes():
    s = make_solution(options={"nodes": np.int64(5), "pair": (1, 2), "arr": np.array([1.0])},
                      success=np.bool_(True), iterations=np.int64(4),
                      phase_start_nodes=list(NODES4))
    assert s.options == {"nodes": 5, "pair": [1, 2], "arr": [1.0]}
    assert s.success is True and type(s.iterations) is int
    assert s.phase_start_nodes.dtype == np.int64
    assert all(type(c) is tuple for c in s.phase_contacts)
    x = s.x.copy()
    s2 = make_solution(x=x)
    x[0, 0] = 99.0
    assert s2.x[0, 0] != 99.0


def test_summary_four_phase(sol):
    s = sol.summary()
    d = np.diff(sol.t[NODES4])
    assert s["status"] == "Solve_Succeeded" and s["success"] is True
    assert s["objective"] == sol.objective and s["iterations"] == 87
    assert s["solve_time"] == 3.25 and s["n_nodes"] == N
    assert s["cycle_time"] == pytest.approx(1.3)
    assert s["stride_length"] == pytest.approx(1.17) and s["speed"] == pytest.approx(0.9)
    for name, dk in zip(PHASES4, d):
        assert s[f"duration_{name}"] == pytest.approx(dk)
    # tips are on the ground in every phase but foot_stance
    assert s["crutch_stance_fraction"] == pytest.approx((d[0] + d[1] + d[2]) / 1.3)
    assert s["crutch_stance_fraction"] == pytest.approx(1 - 0.4)
    assert all(np.isscalar(v) for v in s.values())
    json.dumps(s)


def test_summary_two_phase():
    s2 = make_two_phase()
    assert s2.phase_names == ["crutch_stance", "foot_stance"]
    assert s2.crutch_stance_fraction == pytest.approx(1 / 3)
    assert s2.summary()["duration_foot_stance"] == pytest.approx(1.3 * 2 / 3)


def test_phase_of_time(sol):
    b = sol.t[NODES4]
    assert sol.phase_of_time(0.0) == 0
    assert sol.phase_of_time(b[1] + 1e-9) == 1
    assert sol.phase_of_time(b[1]) == 1  # boundaries belong to the later phase
    assert sol.phase_of_time(b[4] - 1e-9) == 3
    assert sol.phase_of_time(sol.cycle_time) == 0  # periodic
    assert sol.phase_of_time(2 * sol.cycle_time + b[2] + 1e-6) == 2
    assert sol.phase_of_time(-1e-6) == 3
    ks = sol.phase_of_time(sol.t[:-1])
    expected = np.repeat(np.arange(4), np.diff(NODES4))
    assert np.array_equal(ks, expected)
    assert isinstance(sol.phase_of_time(0.1), int)


# ---------------------------------------------------------------- round trip


def test_round_trip_exact(sol, tmp_path):
    path = sol.save(tmp_path / "sub" / "dir" / "gait.npz")  # parents created
    assert listing(path.parent) == ["gait.npz"]
    back = Solution.load(path)
    for k in ("t", "x", "u", "phase_durations", "phase_start_nodes"):
        a, b = getattr(sol, k), getattr(back, k)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    assert set(back.extra) == {"x_mid", "u_mid", "lam"}
    for k, v in sol.extra.items():
        assert back.extra[k].dtype == v.dtype and back.extra[k].tobytes() == v.tobytes()
    for k in ("phase_names", "phase_contacts", "objective", "status", "success",
              "iterations", "solve_time", "options", "model_params", "versions"):
        assert getattr(back, k) == getattr(sol, k), k
    assert back == sol
    assert back.source == str(path)
    # loads with plain numpy, without pickle
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].item())
        assert meta["kind"] == FORMAT_KIND and meta["format_version"] == FORMAT_VERSION
        assert meta["state_names"] == STATE_NAMES


def test_round_trip_without_extra_and_equality(tmp_path):
    s = make_two_phase()
    s.extra = {}
    back = Solution.load(s.save(tmp_path / "a.npz"))
    assert back == s and back.extra == {}
    other = make_two_phase()
    other.x[3, 3] = np.nextafter(other.x[3, 3], 10)
    assert other != make_two_phase()


def test_save_requires_npz_suffix(sol, tmp_path):
    with pytest.raises(SolutionError, match="npz"):
        sol.save(tmp_path / "gait.sol")
    assert listing(tmp_path) == []


def test_save_overwrites(sol, tmp_path):
    p = tmp_path / "g.npz"
    sol.save(p)
    sol.objective = 1.0
    sol.save(p)
    assert Solution.load(p).objective == 1.0
    assert listing(tmp_path) == ["g.npz"]


def test_saved_file_honours_umask(sol, tmp_path):
    if sys.platform.startswith("win"):
        pytest.skip("POSIX permissions")
    old = os.umask(0o022)
    try:
        p = sol.save(tmp_path / "g.npz")
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644


# ---------------------------------------------------------------- atomicity


def test_atomic_save_keeps_old_file_on_validation_failure(sol, tmp_path):
    p = sol.save(tmp_path / "g.npz")
    before = p.read_bytes()
    sol.u[2, 1] = 1.5  # invalidate after construction
    with pytest.raises(SolutionError, match=r"u\[2, 1\]"):
        sol.save(p)
    assert p.read_bytes() == before
    assert listing(tmp_path) == ["g.npz"]


def test_atomic_save_keeps_old_file_when_writing_fails(sol, tmp_path, monkeypatch):
    p = sol.save(tmp_path / "g.npz")
    before = p.read_bytes()

    def broken_savez(f, **arrays):
        f.write(b"partial garbage")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    sol.objective = 2.0
    with pytest.raises(OSError, match="disk full"):
        sol.save(p)
    assert p.read_bytes() == before
    assert listing(tmp_path) == ["g.npz"]
    monkeypatch.undo()
    assert Solution.load(p).objective == pytest.approx(12.345678901234567)


def test_atomic_save_no_file_created_on_failure(sol, tmp_path, monkeypatch):
    monkeypatch.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(OSError("nope")))
    with pytest.raises(OSError):
        sol.save(tmp_path / "new.npz")
    assert listing(tmp_path) == []


# ---------------------------------------------------------------- refusing bad files


def test_missing_file(tmp_path):
    p = tmp_path / "nope.npz"
    with pytest.raises(SolutionError, match="no such solution file") as e:
        Solution.load(p)
    assert str(p) in str(e.value) and "crutchgait optimize" in str(e.value)


def test_directory_refused(tmp_path):
    with pytest.raises(SolutionError, match="not a regular file"):
        Solution.load(tmp_path)


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.0])
def test_truncated_file_refused(sol, tmp_path, fraction):
    p = sol.save(tmp_path / "g.npz")
    data = p.read_bytes()
    bad = tmp_path / "trunc.npz"
    bad.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(SolutionError, match="truncated or corrupt") as e:
        Solution.load(bad)
    assert str(bad) in str(e.value) and "regenerate" in str(e.value)


def test_random_bytes_refused(tmp_path):
    bad = tmp_path / "rand.npz"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(SolutionError, match="truncated or corrupt"):
        Solution.load(bad)


def test_corrupted_member_refused(sol, tmp_path):
    p = sol.save(tmp_path / "g.npz")
    data = bytearray(p.read_bytes())
    # flip bytes inside the data of the first member (after its local header)
    for i in range(200, 260):
        data[i] ^= 0xFF
    bad = tmp_path / "flip.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(SolutionError):
        Solution.load(bad)


def test_foreign_npz_refused(tmp_path):
    p = tmp_path / "other.npz"
    np.savez(p, a=np.arange(3), b=np.ones((2, 2)))
    with pytest.raises(SolutionError, match="not a crutchgait solution file") as e:
        Solution.load(p)
    assert str(p) in str(e.value)


def test_foreign_kind_refused(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    p = rewrite(src, tmp_path / "k.npz", {"kind": "someone.else"})
    with pytest.raises(SolutionError, match="not a crutchgait solution file.*someone.else"):
        Solution.load(p)


def test_npy_and_plain_zip_refused(tmp_path):
    npy = tmp_path / "a.npy"
    np.save(npy, np.arange(4))
    with pytest.raises(SolutionError, match="not a crutchgait solution file"):
        Solution.load(npy)
    z = tmp_path / "z.npz"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("meta.npy", "hello")
        f.writestr("readme.txt", "hello")
    with pytest.raises(SolutionError, match="not a crutchgait solution file"):
        Solution.load(z)


@pytest.mark.parametrize("version,needle", [(2, "upgrade crutchgait"), (0, "regenerate"),
                                            ("1", "regenerate")])
def test_wrong_format_version_refused(sol, tmp_path, version, needle):
    src = sol.save(tmp_path / "g.npz")
    p = rewrite(src, tmp_path / "v.npz", {"format_version": version})
    with pytest.raises(SolutionError, match="format version") as e:
        Solution.load(p)
    msg = str(e.value)
    assert repr(version) in msg and f"reads format version {FORMAT_VERSION}" in msg
    assert needle in msg and str(p) in msg


def test_corrupt_meta_json_refused(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    p = rewrite(src, tmp_path / "m.npz", meta=np.array("{not json"))
    with pytest.raises(SolutionError, match="corrupt metadata"):
        Solution.load(p)


def test_missing_keys_refused(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    p = rewrite(src, tmp_path / "a.npz", drop=("u",))
    with pytest.raises(SolutionError, match=r"arrays \['u'\] are missing"):
        Solution.load(p)
    p = rewrite(src, tmp_path / "b.npz", drop=("extra__x_mid",))
    with pytest.raises(SolutionError, match="extra__x_mid"):
        Solution.load(p)
    with np.load(src) as z:
        meta = json.loads(z["meta"].item())
    del meta["objective"]
    p = rewrite(src, tmp_path / "c.npz", meta=np.array(json.dumps(meta)))
    with pytest.raises(SolutionError, match="objective"):
        Solution.load(p)
    p = rewrite(src, tmp_path / "d.npz", junk=np.zeros(2))
    with pytest.raises(SolutionError, match="unexpected arrays"):
        Solution.load(p)


def test_incompatible_state_layout_refused(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    p = rewrite(src, tmp_path / "s.npz", {"state_names": STATE_NAMES[::-1]})
    with pytest.raises(SolutionError, match="not this crutchgait's model"):
        Solution.load(p)


def test_bad_meta_types_refused(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    for i, change in enumerate([{"phase_contacts": None}, {"phase_names": "abc"},
                                {"iterations": "many"}, {"options": [1, 2]}]):
        p = rewrite(src, tmp_path / f"t{i}.npz", change)
        with pytest.raises(SolutionError, match="invalid solution file"):
            Solution.load(p)


def test_nan_refused_at_load(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    x = sol.x.copy()
    x[4, 7] = np.nan
    p = rewrite(src, tmp_path / "nan.npz", x=x)
    with pytest.raises(SolutionError, match=r"x contains nan at index \(4, 7\)") as e:
        Solution.load(p)
    assert STATE_NAMES[7] in str(e.value) and str(p) in str(e.value)


def test_bad_shape_refused_at_load(sol, tmp_path):
    src = sol.save(tmp_path / "g.npz")
    p = rewrite(src, tmp_path / "shape.npz", x=sol.x[:, :15])
    with pytest.raises(SolutionError, match=r"x must have shape \(21, 16\), got \(21, 15\)"):
        Solution.load(p)


# ---------------------------------------------------------------- validation


def test_nan_refused_at_construction(sol):
    x = sol.x.copy()
    x[5, 2] = np.inf
    with pytest.raises(SolutionError, match=r"x contains inf at index \(5, 2\) \(node 5, trunk\)"):
        make_solution(x=x)
    t = sol.t.copy()
    t[3] = np.nan
    with pytest.raises(SolutionError, match="t contains nan at index 3"):
        make_solution(t=t)
    with pytest.raises(SolutionError, match="u_mid"):
        make_solution(extra={"u_mid": np.full((N - 1, NU), np.nan)})


@pytest.mark.parametrize(
    "field,value,msg",
    [
        ("x", np.zeros((N, 15)), r"x must have shape \(21, 16\)"),
        ("x", np.zeros((N - 1, 16)), r"x must have shape \(21, 16\)"),
        ("u", np.zeros((N, 6, 1)), r"u must have shape \(21, 6\)"),
        ("t", np.zeros((N, 1)), "t must be a 1-D array"),
        ("t", np.zeros(1), "t must be a 1-D array"),
        ("x", np.full((N, 16), "a"), "real numeric"),
        ("phase_durations", np.ones(3), r"phase_durations must have shape \(4,\)"),
        ("phase_start_nodes", [0, 3, 10, 20], r"phase_start_nodes must have shape \(5,\)"),
        ("phase_start_nodes", [0.0, 3.0, 10.0, 13.0, 20.0], "integer"),
        ("extra", {"x_mid": np.zeros((N, 16))}, r"x_mid.*shape \(20, 16\)"),
        ("extra", {"bad name": np.zeros(2)}, "identifiers"),
    ],
)
def test_bad_shapes_refused(field, value, msg):
    with pytest.raises(SolutionError, match=msg):
        make_solution(**{field: value})


def test_u_bounds(sol):
    u = sol.u.copy()
    u[7, 4] = 1.01
    with pytest.raises(SolutionError, match=r"u\[7, 4\].*shoulder_flexors.*outside \[0, 1\]"):
        make_solution(u=u)
    u[7, 4] = -0.001
    with pytest.raises(SolutionError, match="outside"):
        make_solution(u=u)
    u[7, 4] = 1 + 1e-7  # within tolerance
    make_solution(u=u)
    x = sol.x.copy()
    x[0, 12] = 1.2
    with pytest.raises(SolutionError, match="act_hamstrings"):
        make_solution(x=x)


def test_time_and_phase_bookkeeping(sol):
    t = sol.t.copy()
    t[5], t[6] = t[6], t[5]
    with pytest.raises(SolutionError, match="strictly increasing"):
        make_solution(t=t)
    with pytest.raises(SolutionError, match="start at 0"):
        make_solution(t=sol.t + 0.1)
    d = sol.phase_durations.copy()
    d[0] += 1e-6
    with pytest.raises(SolutionError, match="sum to"):
        make_solution(phase_durations=d)
    d = sol.phase_durations.copy()
    d[0], d[1] = d[1], d[0]
    with pytest.raises(SolutionError, match="its nodes span"):
        make_solution(phase_durations=d)
    d = sol.phase_durations * (1 + 1e-12)  # within 1e-9 relative
    make_solution(phase_durations=d)
    with pytest.raises(SolutionError, match="from 0 to N-1"):
        make_solution(phase_start_nodes=[0, 3, 10, 13, 19])
    with pytest.raises(SolutionError, match="strictly increasing"):
        make_solution(phase_start_nodes=[0, 3, 3, 13, 20])
    with pytest.raises(SolutionError, match="phase_contacts has 3 entries"):
        make_solution(phase_contacts=CONTACTS4[:3])
    with pytest.raises(SolutionError, match="pair of bools"):
        make_solution(phase_contacts=[(1, 0)] * 4)
    with pytest.raises(SolutionError, match="unique"):
        make_solution(phase_names=["a", "a", "b", "c"])


def test_scalar_fields_checked():
    with pytest.raises(SolutionError, match="objective must be finite"):
        make_solution(objective=float("nan"))
    with pytest.raises(SolutionError, match="iterations must be an int"):
        make_solution(iterations=3.5)
    with pytest.raises(SolutionError, match="success must be a bool"):
        make_solution(success=1)
    with pytest.raises(SolutionError, match="solve_time"):
        make_solution(solve_time=-1.0)
    with pytest.raises(SolutionError, match="not JSON-serializable"):
        make_solution(options={"f": object()})


# ---------------------------------------------------------------- model params


def test_compare_params():
    a = {"m": 1.0, "s": "x", "l": [1.0, 2.0, 3.0], "d": {"k": 2, "n": None},
         "flag": True, "nan": float("nan")}
    assert compare_params(a, json.loads(json.dumps(a))) == []
    assert compare_params(a, dict(a, m=1.0 + 1e-14)) == []  # within rtol
    b = {"m": 1.0 + 1e-9, "s": "y", "l": [1.0, 2.5, 3.0], "d": {"k": 2, "extra": 1},
         "flag": False, "nan": 0.0, "only_b": 0}
    diffs = compare_params(a, b)
    joined = "\n".join(diffs)
    for needle in ["m: 1.0 (a) != 1.000000001 (b)", "s: 'x' (a) != 'y' (b)", "l[1]:",
                   "d.n: only in a", "d.extra: only in b", "only_b: only in b", "flag:",
                   "nan:"]:
        assert needle in joined, needle
    assert len(diffs) == 8
    assert compare_params({"l": [1, 2]}, {"l": [1, 2, 3]}) == ["l: length 2 (a) != 3 (b)"]
    assert compare_params({"v": "1"}, {"v": 1})[0].startswith("v: str")
    assert compare_params({"v": 1}, {"v": 1.0}) == []
    assert compare_params({"v": True}, {"v": 1}) != []
    assert compare_params({"v": [{"w": 1.0}]}, {"v": [{"w": 2.0}]})[0].startswith("v[0].w:")
    # numpy inputs and tuples are compared like lists
    assert compare_params({"v": np.array([1.0, 2.0]), "i": np.int64(3)},
                          {"v": (1.0, 2.0), "i": 3}) == []
    assert compare_params({"v": 1.0}, {"v": 1.1}, rtol=0.1) == []
    assert compare_params({"v": 0.0}, {"v": 1e-15}, atol=1e-12) == []
    assert compare_params({"v": float("inf")}, {"v": float("inf")}) == []
    assert compare_params({"v": float("inf")}, {"v": 1e308}) != []
    assert compare_params(1.0, 2.0) == ["<root>: 1.0 (a) != 2.0 (b)"]


def test_check_model(sol, tmp_path):
    sol.check_model(json.loads(json.dumps(sol.model_params)))
    params = json.loads(json.dumps(sol.model_params))
    params["body"]["trunk"]["mass"] *= 1 + 1e-11  # within rtol 1e-9
    sol.check_model(params)
    params["body"]["trunk"]["mass"] = 41.0
    with pytest.raises(SolutionError, match="different model") as e:
        sol.check_model(params)
    assert "body.trunk.mass: 40.25 (solution) != 41.0 (model)" in str(e.value)
    many = {f"p{i}": i for i in range(25)}
    s = make_solution(model_params=many)
    s.save(tmp_path / "g.npz")
    loaded = Solution.load(tmp_path / "g.npz")
    with pytest.raises(SolutionError) as e:
        loaded.check_model({k: v + 1 for k, v in many.items()})
    msg = str(e.value)
    assert "25 parameter difference" in msg and "... and 15 more" in msg
    assert msg.count("(solution) !=") == 10 and str(tmp_path / "g.npz") in msg


# ---------------------------------------------------------------- interpolation


def test_interpolate_at_nodes(sol):
    tau = sol.node_tau()
    assert tau[0] == 0 and tau[-1] == 4
    assert np.array_equal(tau[NODES4], np.arange(5.0))
    assert (np.diff(tau) > 0).all()
    x, u = sol.interpolate(tau)
    assert x.shape == (N, NX) and u.shape == (N, NU)
    np.testing.assert_allclose(x, sol.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u, sol.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sol.time_at_tau(tau), sol.t, rtol=0, atol=1e-14)


def test_interpolate_endpoints_and_midpoints(sol):
    x0, u0 = sol.interpolate(0.0)
    assert x0.shape == (NX,) and u0.shape == (NU,)
    assert np.array_equal(x0, sol.x[0]) and np.array_equal(u0, sol.u[0])
    x1, u1 = sol.interpolate(4.0)
    assert np.array_equal(x1, sol.x[-1]) and np.array_equal(u1, sol.u[-1])
    assert sol.time_at_tau(4.0) == sol.cycle_time and sol.time_at_tau(0.0) == 0.0
    # phase boundary nodes: the end of phase k is the start of phase k+1
    for k in range(1, 4):
        xk, _ = sol.interpolate(float(k))
        assert np.array_equal(xk, sol.x[NODES4[k]])
        assert sol.time_at_tau(float(k)) == sol.t[NODES4[k]]
    # half way through phase 1 (nodes 3..10, 7 intervals): between nodes 6 and 7
    xm, um = sol.interpolate(1.5)
    np.testing.assert_allclose(xm, 0.5 * (sol.x[6] + sol.x[7]), atol=1e-12)
    np.testing.assert_allclose(um, 0.5 * (sol.u[6] + sol.u[7]), atol=1e-12)
    assert sol.time_at_tau(1.5) == pytest.approx(0.5 * (sol.t[3] + sol.t[10]))
    # arrays of any shape
    x2, u2 = sol.interpolate(np.array([[0.25, 3.75], [1.0, 2.0]]))
    assert x2.shape == (2, 2, NX) and u2.shape == (2, 2, NU)


def test_interpolate_warm_start_onto_other_mesh(sol):
    coarse = make_solution(nodes=[0, 2, 5, 7, 10], n=11)
    tau = coarse.node_tau()
    x, u = sol.interpolate(tau)
    assert x.shape == (11, NX) and u.shape == (11, NU)
    # both ends of the cycle are the solution's own end nodes
    np.testing.assert_array_equal(x[0], sol.x[0])
    np.testing.assert_array_equal(x[-1], sol.x[-1])
    np.testing.assert_array_equal(u[0], sol.u[0])
    np.testing.assert_array_equal(u[-1], sol.u[-1])
    # every node, interior ones included, against an independent per-phase
    # piecewise-linear interpolation in time (np.interp over that phase's nodes)
    times = sol.time_at_tau(tau)
    np.testing.assert_allclose(times, coarse.t, atol=1e-12)
    want_x, want_u = np.empty_like(x), np.empty_like(u)
    for i, ti in enumerate(tau):
        k = min(int(np.floor(ti)), sol.n_phases - 1)
        lo, hi = NODES4[k], NODES4[k + 1]
        tp = sol.t[lo:hi + 1]
        tt = tp[0] + (ti - k) * (tp[-1] - tp[0])
        want_x[i] = [np.interp(tt, tp, sol.x[lo:hi + 1, j]) for j in range(NX)]
        want_u[i] = [np.interp(tt, tp, sol.u[lo:hi + 1, j]) for j in range(NU)]
    # the interior coarse nodes fall between fine nodes (not on them), so the
    # check exercises the weights, not only node look-up
    assert not np.isin(np.round(times[1:-1], 12), np.round(sol.t, 12)).all()
    np.testing.assert_allclose(x, want_x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u, want_u, rtol=0, atol=1e-12)


def test_interpolate_out_of_range(sol):
    for bad in (-0.1, 4.0001, np.nan):
        with pytest.raises(ValueError, match="tau must lie in"):
            sol.interpolate(bad)
        with pytest.raises(ValueError):
            sol.time_at_tau(bad)


# ---------------------------------------------------------------- exports


def test_to_csv(sol, tmp_path):
    p = sol.to_csv(tmp_path / "out" / "gait.csv")
    lines = p.read_text().splitlines()
    assert len(lines) == N + 1
    header = lines[0].split(",")
    assert header == ["time"] + STATE_NAMES + [f"u_{c}" for c in CONTROL_NAMES]
    assert len(header) == 1 + 16 + 6
    data = np.loadtxt(p, delimiter=",", skiprows=1)
    assert data.shape == (N, 23)
    assert np.array_equal(data[:, 0], sol.t)  # %.17g is exact
    assert np.array_equal(data[:, 1:17], sol.x) and np.array_equal(data[:, 17:], sol.u)
    assert listing(p.parent) == ["gait.csv"]


def test_to_sto(sol, tmp_path):
    p = sol.to_sto(tmp_path / "gait.sto")
    lines = p.read_text().splitlines()
    assert lines[:6] == ["gait", "version=1", f"nRows={N}", "nColumns=12",
                         "inDegrees=yes", "endheader"]
    cols = lines[6].split("\t")
    assert cols == ["time", "root_x", "root_z", "trunk", "hip", "shoulder"] + [
        f"{m}_activation" for m in CONTROL_NAMES]
    assert len(lines) == 7 + N
    data = np.loadtxt(p, delimiter="\t", skiprows=7)
    assert data.shape == (N, 12)
    np.testing.assert_allclose(data[:, 0], sol.t)
    np.testing.assert_allclose(data[:, 1:3], sol.x[:, :2])  # metres unchanged
    np.testing.assert_allclose(data[:, 3:6], np.degrees(sol.x[:, 2:5]))  # rad -> deg
    np.testing.assert_allclose(data[:, 6:], sol.act)
    assert sol.to_sto(tmp_path / "b.mot", name="motion").read_text().startswith("motion\n")
    assert listing(tmp_path) == ["b.mot", "gait.sto"]


def test_export_failure_leaves_no_temp(sol, tmp_path, monkeypatch):
    p = sol.to_csv(tmp_path / "g.csv")
    before = p.read_bytes()
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError("io")))
    with pytest.raises(OSError):
        make_two_phase().to_csv(p)
    assert p.read_bytes() == before and listing(tmp_path) == ["g.csv"]


def test_package_versions():
    v = sm.package_versions(("numpy", "surely-not-a-package-xyz"))
    assert v["numpy"] == np.__version__ and v["surely-not-a-package-xyz"] == "not installed"
    assert "python" in v
