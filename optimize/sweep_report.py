"""Figures of a sweep's index table: the headline results across the grid.

:func:`write_report` reads a sweep's index.csv (:func:`optimize.sweep_store.read_index`)
and plots, against the first axis of the sweep (x) with one line per value of
the second axis: the crutch-stance fraction, the cycle time (s) and the
shoulder effort (the peak activation of the shoulder flexors or extensors,
whichever is larger).  Only converged cases make the lines; failed cases are
marked with an x at the bottom of each plot.  With more than two axes, one set
of figures is written for every combination of the others (their values in the
file names).  It writes one PNG per quantity and overview.png with the three
side by side (atomically).  ``crutchgait sweep-report`` is its command line.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

from crutchenv.atomic import replacing

from .sweep_spec import value_text
from .sweep_store import read_index

# (key, axis label, file stem)
METRICS = [
    ("crutch_stance_fraction", "crutch-stance fraction (of the cycle)", "crutch_stance_fraction"),
    ("cycle_time_s", "cycle time (s)", "cycle_time"),
    ("shoulder_effort", "shoulder effort (peak activation)", "shoulder_effort"),
]


def _value(row: dict, key: str):
    """A metric of one index row (None if missing)."""
    if key == "shoulder_effort":
        vals = [row.get("peak_act_shoulder_flexors"), row.get("peak_act_shoulder_extensors")]
        vals = [v for v in vals if isinstance(v, (int, float))]
        return max(vals) if vals else None
    v = row.get(key)
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _label(value) -> str:
    return value_text(value)


def _positions(values: list) -> tuple[dict, bool]:
    """x positions of the axis values: the numbers themselves, or 0, 1, 2...; numeric?"""
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    if numeric:
        return {_label(v): float(v) for v in values}, True
    return {_label(v): float(i) for i, v in enumerate(values)}, False


def _unique(values) -> list:
    seen, out = set(), []
    for v in values:
        key = _label(v)
        if key not in seen:
            seen.add(key)
            out.append(v)
    return out


def _plot(ax, rows, key, x_axis, line_axis, xpos, numeric, label_y) -> None:
    """One panel: `key` against `x_axis`, one line per `line_axis` value."""
    groups = _unique(r[line_axis] for r in rows) if line_axis else [None]
    colors = itertools.cycle([f"C{i}" for i in range(10)])
    any_failed = False
    for k, g in enumerate(groups):
        sel = [r for r in rows if line_axis is None or _label(r[line_axis]) == _label(g)]
        pts = sorted((xpos[_label(r[x_axis])], _value(r, key)) for r in sel
                     if r.get("success") and _value(r, key) is not None)
        failed_x = [xpos[_label(r[x_axis])] for r in sel if not r.get("success")]
        color = next(colors)
        label = f"{line_axis} = {_label(g)}" if line_axis else None
        if pts:
            xs, ys = zip(*pts)
            ax.plot(xs, ys, "o-", color=color, ms=4, label=label)
        elif label:
            ax.plot([], [], "o-", color=color, ms=4, label=label)
        if failed_x:  # near the bottom edge, in the line's colour, one row per line
            any_failed = True
            ax.plot(failed_x, [0.03 + 0.035 * k] * len(failed_x), "x", color=color, ms=7,
                    mew=1.5,
                    transform=ax.get_xaxis_transform(), clip_on=False)
    if any_failed:
        ax.plot([], [], "x", color="0.3", ms=7, mew=1.5, label="did not converge")
    if not numeric:
        ax.set_xticks(sorted(set(xpos.values())))
        ax.set_xticklabels([k for k, _ in sorted(xpos.items(), key=lambda kv: kv[1])])
    ax.set_xlabel(x_axis)
    ax.set_ylabel(label_y)
    ax.grid(True, alpha=0.3)
    if line_axis or any_failed:
        ax.legend(fontsize="small")


def _save(fig, path: Path) -> Path:
    """Write a figure as PNG atomically (crutchenv.atomic)."""
    with replacing(path) as tmp:
        fig.savefig(tmp, format="png", dpi=fig.dpi)
    return path


def write_report(index: str | os.PathLike, out_dir: str | os.PathLike, x: str | None = None,
                 lines: str | None = None) -> list[Path]:
    """Write the sweep figures for `index` into `out_dir`; returns the PNG paths.

    Args:
        index: index.csv of a sweep (or its folder).
        out_dir: where to write the PNG files (created).
        x: axis for the horizontal axis (default: the first axis).
        lines: axis drawn as one line per value (default: the second axis, if any).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    axes, rows = read_index(index)
    if not rows:
        raise ValueError(f"{index}: the sweep index has no rows yet (no case finished)")
    if not axes:
        raise ValueError(f"{index}: the sweep has no axes: nothing to plot against")
    for name, opt in (("--x", x), ("--lines", lines)):
        if opt is not None and opt not in axes:
            raise ValueError(f"{name} {opt!r} is not an axis of the sweep; axes: "
                             f"{', '.join(axes)}")
    x = x or axes[0]
    rest = [a for a in axes if a != x]
    lines = lines if lines is not None else (rest[0] if rest else None)
    others = [a for a in rest if a != lines]
    out_dir = Path(out_dir)
    xpos, numeric = _positions(_unique(r[x] for r in rows))
    written = []
    combos = itertools.product(*(_unique(r[a] for r in rows) for a in others))
    for combo in combos:
        sel = [r for r in rows if all(_label(r[a]) == _label(v) for a, v in zip(others, combo))]
        if not sel:
            continue
        suffix = "".join(f"__{a}={_label(v)}" for a, v in zip(others, combo))
        title = ", ".join(f"{a} = {_label(v)}" for a, v in zip(others, combo))
        overview = Figure(figsize=(15, 4.2), dpi=100)
        FigureCanvasAgg(overview)
        panels = overview.subplots(1, len(METRICS))
        for (key, ylabel, stem), panel in zip(METRICS, panels):
            fig = Figure(figsize=(6, 4.2), dpi=100)
            FigureCanvasAgg(fig)
            ax = fig.add_subplot(1, 1, 1)
            _plot(ax, sel, key, x, lines, xpos, numeric, ylabel)
            if title:
                ax.set_title(title, fontsize="medium")
            fig.tight_layout()
            written.append(_save(fig, out_dir / f"{stem}{suffix}.png"))
            _plot(panel, sel, key, x, lines, xpos, numeric, ylabel)
        if title:
            overview.suptitle(title)
        overview.tight_layout()
        written.append(_save(overview, out_dir / f"overview{suffix}.png"))
    return written
