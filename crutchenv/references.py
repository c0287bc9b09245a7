"""Reference gaits shipped with the package (``crutchenv/data/*.npz``).

Converged solutions of the two reference cases (100 trapezoidal nodes, effort
cost, 75 kg, 1.80 m, 1.42 m crutches): ``"low"`` (all hip muscles) at the
default 0.6 m/s and ``"high"`` (no hip muscle control) at 0.3 m/s, the
fastest speed where this formulation finds a high-SCI gait (README).  They give warm starts, the Gymnasium
environment's starting gait and the demo a gait at once.  Regenerate them
with ``python -m optimize.references`` after changing the model; a test checks
that each still satisfies the current model's dynamics.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .solution import Solution

NAMES = ("low", "high")
SETTINGS = {"low": {"sci": "low", "speed": 0.6}, "high": {"sci": "high", "speed": 0.3}}


def reference_path(name: str) -> Path:
    """Path of the shipped reference solution `name` ("low" or "high")."""
    if name not in NAMES:
        raise ValueError(f"reference must be one of {NAMES}, got {name!r}")
    return Path(str(resources.files("crutchenv").joinpath("data", f"{name}.npz")))


def load_reference(name: str) -> Solution:
    """The shipped reference solution `name`; FileNotFoundError if it is missing."""
    path = reference_path(name)
    if not path.exists():
        raise FileNotFoundError(
            f"the reference solution {path} is missing; regenerate it with "
            f"'python -m optimize.references'")
    return Solution.load(path)
