"""The measured map of optimized gaits walked by the tracking controller.

``crutchenv/data/walking_map.json`` holds, for each case of
``benchmarks/bench_user_gaits.py`` (hip strength, speed and one of
:data:`VARIANTS`), whether the default path found a gait and, if so, its J,
cycle time, open-loop verdict and the cycles it walked (of ``cycles``) under
``crutchenv.controller.GaitController`` with and without its re-timing clock.
The README's table ("Controller", "Gaits beyond the shipped ones") is
:func:`table` of that file, and ``crutchgait validate`` quotes :func:`summary`
as advice where the controller does not walk a gait, so the three cannot
disagree (``tests/test_walking_map.py`` checks the README).  Rerun the benchmark with
``--json crutchenv/data/walking_map.json`` after a change to the controller or
the physics.
"""

from __future__ import annotations

import json
from functools import lru_cache

from .references import data_dir

__all__ = ["VARIANTS", "load", "summary", "table"]

# The solve options of each variant beyond the case's body and speed.
VARIANTS = {"100 nodes": {}, "200 nodes": {"nodes": 200},
            "brisk": {"max_cycle_time": 1.2, "min_clearance": 0.02}}
_COLUMNS = {"100 nodes": "100 nodes", "200 nodes": "200 nodes",
            "brisk": "1.2 s cycle, 2 cm clearance (100 nodes)"}


@lru_cache(maxsize=1)
def load() -> dict:
    """The shipped map: ``{"cycles": N, "gaits": [record, ...]}``."""
    return json.loads((data_dir() / "walking_map.json").read_text())


def _walks(record: dict, key: str, cycles: int) -> bool:
    return record[key] >= cycles


def summary(doc: dict) -> dict:
    """Counts over the map's gaits: ``cycles`` walked for a pass; ``gaits``;
    ``fell`` (with the shipped controller) and how many of them
    ``fell_walk_without_retime``; ``fell_without_retime`` and how many of them
    ``fell_without_walk_with`` (walk with re-timing); per variant of the
    low-SCI gaits, ``low_<variant>`` = (walked, gaits)."""
    n = doc["cycles"]
    gaits = [r for r in doc["gaits"] if r["gait"]]
    fell = [r for r in gaits if not _walks(r, "walked", n)]
    fell_without = [r for r in gaits if not _walks(r, "walked_without_retime", n)]
    out = {"cycles": n, "gaits": len(gaits), "fell": len(fell),
           "fell_walk_without_retime": sum(_walks(r, "walked_without_retime", n) for r in fell),
           "fell_without_retime": len(fell_without),
           "fell_without_walk_with": sum(_walks(r, "walked", n) for r in fell_without)}
    for variant in VARIANTS:
        low = [r for r in gaits if r["sci"] == "low" and r["variant"] == variant]
        out[f"low_{variant}"] = (sum(_walks(r, "walked", n) for r in low), len(low))
    return out


def _walked(value: float, cycles: int) -> str:
    return f"{cycles}" if value >= cycles else f"**{value:.2f}**"


def _cell(record: dict | None, cycles: int) -> str:
    if record is None or not record["gait"]:
        return "no gait"
    local = "" if record["open_loop_passed"] else " (local)"
    return (f"{record['J']:.4f}, {record['cycle_time_s']:.2f} s: "
            f"{_walked(record['walked'], cycles)} / "
            f"{_walked(record['walked_without_retime'], cycles)}{local}")


def table(doc: dict) -> str:
    """The map as the README's markdown table: a row per hip strength and
    speed, a column per variant; cells ``J, cycle time: walked / walked
    without re-timing`` (bold: fell at that cycle), ``(local)`` where the
    open-loop per-interval check failed."""
    n = doc["cycles"]
    cases = {(r["strength"], r["speed"], r["variant"]): r for r in doc["gaits"]}
    rows = sorted({(s, v) for s, v, _ in cases}, key=lambda sv: (-sv[0], sv[1]))
    lines = ["| hip strength, speed | " + " | ".join(_COLUMNS.values()) + " |",
             "|---" * (1 + len(VARIANTS)) + "|"]
    for s, v in rows:
        name = "0 (high SCI)" if s == 0 else f"{s:g}"
        cells = [_cell(cases.get((s, v, variant)), n) for variant in VARIANTS]
        lines.append(f"| {name}, {v:g} m/s | " + " | ".join(cells) + " |")
    return "\n".join(lines)
