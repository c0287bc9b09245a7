"""The measured map of optimized gaits the controller walks
(crutchenv/data/walking_map.json, written by benchmarks/bench_user_gaits.py):
the README shows it as it is, and it was made with the shipped gaits of today
(the map's re-solves of the shipped cases have their J)."""

from __future__ import annotations

from pathlib import Path

import pytest

from crutchenv import walking_map
from crutchenv.references import reference_path
from crutchenv.solution import Solution

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_table_is_the_map():
    assert walking_map.table(walking_map.load()) in README.read_text()


@pytest.mark.parametrize("name, case", [("low", (1.0, 0.5, "100 nodes")),
                                        ("low_brisk", (1.0, 0.5, "brisk")),
                                        ("high", (0.0, 0.5, "100 nodes")),
                                        ("high_200", (0.0, 0.5, "200 nodes"))])
def test_the_map_re_solved_todays_shipped_gaits(name, case):
    """A shipped case asked for along the default path is a re-solve of the
    shipped gait (0 iterations): the map's J is its J.  A regenerated gait
    makes this fail: rerun the benchmark (crutchenv.walking_map)."""
    records = {(r["strength"], r["speed"], r["variant"]): r
               for r in walking_map.load()["gaits"]}
    shipped = Solution.load(reference_path(name))
    assert records[case]["J"] == pytest.approx(shipped.objective, abs=1e-6)


def test_the_summary_counts_the_records():
    doc = walking_map.load()
    m = walking_map.summary(doc)
    n = doc["cycles"]
    gaits = [r for r in doc["gaits"] if r["gait"]]
    assert m["gaits"] == len(gaits) > 0
    assert m["fell"] == sum(r["walked"] < n for r in gaits)
    assert m["fell_without_retime"] == sum(r["walked_without_retime"] < n for r in gaits)
    assert 0 <= m["fell_walk_without_retime"] <= m["fell"]
    walked, total = m["low_brisk"]
    assert 0 <= walked <= total == sum(r["sci"] == "low" and r["variant"] == "brisk"
                                       for r in gaits)


def test_the_readme_counts_are_the_maps():
    """The README's bullets under the table quote the summary's counts."""
    m = walking_map.summary(walking_map.load())
    text = " ".join(README.read_text().split())       # one line, single spaces
    (a, b), (c, d), (e, f) = m["low_100 nodes"], m["low_200 nodes"], m["low_brisk"]
    assert f"low SCI walks {a} of {b} on 100 nodes, {c} of {d} on 200" in text
    assert f"**all {f} with the brisk cadence**" in text and e == f
    assert (f"**Re-timing off walks {m['fell_walk_without_retime']} of the {m['fell']} gaits "
            f"that fell with it**") in text
    assert f"while {m['fell_without_walk_with']} that walk with it fall without it" in text
    either_way = m["gaits"] - (m["fell"] - m["fell_walk_without_retime"])
    assert f"So {either_way} of the {m['gaits']} gaits walk 20 of 20 one way or the other" in text
