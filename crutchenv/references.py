"""Reference gaits shipped with the package (``crutchenv/data/*.npz``).

Converged solutions of the two reference cases at the solver's default options
(100 trapezoidal nodes, effort cost, planted contacts: ``max_slide`` 5 mm;
75 kg, 1.80 m, 1.42 m crutches): ``"low"`` (all hip muscles) and ``"high"``
(no hip muscle control), both at ``REFERENCE_SPEED``, the fastest speed of the
README's speed map at which both cases have a gait that does not skate;
``"low_fast"`` is low SCI at 1.0 m/s, ``"high_200"`` the high-SCI case on a
200-node mesh, the environment's high-SCI gait (``ENV_REFERENCES``): its mesh
resolves the foot strike that the 100-node gait's leaves unresolved (per-interval
error 7x smaller, J 1.2% lower; the controller walks both, README "Controller"),
and ``"low_brisk"`` low SCI at ``REFERENCE_SPEED`` with a cycle of at most 1.2 s
and 2 cm of swing clearance, the environment's low-SCI gait: it costs twice the
effort optimum's J and survives 30 of the perturbation battery's 48 trials against
12 (README "Perturbation battery").  Each
is the best of a documented multistart (``python -m optimize.references``:
16 variants of the key-pose guess and the other shipped gaits as starts); the
table of its starts is shipped beside it (``<name>.starts.csv``), so a reader
sees the spread of the local optima.  Each keeps its primal-dual point, so a
warm start from it begins exactly at the optimum.  They give warm starts, the
Gymnasium environment's starting gait and the demo a gait at once; a test
checks that each still satisfies the current model's dynamics.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .solution import Solution

REFERENCE_SPEED = 0.5   # m/s
NAMES = ("low", "high", "low_fast", "high_200", "low_brisk")
SETTINGS = {"low": {"sci": "low", "speed": REFERENCE_SPEED},
            "high": {"sci": "high", "speed": REFERENCE_SPEED},
            # at 1.0 m/s the foot's long stance slides 11 mm per cycle within the
            # default 5 mm bound (more than the 1 cm that counts as skating); 3 mm
            # keeps it to 8 mm (README "Shipped reference gaits")
            "low_fast": {"sci": "low", "speed": 1.0, "max_slide": 0.003},
            # high SCI on a 200-node mesh: the 100-node mesh leaves the foot strike's
            # transient unresolved (README "Controller")
            "high_200": {"sci": "high", "speed": REFERENCE_SPEED, "nodes": 200},
            # low SCI with a cadence bound and swing clearance: the effort optimum's
            # 2.5 s cycle lets a push grow through 1 s of crutch stance; a 1.2 s cycle
            # with 2 cm clearance costs about twice the effort and survives far more of
            # the perturbation battery (README "Perturbation battery")
            "low_brisk": {"sci": "low", "speed": REFERENCE_SPEED, "max_cycle_time": 1.2,
                          "min_clearance": 0.02}}
# The Gymnasium environment's default reference gait per SCI level: for low SCI the
# brisk gait, which survives 30 of the battery's 48 trials where the effort optimum
# survives 12; for high SCI the 200-node gait, whose mesh resolves the foot strike
# (the controller walks every shipped gait).
ENV_REFERENCES = {"low": "low_brisk", "high": "high_200"}


def data_dir() -> Path:
    """The folder of the shipped reference gaits."""
    return Path(str(resources.files("crutchenv").joinpath("data")))


def reference_path(name: str) -> Path:
    """Path of the shipped reference solution `name` (one of ``NAMES``)."""
    if name not in NAMES:
        raise ValueError(f"reference must be one of {NAMES}, got {name!r}")
    return data_dir() / f"{name}.npz"


def load_reference(name: str) -> Solution:
    """The shipped reference solution `name`; FileNotFoundError if it is missing."""
    path = reference_path(name)
    if not path.exists():
        raise FileNotFoundError(
            f"the reference solution {path} is missing; regenerate it with "
            f"'python -m optimize.references'")
    return Solution.load(path)
