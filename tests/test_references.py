"""Every shipped reference gait (every file in ``crutchenv/data/``, found by
globbing the folder) re-checked against the current model and validated.

Another engineer regenerates these files when the model changes; nothing here
hard-codes their objective or cycle time: each file is checked against its own
recorded options (speed, SCI level, slip bound) and against the physics of the
model those options build today:

- the model parameters recorded in the file equal the current model's;
- the NLP's constraints, recomputed independently of the NLP
  (``test_ocp.check_solution``: periodicity, mean speed, contact rule of every
  node, no slip, bounds, phase durations, collocation defects with the
  explicit MuJoCo-equivalent dynamics);
- ``optimize.validate`` with its default tolerances (dynamics residual,
  MuJoCo vs CasADi integration, one-interval errors, convergence);
- the environment's default gait per SCI level is one of these files.

Cost: ~1 s per gait (validate over one cycle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import crutchenv
from crutchenv import references
from crutchenv.body import Body
from crutchenv.env import CrutchGaitEnv, default_reference_path
from crutchenv.solution import Solution
from optimize.validate import format_report, validate
from test_ocp import check_solution

DATA = Path(crutchenv.__file__).parent / "data"
SHIPPED = sorted(DATA.glob("*.npz"))


def test_the_data_folder_holds_exactly_the_known_references():
    assert SHIPPED, f"no reference gait in {DATA}"
    assert sorted(p.stem for p in SHIPPED) == sorted(references.NAMES)
    # beside each gait only the table of its multistart (<name>.starts.csv, .json),
    # and the map of optimized gaits the controller walks (crutchenv.walking_map)
    tables = [f"{p.stem}.starts.{ext}" for p in SHIPPED for ext in ("csv", "json")]
    assert sorted(p.name for p in DATA.iterdir()) == sorted(
        [p.name for p in SHIPPED] + tables + ["walking_map.json"])
    for name in references.NAMES:
        assert references.reference_path(name) == DATA / f"{name}.npz"


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_gait_satisfies_the_current_model(path):
    solution = Solution.load(path)
    # the case it claims to be
    for key, value in references.SETTINGS[path.stem].items():
        assert solution.options.get(key) == value, key
    assert solution.speed == pytest.approx(solution.options["speed"], rel=1e-6)
    figures = check_solution(solution)       # model, constraints, defects (test_ocp)
    assert figures["defect"] <= 1e-5 and figures["period"] <= 1e-6


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_gait_passes_validation(path):
    solution = Solution.load(path)
    report = validate(solution, cycles=1)
    failed = {k: c for k, c in report["checks"].items() if not c["passed"]}
    assert report["passed"] and not failed, failed
    assert format_report(report).splitlines()[-1].startswith("PASSED: open-loop consistency")
    assert report["model_differences"] == []
    # the first contact event of the replay comes before the open-loop drift
    # builds up (measured within 1.1 ms on the three shipped gaits)
    first = min(report["events"].values(), key=lambda e: e["solution_s"])
    assert abs(first["difference_s"]) < 0.01, first


@pytest.mark.parametrize("sci", sorted(references.ENV_REFERENCES))
def test_environment_default_is_a_shipped_gait(sci):
    path = default_reference_path(sci)
    assert path is not None and path in [p.resolve() for p in SHIPPED] + SHIPPED
    env = CrutchGaitEnv(Body(sci=sci))
    shipped = Solution.load(path)
    assert env.reference is not None and env.reference.options["sci"] == sci
    np.testing.assert_array_equal(env.reference.x, shipped.x)
    np.testing.assert_array_equal(env.reference.t, shipped.t)
