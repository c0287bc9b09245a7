"""Reference gaits shipped with the package (``crutchenv/data/*.npz``).

Converged solutions of the two reference cases (100 trapezoidal nodes, effort
cost, 75 kg, 1.80 m, 1.42 m crutches) of ``"low"`` (all hip muscles) and
``"high"`` (no hip muscle control), both at the default 0.6 m/s and both cold
solves from the key-pose guess, at the solver's default options (no bound on
how fast a stance contact may slide: MODEL.md has none).  ``"low_noslip"`` is
low SCI at 0.6 m/s with every stance contact held below 0.05 m/s
(``max_slip``): nearly the same gait (J 0.1047 against 0.1044) without the
crutch tip skating after strike, and the one the LQR controller of
:mod:`crutchenv.controller` stabilizes, so it is the Gymnasium environment's
default gait for low SCI (``ENV_REFERENCES``).  They give warm starts, the Gymnasium
environment's starting gait and the demo a gait at once.  Regenerate them
with ``python -m optimize.references`` after changing the model; a test checks
that each still satisfies the current model's dynamics.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .solution import Solution

NAMES = ("low", "high", "low_noslip")
SETTINGS = {"low": {"sci": "low", "speed": 0.6}, "high": {"sci": "high", "speed": 0.6},
            "low_noslip": {"sci": "low", "speed": 0.6, "max_slip": 0.05}}
# The Gymnasium environment's default reference gait per SCI level.
ENV_REFERENCES = {"low": "low_noslip", "high": "high"}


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
