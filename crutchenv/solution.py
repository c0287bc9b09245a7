"""The crutchgait solution file: one optimized gait cycle, saved and reloaded.

This module is the contract between the optimizer (``optimize``), which writes
solutions, and everything that replays, renders or analyses them. It uses only
numpy and the standard library so that it can be imported anywhere.

Model layout
------------
The planar model has 5 generalized coordinates, 5 velocities and 6 muscle
activations, stacked into a 16-element state ``x = [qpos, qvel, act]``:

======  ==================  ==============================================
index   name                unit
======  ==================  ==============================================
0       root_x              m   (horizontal position of the root)
1       root_z              m   (vertical position of the root)
2       trunk               rad (trunk pitch)
3       hip                 rad
4       shoulder            rad
5-9     <coordinate>_vel    m/s or rad/s, same order as above
10-15   act_<muscle>        dimensionless activation in [0, 1]
======  ==================  ==============================================

The 6 controls ``u`` are muscle excitations in [0, 1], in the order of
``CONTROL_NAMES``: iliopsoas, glutei, hamstrings, rectus_femoris,
shoulder_flexors, shoulder_extensors.

File format (``FORMAT_KIND = "crutchgait.solution"``, ``FORMAT_VERSION = 1``)
-----------------------------------------------------------------------------
A solution is ONE uncompressed ``.npz`` archive written by ``np.savez`` that
loads with ``np.load(path, allow_pickle=False)``. Its members:

``t``                  (N,) float64, node times in s; t[0] == 0, strictly
                       increasing; t[-1] is the cycle time.
``x``                  (N, 16) float64, states at the nodes (layout above).
``u``                  (N, 6) float64, excitations at the nodes, in [0, 1].
``phase_durations``    (P,) float64, phase durations in s; they sum to t[-1].
``phase_start_nodes``  (P+1,) int64, phase k spans the nodes
                       phase_start_nodes[k] .. phase_start_nodes[k+1]
                       (inclusive; neighbouring phases share their boundary
                       node); the first entry is 0 and the last is N-1.
``extra__<name>``      optional additional arrays, e.g. ``extra__x_mid``
                       (N-1, 16) and ``extra__u_mid`` (N-1, 6): the
                       Hermite-Simpson interval midpoints;
                       ``extra__nlp_w``, ``extra__nlp_lam_x``,
                       ``extra__nlp_lam_g``: the solver's last primal-dual
                       point (scaled decision vector, bound and constraint
                       multipliers), whose layout is
                       ``diagnostics["nlp_layout"]``: a warm start of the
                       same layout begins exactly there.
``meta``               0-d unicode array holding a UTF-8 JSON object with:
                       ``kind`` (= FORMAT_KIND), ``format_version``,
                       ``state_names``, ``control_names``, ``phase_names``,
                       ``phase_contacts`` ([tip_on, foot_on] per phase),
                       ``objective``, ``status`` (IPOPT return status),
                       ``success``, ``iterations``, ``solve_time`` (s),
                       ``options`` (solve options), ``model_params`` (all
                       model parameters as compiled), ``versions``
                       (package/library versions), ``diagnostics`` (solver
                       facts: constraint violation, stages), ``extra_keys`` and
                       ``created_utc``. Non-finite numbers inside
                       ``options``/``model_params`` use Python's JSON tokens
                       ``NaN``/``Infinity``.

Files are written atomically (temporary file in the same directory, fsync,
rename), so a crash never leaves a half-written solution behind. Loading
refuses anything malformed with a :class:`SolutionError` that names the file,
the problem and the fix.

Exports: :meth:`Solution.to_csv` (all states and controls, SI units, angles in
rad) and :meth:`Solution.to_sto` (OpenSim-style motion table, angles in deg).
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata as _metadata
import io
import json
import math
import os
import platform
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import state as _state
from .atomic import write_file
from .body import Body
from .state import ACT, NU, NX, QPOS, QVEL

FORMAT_VERSION = 1
FORMAT_KIND = "crutchgait.solution"

COORD_NAMES = ["root_x", "root_z", "trunk", "hip", "shoulder"]
ANGLE_COORDS = ["trunk", "hip", "shoulder"]
CONTROL_NAMES = [
    "iliopsoas",
    "glutei",
    "hamstrings",
    "rectus_femoris",
    "shoulder_flexors",
    "shoulder_extensors",
]
STATE_NAMES = (
    COORD_NAMES
    + [f"{c}_vel" for c in COORD_NAMES]
    + [f"act_{m}" for m in CONTROL_NAMES]
)
U_TOL = 1e-6  # tolerance on the [0, 1] bounds of the excitations
# Activations of a discrete solution may leave [0, 1] slightly: the trapezoidal
# rule lets a fast deactivation undershoot 0 where an interval is longer than
# 2 Tdeact (a few 1e-4 at coarse meshes).  Larger excursions mean a broken file.
ACT_TOL = 1e-2
TIME_RTOL = 1e-9  # relative tolerance of the phase-duration bookkeeping

_REGEN = "re-run `crutchgait optimize ...` to regenerate it"
_WANT = "pass a .npz file written by `crutchgait optimize`"
_ARRAY_KEYS = ("t", "x", "u", "phase_durations", "phase_start_nodes")
_EXTRA_PREFIX = "extra__"
_EXTRA_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_META_KEYS = (
    "kind", "format_version", "state_names", "control_names", "phase_names",
    "phase_contacts", "objective", "status", "success", "iterations",
    "solve_time", "options", "model_params", "versions", "diagnostics", "extra_keys",
)
_META_FIELDS = _META_KEYS[4:-1]  # the Solution fields stored in the metadata
# shapes of well-known extras, as functions of N
_KNOWN_EXTRAS = {"x_mid": lambda n: (n - 1, NX), "u_mid": lambda n: (n - 1, NU)}


class SolutionError(ValueError):
    """A solution (in memory or on disk) is malformed, foreign or incompatible."""


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------


def _json_default(obj: Any) -> Any:
    """Make numpy scalars/arrays JSON-serializable."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON-serializable")


def _json_dumps(obj: Any) -> str:
    return json.dumps(obj, default=_json_default, sort_keys=True)


def _json_normalize(name: str, obj: Any) -> dict:
    """Return a JSON round-tripped copy of the dict ``obj`` (tuples -> lists)."""
    if not isinstance(obj, dict):
        raise SolutionError(f"{name} must be a dict, got {type(obj).__name__}")
    try:
        return json.loads(_json_dumps(obj))
    except (TypeError, ValueError) as e:
        raise SolutionError(f"{name} is not JSON-serializable: {e}") from None


def _float_array(name: str, value: Any) -> np.ndarray:
    """Copy ``value`` to a float64 array; refuse non-numeric data."""
    arr = np.array(value)
    if arr.dtype.kind not in "fiu":
        raise SolutionError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _int_array(name: str, value: Any) -> np.ndarray:
    """Copy ``value`` to an int64 array; refuse non-integer data."""
    arr = np.array(value)
    if arr.dtype.kind not in "iu":
        raise SolutionError(f"{name} must be an integer array, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _check_array(name: str, arr: Any, shape: tuple, dtype=np.float64) -> None:
    """Check type, dtype, shape and (for floats) finiteness of an array."""
    if not isinstance(arr, np.ndarray):
        raise SolutionError(f"{name} must be a numpy array, got {type(arr).__name__}")
    if dtype is not None and arr.dtype != dtype:
        raise SolutionError(f"{name} must have dtype {np.dtype(dtype)}, got {arr.dtype}")
    if arr.shape != shape:
        raise SolutionError(f"{name} must have shape {shape}, got {arr.shape}")
    _check_finite(name, arr)


def _check_finite(name: str, arr: np.ndarray) -> None:
    """Raise naming the first NaN/inf entry of a float array."""
    if arr.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        val = arr[idx]
        where = idx[0] if len(idx) == 1 else idx
        raise SolutionError(f"{name} contains {val} at index {where}{_describe(name, idx)}")


def _describe(name: str, idx: tuple) -> str:
    """Human-readable location of an entry of x/u (node and column name)."""
    cols = {"x": STATE_NAMES, "u": CONTROL_NAMES}.get(name)
    if cols is None or len(idx) != 2:
        return ""
    return f" (node {idx[0]}, {cols[idx[1]]})"


def _check_unit_interval(name: str, arr: np.ndarray, cols: Sequence[str],
                         tol: float = U_TOL) -> None:
    """Check that all entries lie in [0, 1] up to `tol`."""
    bad = (arr < -tol) | (arr > 1 + tol)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise SolutionError(
            f"{name}[{i}, {j}] = {arr[i, j]!r} ({cols[j]}, node {i}) is outside [0, 1]"
        )


def package_versions(
    names: Sequence[str] = ("crutchgait", "numpy", "mujoco", "casadi", "gymnasium"),
) -> dict[str, str]:
    """Installed versions of ``names`` (without importing them) plus Python.

    Packages that are not installed are reported as "not installed". Library
    versions that only the optimizer knows (e.g. IPOPT) should be added to the
    returned dict by the caller.
    """
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = _metadata.version(name)
        except _metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


# --------------------------------------------------------------------------
# parameter comparison
# --------------------------------------------------------------------------


def _plain(obj: Any) -> Any:
    """Convert numpy scalars/arrays and tuples to plain Python for comparison."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    return obj


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers_close(a: float, b: float, rtol: float, atol: float) -> bool:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return True
    if math.isinf(a) or math.isinf(b) or math.isnan(a) or math.isnan(b):
        return False
    return abs(a - b) <= atol + rtol * max(abs(a), abs(b))


def compare_params(
    a: dict,
    b: dict,
    rtol: float = 1e-12,
    atol: float = 0.0,
    names: tuple[str, str] = ("a", "b"),
    _path: str = "",
) -> list[str]:
    """List human-readable differences between two nested parameter dicts.

    Dicts are compared key by key (missing keys on either side are reported),
    lists/tuples/arrays element-wise, numbers with
    ``|a-b| <= atol + rtol*max(|a|,|b|)`` (NaN equals NaN), booleans, strings
    and everything else exactly. ``names`` label the two sides in the
    messages. Returns an empty list when the dicts agree.
    """
    a, b = _plain(a), _plain(b)
    where = _path or "<root>"
    na, nb = names
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            sub = f"{_path}.{k}" if _path else str(k)
            if k not in b:
                out.append(f"{sub}: only in {na}")
            elif k not in a:
                out.append(f"{sub}: only in {nb}")
            else:
                out += compare_params(a[k], b[k], rtol, atol, names, sub)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} ({na}) != {len(b)} ({nb})"]
        out = []
        for i, (va, vb) in enumerate(zip(a, b)):
            out += compare_params(va, vb, rtol, atol, names, f"{_path}[{i}]")
        return out
    if _is_number(a) and _is_number(b):
        if _numbers_close(float(a), float(b), rtol, atol):
            return []
        return [f"{where}: {a!r} ({na}) != {b!r} ({nb})"]
    if type(a) is not type(b):
        return [f"{where}: {type(a).__name__} {a!r} ({na}) != {type(b).__name__} {b!r} ({nb})"]
    if a != b:
        return [f"{where}: {a!r} ({na}) != {b!r} ({nb})"]
    return []


# --------------------------------------------------------------------------
# the Solution
# --------------------------------------------------------------------------


@dataclass(eq=False, repr=False)
class Solution:
    """One optimized gait cycle on a node mesh (see the module docstring).

    Arrays are copied and converted to float64 (int64 for
    ``phase_start_nodes``) on construction; ``options`` and ``model_params``
    are normalized by a JSON round trip (tuples become lists). Construction
    validates everything and raises :class:`SolutionError` on any problem.
    """

    t: np.ndarray  # (N,) node times, s
    x: np.ndarray  # (N, 16) states
    u: np.ndarray  # (N, 6) excitations in [0, 1]
    phase_names: list[str]
    phase_contacts: list[tuple[bool, bool]]  # (tip_on, foot_on) per phase
    phase_durations: np.ndarray  # (P,) s
    phase_start_nodes: np.ndarray  # (P+1,) node indices
    objective: float
    status: str
    success: bool
    iterations: int
    solve_time: float  # s
    options: dict = field(default_factory=dict)
    model_params: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)  # solver facts: violation, stages...
    source: str | None = field(default=None, repr=False)  # file it was loaded from

    # ---- construction and validation ---------------------------------

    def __post_init__(self) -> None:
        self._coerce()
        self.validate()

    def _coerce(self) -> None:
        """Convert inputs to the canonical types (copies)."""
        self.t = _float_array("t", self.t)
        self.x = _float_array("x", self.x)
        self.u = _float_array("u", self.u)
        self.phase_durations = _float_array("phase_durations", self.phase_durations)
        self.phase_start_nodes = _int_array("phase_start_nodes", self.phase_start_nodes)
        self.phase_names = [_phase_name(n) for n in _as_list("phase_names", self.phase_names)]
        self.phase_contacts = [_contact(c) for c in _as_list("phase_contacts", self.phase_contacts)]
        self.objective = _scalar("objective", self.objective, float)
        self.iterations = _scalar("iterations", self.iterations, int)
        self.solve_time = _scalar("solve_time", self.solve_time, float)
        if isinstance(self.success, np.bool_):
            self.success = bool(self.success)
        self.options = _json_normalize("options", self.options)
        self.model_params = _json_normalize("model_params", self.model_params)
        self.diagnostics = _json_normalize("diagnostics", self.diagnostics)
        if not isinstance(self.versions, dict):
            raise SolutionError("versions must be a dict of strings")
        self.versions = {str(k): str(v) for k, v in self.versions.items()}
        if not isinstance(self.extra, dict):
            raise SolutionError("extra must be a dict of arrays")
        self.extra = {k: np.array(v) for k, v in self.extra.items()}

    def validate(self) -> None:
        """Check shapes, dtypes, finiteness, bounds and phase bookkeeping.

        Raises :class:`SolutionError` describing the first problem found.
        """
        n = self.t.shape[0] if isinstance(self.t, np.ndarray) and self.t.ndim == 1 else -1
        if n < 2:
            shape = getattr(self.t, "shape", None)
            raise SolutionError(f"t must be a 1-D array of at least 2 node times, got shape {shape}")
        _check_array("t", self.t, (n,))
        _check_array("x", self.x, (n, NX))
        _check_array("u", self.u, (n, NU))
        self._validate_time()
        self._validate_phases()
        _check_unit_interval("u", self.u, CONTROL_NAMES)
        _check_unit_interval("x[:, act]", self.x[:, ACT], STATE_NAMES[ACT], ACT_TOL)
        self._validate_scalars()
        self._validate_extra()

    def _validate_time(self) -> None:
        t = self.t
        if abs(t[0]) > 1e-12:
            raise SolutionError(f"t must start at 0, got t[0] = {t[0]!r}")
        steps = np.diff(t)
        if (steps <= 0).any():
            i = int(np.argmax(steps <= 0))
            raise SolutionError(
                f"t must be strictly increasing, but t[{i + 1}] = {t[i + 1]!r} <= t[{i}] = {t[i]!r}"
            )

    def _validate_phases(self) -> None:
        p = len(self.phase_names)
        if p < 1:
            raise SolutionError("a solution needs at least one phase")
        if len(set(self.phase_names)) != p:
            raise SolutionError(f"phase_names must be unique, got {self.phase_names}")
        if len(self.phase_contacts) != p:
            raise SolutionError(
                f"phase_contacts has {len(self.phase_contacts)} entries for {p} phases"
            )
        _check_array("phase_durations", self.phase_durations, (p,))
        _check_array("phase_start_nodes", self.phase_start_nodes, (p + 1,), np.int64)
        self._validate_phase_nodes()
        self._validate_durations()

    def _validate_phase_nodes(self) -> None:
        nodes, n = self.phase_start_nodes, self.n_nodes
        if nodes[0] != 0 or nodes[-1] != n - 1:
            raise SolutionError(
                f"phase_start_nodes must run from 0 to N-1 = {n - 1}, got {nodes.tolist()}"
            )
        if (np.diff(nodes) <= 0).any():
            raise SolutionError(
                f"phase_start_nodes must be strictly increasing, got {nodes.tolist()}"
            )

    def _validate_durations(self) -> None:
        d, T = self.phase_durations, self.cycle_time
        tol = TIME_RTOL * T
        if (d <= 0).any():
            raise SolutionError(f"phase_durations must be positive, got {d.tolist()}")
        if abs(d.sum() - T) > tol:
            raise SolutionError(
                f"phase_durations sum to {d.sum()!r} s but the cycle time t[-1] is {T!r} s"
            )
        node_d = np.diff(self.t[self.phase_start_nodes])
        for k, (dk, nk) in enumerate(zip(d, node_d)):
            if abs(dk - nk) > tol:
                raise SolutionError(
                    f"phase {k} ({self.phase_names[k]}) lasts {dk!r} s but its nodes "
                    f"span {nk!r} s"
                )

    def _validate_scalars(self) -> None:
        if not math.isfinite(self.objective):
            raise SolutionError(f"objective must be finite, got {self.objective!r}")
        if not isinstance(self.status, str):
            raise SolutionError(f"status must be a string, got {type(self.status).__name__}")
        if not isinstance(self.success, bool):
            raise SolutionError(f"success must be a bool, got {type(self.success).__name__}")
        if self.iterations < 0:
            raise SolutionError(f"iterations must be >= 0, got {self.iterations}")
        if not (math.isfinite(self.solve_time) and self.solve_time >= 0):
            raise SolutionError(f"solve_time must be finite and >= 0, got {self.solve_time!r}")
        for name in ("options", "model_params", "versions"):
            if not isinstance(getattr(self, name), dict):
                raise SolutionError(f"{name} must be a dict")

    def _validate_extra(self) -> None:
        for key, arr in self.extra.items():
            name = f"extra[{key!r}]"
            if not isinstance(key, str) or not _EXTRA_NAME.match(key):
                raise SolutionError(f"{name}: extra names must be identifiers")
            if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "biufc":
                raise SolutionError(f"{name} must be a numeric numpy array")
            shape = _KNOWN_EXTRAS[key](self.n_nodes) if key in _KNOWN_EXTRAS else arr.shape
            _check_array(name, arr, shape, dtype=None)
        if "u_mid" in self.extra:
            _check_unit_interval("extra['u_mid']", self.extra["u_mid"], CONTROL_NAMES)

    # ---- derived quantities -------------------------------------------

    @property
    def n_nodes(self) -> int:
        """Number of mesh nodes N."""
        return int(self.t.shape[0])

    @property
    def n_phases(self) -> int:
        """Number of phases P."""
        return len(self.phase_names)

    @property
    def qpos(self) -> np.ndarray:
        """(N, 5) view of x: root_x, root_z (m), trunk, hip, shoulder (rad)."""
        return self.x[:, QPOS]

    @property
    def qvel(self) -> np.ndarray:
        """(N, 5) view of x: generalized velocities (m/s, rad/s)."""
        return self.x[:, QVEL]

    @property
    def act(self) -> np.ndarray:
        """(N, 6) view of x: muscle activations (dimensionless)."""
        return self.x[:, ACT]

    @property
    def cycle_time(self) -> float:
        """Duration of the gait cycle in s (t[-1])."""
        return float(self.t[-1])

    @property
    def stride_length(self) -> float:
        """Forward root displacement over the cycle in m."""
        return float(self.x[-1, 0] - self.x[0, 0])

    @property
    def speed(self) -> float:
        """Average forward speed in m/s."""
        return self.stride_length / self.cycle_time

    @property
    def crutch_stance_fraction(self) -> float:
        """Fraction of the cycle during which the crutch tips are on the ground."""
        on = [d for d, (tip, _) in zip(self.phase_durations, self.phase_contacts) if tip]
        return float(sum(on)) / self.cycle_time

    def phase_nodes(self, k: int) -> slice:
        """Slice of the node indices of phase ``k`` (boundary nodes included)."""
        return slice(int(self.phase_start_nodes[k]), int(self.phase_start_nodes[k + 1]) + 1)

    def phase_of_time(self, time):
        """Index of the phase containing ``time`` (s), periodic in the cycle.

        A time exactly on a phase boundary belongs to the later phase. Accepts
        a scalar (returns int) or an array (returns an int array).
        """
        tt = np.asarray(time, dtype=float)
        if not np.isfinite(tt).all():
            raise ValueError("phase_of_time needs finite times")
        tt = np.mod(tt, self.cycle_time)
        bounds = self.t[self.phase_start_nodes[1:-1]]
        k = np.searchsorted(bounds, tt, side="right")
        return int(k) if k.ndim == 0 else k.astype(int)

    def summary(self) -> dict[str, Any]:
        """Scalar features of the solution (SI units; durations in s)."""
        out: dict[str, Any] = {
            "status": self.status,
            "success": self.success,
            "objective": self.objective,
            "cycle_time": self.cycle_time,
            "stride_length": self.stride_length,
            "speed": self.speed,
            "crutch_stance_fraction": self.crutch_stance_fraction,
        }
        for name, d in zip(self.phase_names, self.phase_durations):
            out[f"duration_{name}"] = float(d)
        out.update(
            solve_time=self.solve_time, iterations=self.iterations, n_nodes=self.n_nodes
        )
        return out

    # ---- interpolation on phase-normalized time -----------------------

    def _split_tau(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """Split tau in [0, P] into phase index k and fraction in [0, 1]."""
        tau = np.asarray(tau, dtype=float)
        p = self.n_phases
        if not np.isfinite(tau).all() or (tau < 0).any() or (tau > p).any():
            raise ValueError(f"tau must lie in [0, {p}] (phase index + fraction)")
        k = np.minimum(np.floor(tau), p - 1).astype(int)
        return k, tau - k

    def time_at_tau(self, tau):
        """Time in s at phase-normalized time ``tau`` (see :meth:`interpolate`)."""
        k, frac = self._split_tau(tau)
        t0 = self.t[self.phase_start_nodes[k]]
        t1 = self.t[self.phase_start_nodes[k + 1]]
        out = np.where(frac == 1.0, t1, t0 + frac * (t1 - t0))
        return float(out) if out.ndim == 0 else out

    def node_tau(self) -> np.ndarray:
        """(N,) phase-normalized time of every node (boundary nodes: integers)."""
        tau = np.empty(self.n_nodes)
        for k in range(self.n_phases):
            sl = self.phase_nodes(k)
            tp = self.t[sl]
            tau[sl] = k + (tp - tp[0]) / (tp[-1] - tp[0])
        return tau

    def interpolate(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """States and controls at phase-normalized times ``tau``.

        ``tau`` holds values in [0, P]: the integer part k is the phase index
        and the fractional part the elapsed fraction of phase k's duration
        (tau = P is the end of the cycle). x and u are interpolated linearly
        in time between the nodes of that phase. Returns ``(x, u)`` with
        shapes ``tau.shape + (16,)`` and ``tau.shape + (6,)``. Used to warm
        start a solve on a different mesh.
        """
        shape = np.shape(tau)
        k, frac = self._split_tau(np.ravel(tau))
        j, w = np.empty(k.shape, int), np.empty(k.shape)
        for phase in np.unique(k):
            sel = k == phase
            j[sel], w[sel] = self._locate(int(phase), frac[sel])
        w = w[:, None]
        x = (1 - w) * self.x[j] + w * self.x[j + 1]
        u = (1 - w) * self.u[j] + w * self.u[j + 1]
        return x.reshape(shape + (NX,)), u.reshape(shape + (NU,))

    def _locate(self, k: int, frac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left node index and weight for fractions ``frac`` of phase ``k``."""
        n0, n1 = int(self.phase_start_nodes[k]), int(self.phase_start_nodes[k + 1])
        tp = self.t[n0:n1 + 1]
        j, w = _state.locate((tp - tp[0]) / (tp[-1] - tp[0]), frac)  # 0 ... 1 at the ends
        return n0 + j, w

    def state_at(self, time) -> np.ndarray:
        """The gait's state (16,) at ``time`` (s), or states (M, 16) at an array of
        times: linear in time between the nodes, periodic with the cycle, root_x
        advanced by one stride per cycle (so a time of 2.5 cycles lies half a
        cycle into the third stride).  Negative times run the gait backwards."""
        n, tc = _state.cycles(time, self.cycle_time)
        x = _state.interp(self.t, self.x, tc)
        x[:, 0] += n * self.stride_length
        return x[0] if np.ndim(time) == 0 else x

    def control_at(self, time) -> np.ndarray:
        """The excitations (6,) at ``time`` (s) (or (M, 6)), linear between the
        nodes and periodic with the cycle, as :meth:`state_at`."""
        _, tc = _state.cycles(time, self.cycle_time)
        u = _state.interp(self.t, self.u, tc)
        return u[0] if np.ndim(time) == 0 else u

    # ---- model compatibility -------------------------------------------

    @property
    def body(self):
        """The :class:`crutchenv.Body` the gait was solved for (recorded in
        ``options``): ``load_model(solution.body)`` is its model."""
        return Body.from_recorded(self.options)

    def check_model(self, params: dict, rtol: float = 1e-9, max_listed: int = 10) -> None:
        """Raise :class:`SolutionError` if ``params`` differ from ``model_params``.

        ``params`` are the parameters of the model the solution is about to be
        replayed on; up to ``max_listed`` differences are listed.
        """
        diffs = compare_params(self.model_params, params, rtol, names=("solution", "model"))
        if not diffs:
            return
        where = f"{self.source}: " if self.source else ""
        listed = "\n  ".join(diffs[:max_listed])
        more = f"\n  ... and {len(diffs) - max_listed} more" if len(diffs) > max_listed else ""
        raise SolutionError(
            f"{where}solution was solved with a different model than the current one "
            f"({len(diffs)} parameter difference(s)):\n  {listed}{more}\n"
            f"Replay it with the model it was solved with, or {_REGEN} with the current model."
        )

    def __repr__(self) -> str:
        return (
            f"Solution(n_nodes={self.n_nodes}, phases={self.phase_names}, "
            f"cycle_time={self.cycle_time:.4g} s, speed={self.speed:.4g} m/s, "
            f"status={self.status!r}, objective={self.objective:.6g})"
        )

    # ---- equality -------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        """Bitwise-equal arrays and equal metadata (``source`` is ignored)."""
        if not isinstance(other, Solution):
            return NotImplemented
        arrays = [(getattr(self, k), getattr(other, k)) for k in _ARRAY_KEYS]
        if set(self.extra) != set(other.extra):
            return False
        arrays += [(self.extra[k], other.extra[k]) for k in self.extra]
        if not all(_bitwise_equal(a, b) for a, b in arrays):
            return False
        return self._meta_fields() == other._meta_fields()

    # ---- saving and loading -------------------------------------------

    def _meta_fields(self) -> dict[str, Any]:
        return {
            "phase_names": list(self.phase_names),
            "phase_contacts": [list(c) for c in self.phase_contacts],
            "objective": self.objective,
            "status": self.status,
            "success": self.success,
            "iterations": self.iterations,
            "solve_time": self.solve_time,
            "options": self.options,
            "model_params": self.model_params,
            "versions": self.versions,
            "diagnostics": self.diagnostics,
        }

    def _meta(self) -> dict[str, Any]:
        meta = {"kind": FORMAT_KIND, "format_version": FORMAT_VERSION,
                "state_names": STATE_NAMES, "control_names": CONTROL_NAMES}
        meta.update(self._meta_fields())
        meta["extra_keys"] = sorted(self.extra)
        meta["created_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        return meta

    def save(self, path: str | os.PathLike) -> Path:
        """Validate and write the solution atomically to ``path`` (must end in .npz).

        Parent directories are created. Returns the path written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            raise SolutionError(f"{path}: a solution file name must end in '.npz'")
        self.validate()
        arrays = {k: getattr(self, k) for k in _ARRAY_KEYS}
        arrays.update({_EXTRA_PREFIX + k: v for k, v in self.extra.items()})
        arrays["meta"] = np.array(_json_dumps(self._meta()))
        write_file(path, lambda f: np.savez(f, **arrays))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Solution":
        """Read and validate a solution file written by :meth:`save`.

        Raises :class:`SolutionError` for a missing, corrupt, truncated,
        foreign, incompatible or invalid file.
        """
        path = Path(path)
        arrays = _read_npz(path)
        meta = _read_meta(path, arrays)
        try:
            return cls._from_parts(arrays, meta, path)
        except (TypeError, ValueError) as e:  # SolutionError is a ValueError
            raise SolutionError(f"{path}: invalid solution file: {e}; {_REGEN}") from None

    @classmethod
    def _from_parts(cls, arrays: dict, meta: dict, path: Path) -> "Solution":
        missing = [k for k in _META_KEYS if k not in meta]
        if missing:
            raise SolutionError(f"metadata lacks {missing}")
        if meta["state_names"] != STATE_NAMES or meta["control_names"] != CONTROL_NAMES:
            raise SolutionError(
                f"it was written for a model with states {meta['state_names']} and "
                f"controls {meta['control_names']}, not this crutchgait's model"
            )
        extra_keys = list(meta["extra_keys"])
        wanted = list(_ARRAY_KEYS) + [_EXTRA_PREFIX + k for k in extra_keys]
        missing = [k for k in wanted if k not in arrays]
        if missing:
            raise SolutionError(f"arrays {missing} are missing")
        unexpected = sorted(set(arrays) - set(wanted) - {"meta"})
        if unexpected:
            raise SolutionError(f"unexpected arrays {unexpected}")
        fields = {k: meta[k] for k in _META_FIELDS}
        return cls(
            **{k: arrays[k] for k in _ARRAY_KEYS},
            **fields,
            extra={k: arrays[_EXTRA_PREFIX + k] for k in extra_keys},
            source=str(path),
        )

    # ---- exports --------------------------------------------------------

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write all nodes as CSV: time (s), STATE_NAMES (SI, angles in rad), u_*.

        One header row plus N data rows; written atomically. Returns the path.
        """
        header = ",".join(["time"] + STATE_NAMES + [f"u_{c}" for c in CONTROL_NAMES])
        table = np.column_stack([self.t, self.x, self.u])
        return _write_table(Path(path), [header], table, ",")

    def to_sto(self, path: str | os.PathLike, name: str | None = None) -> Path:
        """Write an OpenSim-style motion table (.sto/.mot), angles in degrees.

        Columns: time (s), root_x, root_z (m), trunk, hip, shoulder (deg),
        then ``<muscle>_activation`` (dimensionless). ``name`` (first header
        line) defaults to the file stem. Written atomically. Returns the path.
        """
        path = Path(path)
        q = self.qpos.copy()
        for c in ANGLE_COORDS:
            q[:, COORD_NAMES.index(c)] = np.degrees(q[:, COORD_NAMES.index(c)])
        table = np.column_stack([self.t, q, self.act])
        cols = ["time"] + COORD_NAMES + [f"{m}_activation" for m in CONTROL_NAMES]
        head = [name or path.stem, "version=1", f"nRows={table.shape[0]}",
                f"nColumns={table.shape[1]}", "inDegrees=yes", "endheader", "\t".join(cols)]
        return _write_table(path, head, table, "\t")


# --------------------------------------------------------------------------
# module-private helpers used by Solution
# --------------------------------------------------------------------------


def _as_list(name: str, value: Any) -> list:
    if not isinstance(value, (list, tuple)):
        raise SolutionError(f"{name} must be a list, got {type(value).__name__}")
    return list(value)


def _phase_name(n: Any) -> str:
    if not isinstance(n, str) or not n:
        raise SolutionError(f"phase names must be non-empty strings, got {n!r}")
    return n


def _contact(c: Any) -> tuple[bool, bool]:
    """Normalize one (tip_on, foot_on) pair."""
    if (
        not isinstance(c, (tuple, list))
        or len(c) != 2
        or not all(isinstance(v, (bool, np.bool_)) for v in c)
    ):
        raise SolutionError(f"each phase contact must be a (tip_on, foot_on) pair of bools, got {c!r}")
    return (bool(c[0]), bool(c[1]))


def _scalar(name: str, value: Any, kind: type) -> Any:
    """Convert a numeric scalar (Python or numpy) to ``kind`` (int or float)."""
    ok = (int, np.integer) if kind is int else (int, float, np.integer, np.floating)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, ok):
        raise SolutionError(f"{name} must be a{'n int' if kind is int else ' float'}, got {value!r}")
    return kind(value)


def _bitwise_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _write_table(path: Path, header: list[str], table: np.ndarray, sep: str) -> Path:
    """Atomically write header lines and a numeric table (full precision)."""
    buf = io.StringIO()
    buf.write("\n".join(header) + "\n")
    np.savetxt(buf, table, fmt="%.17g", delimiter=sep)
    data = buf.getvalue().encode("utf-8")
    write_file(path, lambda f: f.write(data))
    return path


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an npz file; SolutionError if missing/unreadable/corrupt."""
    if not path.exists():
        raise SolutionError(f"{path}: no such solution file; {_REGEN}")
    if not path.is_file():
        raise SolutionError(f"{path}: is not a regular file; {_WANT}")
    corrupt = f"{path}: not a readable .npz archive (truncated or corrupt?)"
    try:
        with open(path, "rb") as f:
            head = f.read(6)
            if head.startswith(b"\x93NUMPY"):
                raise SolutionError(
                    f"{path}: not a crutchgait solution file (a single .npy array); {_WANT}"
                )
            if not head.startswith(b"PK\x03\x04"):
                raise SolutionError(f"{corrupt}: it does not start with a zip signature; {_REGEN}")
            f.seek(0)
            with np.load(f, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
    except SolutionError:
        raise
    except PermissionError as e:
        raise SolutionError(f"{path}: cannot be read: {e}") from None
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, zlib.error, KeyError) as e:
        raise SolutionError(f"{corrupt}: {e}; {_REGEN}") from None
    odd = sorted(k for k, v in arrays.items() if not isinstance(v, np.ndarray))
    if odd:  # np.load hands back raw bytes for zip members that are not .npy
        raise SolutionError(f"{path}: not a crutchgait solution file (non-array members {odd}); {_WANT}")
    return arrays


def _read_meta(path: Path, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """Parse and check the JSON metadata: kind and format version."""
    foreign = f"{path}: not a crutchgait solution file"
    meta_arr = arrays.get("meta")
    if meta_arr is None or meta_arr.dtype.kind != "U" or meta_arr.size != 1:
        raise SolutionError(f"{foreign} (no 'meta' entry); {_WANT}")
    try:
        meta = json.loads(meta_arr.reshape(()).item())
    except ValueError as e:
        raise SolutionError(f"{path}: corrupt metadata ({e}); {_REGEN}") from None
    if not isinstance(meta, dict) or meta.get("kind") != FORMAT_KIND:
        kind = meta.get("kind") if isinstance(meta, dict) else None
        raise SolutionError(f"{foreign} (kind {kind!r}, expected {FORMAT_KIND!r}); {_WANT}")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        newer = isinstance(version, int) and version > FORMAT_VERSION
        fix = "upgrade crutchgait or " + _REGEN if newer else _REGEN
        raise SolutionError(
            f"{path}: has solution format version {version!r}, but this crutchgait "
            f"reads format version {FORMAT_VERSION}; {fix}"
        )
    return meta
