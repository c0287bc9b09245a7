"""Sweep specs: the grid of cases a TOML file describes.

A sweep spec (TOML) names fixed :class:`~optimize.solve.SolveOptions` values
and, in its ``[axes]`` table, lists of values; the grid is their Cartesian
product.  Example (``examples/sweep.toml`` documents every key)::

    output = "sweep-out"          # folder, relative to the current directory
    nodes = 40
    [axes]
    hip_strength = [1.0, 0.5]
    speed = [0.9, 1.0]

The cases are grouped into *chains*: one per combination of the other axes,
running along the *chain axis* (``chain = "..."``; default ``hip_strength`` if
it is an axis, else the first axis) in the order its values are listed
(:meth:`SweepSpec.chains`).  Each case is named from its axis values
(:func:`case_name`: ``hip_strength=0.5_speed=0.9``), the stem of its files in
the output folder (:mod:`optimize.sweep_store`); :mod:`optimize.sweep` runs
the chains.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .solve import OPTION_NAMES, SolveOptions

START_METHODS = ("default", "cold")
OPTION_FIELDS = OPTION_NAMES
SPEC_KEYS = ("output", "axes", "chain", "start", "validate") + OPTION_FIELDS
_INT_FIELDS = {"p", "nodes", "max_iter"}
_STR_FIELDS = {"sci", "method", "phases"}


@dataclass(frozen=True)
class Case:
    """One grid point: ``name`` (file stem), ``params`` (axis -> value), ``options``
    (the full SolveOptions dict), ``chain`` (chain number) and ``index`` (grid row)."""
    index: int
    name: str
    params: dict
    options: dict
    chain: int


@dataclass
class SweepSpec:
    """A parsed sweep: fixed options, axes (ordered), chain axis, start method."""
    output: Path
    fixed: dict
    axes: dict[str, list]
    chain_axis: str | None
    start: str = "default"
    validate: bool = True
    source: Path | None = None
    _cases: list[Case] | None = field(default=None, repr=False, compare=False)

    def cases(self) -> list[Case]:
        """All cases in grid order (the product of the axes, last axis fastest)."""
        if self._cases is None:
            self._cases = _build_cases(self)
        return self._cases

    def chains(self) -> list[list[Case]]:
        """The cases grouped into chains, each in continuation order."""
        chains: dict[int, list[Case]] = {}
        for case in self.cases():
            chains.setdefault(case.chain, []).append(case)
        return [sorted(c, key=lambda k: self._position(k)) for _, c in sorted(chains.items())]

    def _position(self, case: Case) -> int:
        if self.chain_axis is None:
            return 0
        return _index_of(self.axes[self.chain_axis], case.params[self.chain_axis])

    def to_dict(self) -> dict:
        return {"output": str(self.output), "fixed": self.fixed, "axes": self.axes,
                "chain": self.chain_axis, "start": self.start, "validate": self.validate}


def _index_of(values: list, value) -> int:
    for i, v in enumerate(values):
        if v == value:
            return i
    raise KeyError(value)


def _where(source) -> str:
    return f"{source}: " if source else ""


def _canonical(name: str, value, where: str):
    """A spec value converted to the type of SolveOptions field `name` (ValueError if wrong)."""
    if isinstance(value, dict):
        raise ValueError(f"{where}{name}: a table is not a valid value")
    if name in _INT_FIELDS:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (isinstance(value, float) and not value.is_integer()):
            raise ValueError(f"{where}{name} must be an integer, got {value!r}")
        return int(value)
    if name in _STR_FIELDS:
        if not isinstance(value, str):
            raise ValueError(f"{where}{name} must be a string, got {value!r}")
        return value
    if isinstance(value, bool):
        raise ValueError(f"{where}{name} must be a number, got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, list) and name == "hip_strength":
        return [_canonical(name, v, where) for v in value]
    raise ValueError(f"{where}{name} must be a number, got {value!r}")


def parse_spec(data: dict, source: str | os.PathLike | None = None,
               output: str | os.PathLike | None = None) -> SweepSpec:
    """Check and parse a sweep spec given as a dict (the TOML document).

    Args:
        data: the spec (top-level keys :data:`SPEC_KEYS`, ``[axes]`` of SolveOptions
            fields mapped to lists).
        source: the file it came from, for error messages.
        output: overrides the spec's ``output`` folder.  Relative folders are
            relative to the current working directory.
    Raises:
        ValueError: naming the offending key/value and listing the valid keys.
    """
    where = _where(source)
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise ValueError(f"{where}unknown key {unknown[0]!r} in the sweep spec; valid top-level "
                         f"keys: {', '.join(SPEC_KEYS)}")
    axes_in = data.get("axes", {})
    if not isinstance(axes_in, dict):
        raise ValueError(f"{where}'axes' must be a table ([axes]) of option = [values]")
    axes: dict[str, list] = {}
    for name, values in axes_in.items():
        if name not in OPTION_FIELDS:
            raise ValueError(f"{where}unknown axis {name!r} in [axes]; valid axes (SolveOptions "
                             f"fields): {', '.join(OPTION_FIELDS)}")
        if name in data:
            raise ValueError(f"{where}{name!r} is both a fixed value and an axis: keep one")
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}axis {name!r} must be a non-empty list of values, "
                             f"got {values!r}")
        vals = [_canonical(name, v, where) for v in values]
        names = [value_text(v) for v in vals]
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup is not None:
            raise ValueError(f"{where}axis {name!r} lists the value {dup} twice")
        axes[name] = vals
    fixed = {k: _canonical(k, v, where) for k, v in data.items() if k in OPTION_FIELDS}
    out = output if output is not None else data.get("output")
    if out is None or (isinstance(out, str) and not out.strip()):
        raise ValueError(f"{where}no output folder: set output = \"FOLDER\" in the spec "
                         f"(or give --output)")
    if not isinstance(out, (str, os.PathLike)):
        raise ValueError(f"{where}output must be a folder name (string), got {out!r}")
    chain = data.get("chain")
    if chain is None:
        chain = "hip_strength" if "hip_strength" in axes else next(iter(axes), None)
    elif chain not in axes:
        raise ValueError(f"{where}chain = {chain!r} is not an axis; axes: {', '.join(axes)}")
    start = data.get("start", "default")
    if start not in START_METHODS:
        raise ValueError(f"{where}start must be one of {START_METHODS}, got {start!r}")
    validate = data.get("validate", True)
    if not isinstance(validate, bool):
        raise ValueError(f"{where}validate must be true or false, got {validate!r}")
    spec = SweepSpec(output=Path(out), fixed=fixed, axes=axes, chain_axis=chain, start=start,
                     validate=validate, source=Path(source) if source else None)
    spec.cases()  # check every case's options now, before any solve
    return spec


def load_spec(path: str | os.PathLike, output: str | os.PathLike | None = None) -> SweepSpec:
    """Read and parse a TOML sweep spec (see :func:`parse_spec`)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"sweep spec {path} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data, source=path, output=output)


def value_text(value) -> str:
    """A value as it appears in a case name: 0.5, 1, 1e-06, low, 1-0.5-0.5-1."""
    if isinstance(value, list):
        return "-".join(value_text(v) for v in value)
    if isinstance(value, float):
        return format(value, ".10g")
    return re.sub(r"[^A-Za-z0-9.+-]", "-", str(value))


def case_name(params: dict) -> str:
    """The file stem of a case: ``axis=value`` joined by ``_`` (``"case"`` with no axes)."""
    return "_".join(f"{k}={value_text(v)}" for k, v in params.items()) or "case"


def _build_cases(spec: SweepSpec) -> list[Case]:
    names = list(spec.axes)
    others = [n for n in names if n != spec.chain_axis]
    chain_ids: dict[tuple, int] = {}
    cases = []
    for i, combo in enumerate(itertools.product(*(spec.axes[n] for n in names))):
        params = dict(zip(names, combo))
        try:
            options = SolveOptions.from_dict({**spec.fixed, **params}, strict=True)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{_where(spec.source)}case {case_name(params)}: {exc}") from None
        key = tuple(value_text(params[n]) for n in others)
        chain = chain_ids.setdefault(key, len(chain_ids))
        cases.append(Case(i, case_name(params), params, _json_round(options.to_dict()), chain))
    return cases


def _json_round(obj):
    return json.loads(json.dumps(obj))

