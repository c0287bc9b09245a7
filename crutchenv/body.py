"""Who walks, and on what: the one value that names a crutch-gait model.

A :class:`Body` holds everything :func:`crutchenv.load_model` needs besides
the MJCF file: the SCI level or the hip strengths, body mass and height, the
crutch length, the ground and the contact model.  The whole package spells
these quantities one way, with these names:

==================  ===========================  ======================================
field               default                      meaning
==================  ===========================  ======================================
``sci``             ``"low"``                    ``"low"`` (below L3: all hip muscles) or
                                                 ``"high"`` (above L1: none)
``hip_strength``    ``None``                     active hip force fraction 0..1 (low SCI):
                                                 one number, or four in ``MUSCLES`` order
``mass``            75.0                         body mass, kg
``height``          1.80                         body height, m (never an image size)
``crutch_length``   ``None``                     shoulder-to-tip length, m
                                                 (None: 1.42 m x height / 1.8)
``ground``          ``None``                     flat at 0 m; a height (m); or
                                                 ``(x_breakpoints, heights)`` (m)
``contact``         ``"plugin"``                 ``"plugin"``, ``"native"`` or ``"none"``
==================  ===========================  ======================================

docs/model.md sec. 2.3 says how mass and height scale the segments.  Where the
body is recorded (a solution's ``options``, a sweep's index), the first five
fields are stored flat under these names (:meth:`Body.recorded`); the
optimizer solves on flat ground with the contact plugin, so a solution's
ground and contact are those.

    body = Body(sci="low", hip_strength=0.5, mass=80)
    model = load_model(body)
    native = load_model(body, contact="native")  # the same body, another contact
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

MUSCLES = ("iliopsoas", "glutei", "hamstrings", "rectus_femoris")   # the MJCF's hip muscles
REFERENCE_MASS = 75.0     # kg, the body of the MJCF (Winter's tables)
REFERENCE_HEIGHT = 1.80   # m
SCI_LEVELS = ("low", "high")
CONTACT_MODES = ("plugin", "native", "none")


def _as_floats(name: str, value) -> np.ndarray:
    """``value`` as a flat float array; ValueError naming ``name`` if not numeric."""
    try:
        return np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (or numbers) in [0, 1], got "
                         f"{value!r}") from None


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def hip_strengths(sci: str = "low", hip_strength=None) -> dict[str, float]:
    """Active-force fraction (0..1) of each hip muscle for an SCI level.

    ``sci="low"`` (injury below L3): all hip muscles, strength 1 unless
    ``hip_strength`` says otherwise (one fraction for the group, a sequence of
    four in MUSCLES order, or a ``{muscle: fraction}`` mapping; unnamed muscles
    keep 1).  ``sci="high"`` (above L1): no hip muscle control, all 0.
    """
    if sci not in SCI_LEVELS:
        raise ValueError(f"sci must be one of {SCI_LEVELS}, got {sci!r}")
    if sci == "high":
        if hip_strength is not None and np.any(_as_floats(
                "hip_strength", list(hip_strength.values())
                if isinstance(hip_strength, Mapping) else hip_strength) != 0):
            raise ValueError("hip_strength: sci='high' means no hip muscle control; "
                             "use sci='low' with hip_strength for partial impairment")
        return {m: 0.0 for m in MUSCLES}
    if hip_strength is None:
        values = {m: 1.0 for m in MUSCLES}
    elif isinstance(hip_strength, Mapping):
        unknown = set(hip_strength) - set(MUSCLES)
        if unknown:
            raise ValueError(f"hip_strength: unknown muscles {sorted(unknown)}; "
                             f"known: {MUSCLES}")
        values = {m: float(_as_floats(f"hip_strength[{m!r}]", hip_strength.get(m, 1.0))[0])
                  for m in MUSCLES}
    elif (isinstance(hip_strength, Sequence) and not isinstance(hip_strength, (str, bytes))
          or isinstance(hip_strength, np.ndarray)):
        arr = _as_floats("hip_strength", hip_strength)
        if arr.size != len(MUSCLES):
            raise ValueError(f"hip_strength: give one fraction or {len(MUSCLES)} "
                             f"(one per muscle {MUSCLES}), got {arr.size}")
        values = dict(zip(MUSCLES, arr.tolist()))
    else:
        try:
            s = float(hip_strength)
        except (TypeError, ValueError):
            raise ValueError(f"hip_strength must be a number in [0, 1], got "
                             f"{hip_strength!r}") from None
        values = {m: s for m in MUSCLES}
    for m, s in values.items():
        if not (math.isfinite(s) and 0.0 <= s <= 1.0):
            raise ValueError(f"hip_strength for {m} must be in [0, 1], got {s}")
    return values


def _ground_config(ground) -> tuple[str, str]:
    """(ground_x, ground_z) config strings for a flat height or a profile."""
    if ground is None:
        return "", "0"
    if np.isscalar(ground):
        try:
            z = float(ground)
        except (TypeError, ValueError):
            raise ValueError(f"ground must be a height (m) or a pair (x_breakpoints, "
                             f"heights), got {ground!r}") from None
        if not math.isfinite(z):
            raise ValueError(f"ground must be finite, got {ground!r}")
        return "", repr(z)
    try:
        xs, zs = (np.asarray(a, dtype=float).ravel() for a in ground)
    except (TypeError, ValueError):
        raise ValueError("ground must be a height (m) or a pair (x_breakpoints, "
                         "heights)") from None
    if xs.size != zs.size or xs.size < 2 or xs.size > 64:
        raise ValueError("ground: give 2 to 64 breakpoints and as many heights")
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(zs))):
        raise ValueError("ground: breakpoints and heights must be finite")
    if np.any(np.diff(xs) <= 0):
        raise ValueError("ground: x breakpoints must increase strictly")
    return " ".join(map(repr, xs.tolist())), " ".join(map(repr, zs.tolist()))


RECORDED_FIELDS = ("sci", "hip_strength", "mass", "height", "crutch_length")
FIELDS = RECORDED_FIELDS + ("ground", "contact")


def _strength_value(sci: str, value):
    """``hip_strength`` checked, as None, a float or a tuple of four floats."""
    per_muscle = hip_strengths(sci, value)        # ValueError naming the argument
    if value is None:
        return None
    if isinstance(value, Mapping):
        return tuple(per_muscle[m] for m in MUSCLES)
    if np.ndim(value) == 0:
        return float(value)
    return tuple(float(v) for v in np.ravel(value))


def _ground_value(value):
    """``ground`` checked, as None, a float or a pair of tuples."""
    _ground_config(value)                          # ValueError naming the argument
    if value is None:
        return None
    if np.isscalar(value):
        return float(value)
    xs, zs = value
    return (tuple(float(x) for x in np.ravel(xs)), tuple(float(z) for z in np.ravel(zs)))


@dataclass(frozen=True)
class Body:
    """The subject, crutches, ground and contact of a model (table in the module
    docstring).  Immutable; values are checked and normalised on construction
    (a ValueError names the field)."""

    sci: str = "low"
    hip_strength: float | tuple[float, ...] | None = None
    mass: float = REFERENCE_MASS
    height: float = REFERENCE_HEIGHT
    crutch_length: float | None = None
    ground: float | tuple | None = None
    contact: str = "plugin"

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "hip_strength", _strength_value(self.sci, self.hip_strength))
        put(self, "mass", _positive("mass", self.mass))
        put(self, "height", _positive("height", self.height))
        if self.crutch_length is not None:
            put(self, "crutch_length", _positive("crutch_length", self.crutch_length))
        put(self, "ground", _ground_value(self.ground))
        if self.contact not in CONTACT_MODES:
            raise ValueError(f"contact must be one of {CONTACT_MODES}, got {self.contact!r}")

    @classmethod
    def of(cls, value: "Body | Mapping | None") -> "Body":
        """``value`` as a Body: a Body, a mapping of its fields, or None (the default)."""
        if value is None:
            return cls()
        if isinstance(value, Body):
            return value
        if isinstance(value, Mapping):
            unknown = set(value) - set(FIELDS)
            if unknown:
                raise ValueError(f"body: unknown fields {sorted(unknown)}; known: {FIELDS}")
            return cls(**value)
        raise ValueError(f"body must be a crutchenv.Body, a mapping of its fields {FIELDS} "
                         f"or None, got {type(value).__name__}")

    @classmethod
    def from_recorded(cls, options: Mapping) -> "Body":
        """The body recorded flat in ``options`` (a solution's options, a sweep row);
        other keys are ignored, missing ones take their defaults."""
        return cls(**{k: options[k] for k in RECORDED_FIELDS if k in options})

    def replace(self, **changes) -> "Body":
        """A copy with ``changes`` (fields of :class:`Body`)."""
        unknown = set(changes) - set(FIELDS)
        if unknown:
            raise ValueError(f"unknown Body fields {sorted(unknown)}; known: {FIELDS}")
        return dataclasses.replace(self, **changes)

    def recorded(self) -> dict:
        """The fields a solution records (plain JSON values)."""
        d = {k: getattr(self, k) for k in RECORDED_FIELDS}
        if isinstance(d["hip_strength"], tuple):
            d["hip_strength"] = list(d["hip_strength"])
        return d

    def to_dict(self) -> dict:
        """Every field (plain values: tuples become lists)."""
        d = self.recorded()
        g = self.ground
        d["ground"] = [list(g[0]), list(g[1])] if isinstance(g, tuple) else g
        d["contact"] = self.contact
        return d

    @property
    def scale(self) -> float:
        """Length scale height / 1.80 m of the segments."""
        return self.height / REFERENCE_HEIGHT

    @property
    def strengths(self) -> dict[str, float]:
        """Active-force fraction of each hip muscle ({muscle: 0..1})."""
        return hip_strengths(self.sci, self.hip_strength)

