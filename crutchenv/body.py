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
    model = load_model(body)                     # or body.load_model()
    native = load_model(body, contact="native")  # the same body, another contact
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .model import (CONTACT_MODES, MUSCLES, REFERENCE_HEIGHT, REFERENCE_MASS, _ground_config,
                    _positive, hip_strengths)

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

    def load_model(self, **changes):
        """:func:`crutchenv.load_model` of this body (with ``changes``)."""
        from .model import load_model
        return load_model(self, **changes)
