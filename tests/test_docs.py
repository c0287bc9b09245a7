"""docs/model.md against the compiled model, and the citations of it.

Every parameter that ``crutchenv.model_parameters(crutchenv.load_model())``
returns must appear in one of the tables of docs/model.md with its compiled
value, and every parameter a table names must exist (no stale rows).  The
tables say which parameter a cell is by paths in backticks:

- rows of objects: the first header holds a template such as
  ``actuators.<muscle>``; each row's first cell names the object (``iliopsoas``,
  or ``*`` for all) and each further header a key (``fmax``), so the cell of
  row ``iliopsoas``, column ``fmax`` is ``actuators.iliopsoas.fmax``.  If the
  table has a "value" column, the template itself ends in the placeholder
  (``actuators.{a,b}.<key>``) and the row's first cell fills it;
- rows of paths: a table with a "value" column and no template names a full
  path in each row's first cell (``gravity``);
- columns of lists: a further header holding a full path (with a dot) takes
  that column's cells, in row order, as the list (the shoulder coefficients).

``{a,b}`` in a path means either, ``*`` any one name.  The per-site lists of
the contact plugin and the per-joint lists of the passive plugin are checked
per name: ``contact.<site>.<key>``, ``joint_passive.<joint>.<key>``.  A cell
matches when its first numbers equal the value (a list: as many numbers as it
has entries; an empty list: no number), a name appears in it, or a boolean is
written as true/false.  There is no exception list: nothing is left out.
"""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import pytest

import crutchenv

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "model.md"
NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?(?![\w.])")
TOKEN = re.compile(r"`([^`]+)`")


# ----------------------------------------------------------------------------- parsing

def _tables(text: str):
    """Markdown tables as (header cells, rows of cells)."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and re.match(
                r"^\|\s*-{3,}", lines[i + 1]):
            header = _cells(lines[i])
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            yield header, rows
        else:
            i += 1


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _token(cell: str) -> str | None:
    m = TOKEN.search(cell)
    return m.group(1) if m else None


def documented_cells(text: str) -> list[tuple[str, str]]:
    """(path pattern, cell text or list of cell texts) for every checked cell."""
    out = []
    for header, rows in _tables(text):
        tokens = [_token(h) for h in header]
        value_col = next((j for j, h in enumerate(header)
                          if h.lower().startswith("value")), None)
        template = tokens[0] if tokens[0] and "<" in tokens[0] else None
        if template and value_col is not None:
            for row in rows:
                name = _token(row[0])
                if name:
                    out.append((re.sub(r"<[^>]+>", name, template), row[value_col]))
        elif template:
            for row in rows:
                name = _token(row[0])
                if not name:
                    continue
                base = re.sub(r"<[^>]+>", name, template)
                for j, key in enumerate(tokens[1:], start=1):
                    if key and "." not in key and j < len(row):
                        out.append((f"{base}.{key}", row[j]))
        elif value_col is not None:
            for row in rows:
                path = _token(row[0])
                if path:
                    out.append((path, row[value_col]))
        for j, key in enumerate(tokens[1:], start=1):
            if not template and key and "." in key:
                out.append((key, [row[j] for row in rows]))
    return out


def _pattern(path: str) -> re.Pattern:
    """A path pattern ({a,b} alternatives, * one name) as a regex."""
    parts = re.split(r"(\{[^}]*\}|\*)", path)
    rx = ""
    for part in parts:
        if part == "*":
            rx += r"[^.]+"
        elif part.startswith("{"):
            rx += "(?:" + "|".join(re.escape(a.strip()) for a in part[1:-1].split(",")) + ")"
        else:
            rx += re.escape(part)
    return re.compile(rx + r"\Z")


# ----------------------------------------------------------------------------- the model

def parameter_leaves(params: dict) -> dict[str, object]:
    """{path: value} of every parameter; per-site and per-joint plugin lists by name."""
    out: dict[str, object] = {}

    def walk(prefix, value):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = value

    rest = {k: v for k, v in params.items() if k not in ("contact", "joint_passive")}
    walk("", rest)
    for group, names_key in (("contact", "sites"), ("joint_passive", "joints")):
        g = params[group]
        names = g[names_key]
        out[f"{group}.{names_key}"] = names
        for key, value in g.items():
            if key == names_key:
                continue
            if isinstance(value, list) and len(value) == len(names) and key not in (
                    "ground_x", "ground_z"):
                for name, v in zip(names, value):
                    out[f"{group}.{name}.{key}"] = v
            else:
                out[f"{group}.{key}"] = value
    return out


def _numbers(text: str) -> list[float]:
    return [float(n) for n in NUMBER.findall(text.replace("(", " ").replace(")", " "))]


def cell_matches(value, cell) -> bool:
    if isinstance(cell, list):                  # a column of list entries
        if not isinstance(value, list) or len(value) != len(cell):
            return False
        return all(cell_matches(v, c) for v, c in zip(value, cell))
    if isinstance(value, bool):
        return cell.strip().lower().startswith("true" if value else "false")
    if isinstance(value, str):
        return f"`{value}`" in cell or re.search(rf"\b{re.escape(value)}\b", cell) is not None
    if isinstance(value, list):
        if all(isinstance(v, str) for v in value) and value:
            return all(cell_matches(v, cell) for v in value)
        nums = _numbers(cell)
        if not value:
            return not nums
        return len(nums) >= len(value) and all(
            math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) for a, b in zip(nums, value))
    nums = _numbers(cell)
    return bool(nums) and math.isclose(nums[0], float(value), rel_tol=1e-9, abs_tol=1e-12)


@pytest.fixture(scope="module")
def documented():
    return documented_cells(DOC.read_text())


@pytest.fixture(scope="module")
def leaves():
    return parameter_leaves(crutchenv.model_parameters(crutchenv.load_model()))


def test_every_parameter_is_documented_with_its_value(documented, leaves):
    compiled = [(p, _pattern(p), cell) for p, cell in documented]
    missing, wrong = [], []
    for path, value in leaves.items():
        cells = [(p, cell) for p, rx, cell in compiled if rx.match(path)]
        if not cells:
            missing.append(path)
        for p, cell in cells:
            if not cell_matches(value, cell):
                wrong.append(f"{path} = {value!r}, docs/model.md ({p}) says {cell!r}")
    assert not missing, f"parameters not in docs/model.md: {missing}"
    assert not wrong, "docs/model.md disagrees with the model:\n" + "\n".join(wrong)


def test_every_documented_parameter_exists(documented, leaves):
    stale = [p for p, _ in documented if not any(_pattern(p).match(path) for path in leaves)]
    assert not stale, f"docs/model.md documents parameters the model does not have: {stale}"


def test_the_parser_sees_the_tables(documented):
    """Guard against a parser that silently matches nothing."""
    paths = {p for p, _ in documented}
    assert {"actuators.iliopsoas.fmax", "contact.foot.stiffness", "gravity",
            "actuators.shoulder_flexors.coef", "joint_passive.hip.k2",
            "bodies.trunk.mass"} <= paths
    assert cell_matches(2.0e8, "2.0e8") and not cell_matches(2.0e8, "1.0e8")
    assert cell_matches([-60.0, 120.0], "-60, 120") and cell_matches([], "none (empty)")


# ----------------------------------------------------------------------------- citations

_CITED = ("crutchenv", "optimize", "mjcf", "tests", "benchmarks", "examples", "docs")
_SUFFIXES = {".py", ".c", ".h", ".xml", ".md", ".toml", ".txt", ".cfg"}


def _project_files():
    yield ROOT / "README.md"
    yield ROOT / "pyproject.toml"
    for top in _CITED:
        base = ROOT / top
        if base.is_dir():
            yield from (p for p in base.rglob("*")
                        if p.is_file() and p.suffix in _SUFFIXES and "__pycache__" not in p.parts)


def test_nothing_cites_the_external_spec():
    """The model is documented in the repository: no file cites the external
    specification (a file a clone does not have) anymore."""
    needle = "MODEL" + ".md"
    cites = [f"{p.relative_to(ROOT)}:{n}" for p in _project_files()
             for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
             if needle in line]
    assert not cites, f"cite docs/model.md instead: {cites}"


def _sections(text: str) -> set[str]:
    return set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", text, flags=re.M))


def test_citations_of_docs_model_name_existing_sections():
    """Every "docs/model.md sec. N" (or "sections N-M") names a section that exists."""
    sections = _sections(DOC.read_text())
    assert {"1", "3", "9", "9.5"} <= sections
    bad = []
    cite = re.compile(r"docs/model\.md`?,?\s+(?:sec\.|section|sections)\s+"
                      r"(\d+(?:\.\d+)?)(?:\s*(?:-|to|and)\s*(\d+(?:\.\d+)?))?")
    for p in itertools.chain(_project_files()):
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            for m in cite.finditer(line):
                for sec in filter(None, m.groups()):
                    if sec not in sections:
                        bad.append(f"{p.relative_to(ROOT)}:{n}: sec. {sec}")
    assert not bad, f"citations of sections that docs/model.md does not have: {bad}"
