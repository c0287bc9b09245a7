"""Figures of optimized gaits: stick-figure strobes and joint/activation plots.

Matplotlib with the Agg canvas only (no display, no pyplot state).  Segment
positions come from MuJoCo forward kinematics (``mj_kinematics``) of the model
each solution was solved with (:func:`crutchenv.render.model_for`), so the
pictures show exactly the bodies that were optimized.

- :func:`strobe`: poses at equal time steps of one cycle drawn along the
  ground (x forward, m); colour tells the contact phase: crutch stance (tips
  on, feet off), foot stance (feet on, tips off) or double support.
- :func:`plots`: generalized coordinates (positions in m, angles in deg) and
  the six activations (solid; excitations dotted) over the gait cycle (percent
  of the cycle), with the end of crutch stance marked; several solutions
  overlaid.

PNG files are written atomically (temporary file in the same folder, then
rename).  Angles follow the model: counter-clockwise positive seen with x
forward to the right (trunk +: leaning backward; hip/shoulder +: flexion).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .atomic import replacing
from .solution import ANGLE_COORDS, CONTROL_NAMES, COORD_NAMES, Solution
from .state import interp

PHASE_COLOURS = {"crutch stance": "#1f5fbf", "foot stance": "#d9731a",
                 "double support": "#7a7a7a", "flight": "#2ca02c"}
SERIES_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
                  "#17becf", "#bcbd22")


def _as_solutions(solutions) -> list[Solution]:
    """Accept one solution, a path, or a sequence of either."""
    if isinstance(solutions, (Solution, str, os.PathLike)):
        solutions = [solutions]
    out = [s if isinstance(s, Solution) else Solution.load(s) for s in solutions]
    if not out:
        raise ValueError("no solutions to draw")
    return out


def _labels(solutions: list[Solution], labels) -> list[str]:
    if labels is not None:
        labels = [str(lbl) for lbl in labels]
        if len(labels) != len(solutions):
            raise ValueError(f"got {len(labels)} labels for {len(solutions)} solutions")
        return labels
    out = []
    for k, s in enumerate(solutions):
        name = Path(s.source).stem if s.source else f"solution {k + 1}"
        out.append(name)
    return out


def contact_kind(tip_on: bool, foot_on: bool) -> str:
    """Name of a contact state: crutch stance, foot stance, double support, flight."""
    if tip_on and foot_on:
        return "double support"
    if tip_on:
        return "crutch stance"
    if foot_on:
        return "foot stance"
    return "flight"


def crutch_stance_end(solution: Solution) -> float | None:
    """Time (s) at which the crutch tips leave the ground (end of crutch stance).

    The first phase boundary where the tips go from on to off; None if the
    tips never leave the ground.
    """
    c = solution.phase_contacts
    for k in range(len(c)):
        nxt = c[(k + 1) % len(c)]
        if c[k][0] and not nxt[0]:
            return float(solution.t[solution.phase_start_nodes[k + 1]])
    return None


def save_figure(fig, path) -> Path:
    """Write a matplotlib Figure as PNG atomically; returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: figures are written as PNG; give a name ending in .png")
    FigureCanvasAgg(fig)
    with replacing(path) as tmp:
        fig.savefig(tmp, format="png", dpi=fig.dpi)
    return path


# ---------------------------------------------------------------- kinematics

def stick_points(model, qpos: np.ndarray) -> dict[str, np.ndarray]:
    """(F, 2) x-z positions (m) of hip, shoulder, head, foot and crutch_tip.

    From ``mj_kinematics`` at each pose: sites hip, shoulder, foot,
    crutch_tip and the centre of the ``head`` geom (shoulder + 0.116 m up the
    trunk if the model has none).
    """
    import mujoco
    data = mujoco.MjData(model)
    sites = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n)
             for n in ("hip", "shoulder", "foot", "crutch_tip")}
    missing = [n for n, i in sites.items() if i < 0]
    if missing:
        raise ValueError(f"the model has no site(s) {missing}")
    head = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "head")
    qpos = np.atleast_2d(np.asarray(qpos, float))
    out = {n: np.zeros((qpos.shape[0], 2)) for n in (*sites, "head")}
    for k, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for n, i in sites.items():
            out[n][k] = data.site_xpos[i][[0, 2]]
        if head >= 0:
            out["head"][k] = data.geom_xpos[head][[0, 2]]
        else:
            axis = out["shoulder"][k] - out["hip"][k]
            out["head"][k] = out["shoulder"][k] + 0.23 * axis
    return out


def _head_radius(model) -> float:
    import mujoco
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "head")
    return float(model.geom_size[g, 0]) if g >= 0 else 0.09


# ---------------------------------------------------------------- strobe

def _strobe_row(s: Solution, m, n_poses: int, spread: float):
    """One strobe row: (solution, model, pose times (s), stick points
    {name: (n_poses, 2) x, z in m, moved forward by ``spread`` m per pose},
    contact kind of each pose)."""
    times = np.arange(n_poses) * s.cycle_time / n_poses
    pts = stick_points(m, interp(s.t, s.qpos, times))
    if spread:
        for v in pts.values():
            v[:, 0] += spread * np.arange(n_poses)
    kinds = [contact_kind(*s.phase_contacts[int(k)])
             for k in np.atleast_1d(s.phase_of_time(times))]
    return s, m, times, pts, kinds


def _draw_poses(ax, head_radius: float, pts: dict, kinds: list[str]) -> None:
    """The stick figures of one row: trunk, legs and arm-with-crutch as lines,
    the head a circle, coloured by contact kind, the later poses more opaque."""
    from matplotlib.patches import Circle
    n = len(kinds)
    for k in range(n):
        col = PHASE_COLOURS[kinds[k]]
        alpha = 0.55 + 0.45 * k / max(1, n - 1)
        seg = [("hip", "shoulder", 2.4), ("hip", "foot", 2.0), ("shoulder", "crutch_tip", 1.4)]
        for a, b, lw in seg:
            ax.plot([pts[a][k, 0], pts[b][k, 0]], [pts[a][k, 1], pts[b][k, 1]],
                    color=col, lw=lw, alpha=alpha, solid_capstyle="round")
        ax.add_patch(Circle(pts["head"][k], head_radius, fill=False, color=col, lw=1.2,
                            alpha=alpha))


def strobe(solutions, path, labels=None, n_poses: int = 12, spread: float = 0.0,
           models=None) -> Path:
    """Stick-figure strobe of one gait cycle per solution, one row each.

    Args:
        solutions: a Solution or a path, or a sequence of them.
        path: the PNG to write.
        labels: row titles (default: file names).
        n_poses: poses per cycle, at equal time steps from t = 0.
        spread: extra forward offset (m) added per pose, to separate
            overlapping figures (default 0: true positions).
        models: optional models to use instead of :func:`render.model_for`.

    Each pose: trunk hip-shoulder, head circle, legs hip-foot, arms+crutch
    shoulder-tip, coloured by contact phase (legend); ground at z = 0.
    Returns the path.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from . import render
    from .render.scene import _model_scale
    sols = _as_solutions(solutions)
    names = _labels(sols, labels)
    if not (isinstance(n_poses, (int, np.integer)) and n_poses >= 1):
        raise ValueError(f"n_poses must be a positive integer, got {n_poses!r}")
    models = list(models) if models is not None else [render.model_for(s) for s in sols]
    rows = [_strobe_row(s, m, n_poses, spread) for s, m in zip(sols, models)]
    xs = np.concatenate([np.concatenate([v[:, 0] for v in r[3].values()]) for r in rows])
    height = 2.1 * max(_model_scale(m) for m in models)
    row_in, margin_in = 2.6, 1.3                 # inches per row, side margins
    per_m = row_in / (height + 0.1)              # inches per metre (equal aspect)
    span = max(xs.max() - xs.min() + 0.4, (6.5 - margin_in) / per_m)
    mid = 0.5 * (xs.max() + xs.min())
    x0, x1 = mid - span / 2, mid + span / 2
    fig = Figure(figsize=(span * per_m + margin_in, row_in * len(rows) + 0.8), dpi=110)
    axes = fig.subplots(len(rows), 1, squeeze=False)[:, 0]
    for ax, (s, m, times, pts, kinds), name in zip(axes, rows, names):
        ax.axhline(0.0, color="k", lw=1.2)
        _draw_poses(ax, _head_radius(m), pts, kinds)
        ax.set_xlim(x0, x1)
        ax.set_ylim(-0.1, height)
        ax.set_aspect("equal")
        ax.set_ylabel("z (m)")
        ax.set_title(f"{name}: {s.speed:.2f} m/s, stride {s.stride_length:.2f} m, "
                     f"cycle {s.cycle_time:.2f} s, crutch stance "
                     f"{100 * s.crutch_stance_fraction:.0f}%", fontsize=9)
    axes[-1].set_xlabel("x (m), forward" + (f"; poses spread by {spread:g} m each"
                                            if spread else ""))
    used = sorted({k for r in rows for k in r[4]}, key=list(PHASE_COLOURS).index)
    fig.legend([Line2D([], [], color=PHASE_COLOURS[k], lw=2) for k in used], used,
               loc="upper center", fontsize=8, ncols=len(used), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / fig.get_figheight()))
    return save_figure(fig, path)


# ---------------------------------------------------------------- plots

def _panels() -> list[tuple[str, str, int | None, int | None]]:
    """(title, unit, coordinate index, activation index) of each panel."""
    out = []
    for i, c in enumerate(COORD_NAMES):
        out.append((c, "deg" if c in ANGLE_COORDS else "m", i, None))
    for j, m in enumerate(CONTROL_NAMES):
        out.append((m.replace("_", " "), "activation", None, j))
    return out


def plots(solutions, path, labels=None) -> Path:
    """Coordinates and activations over the gait cycle, solutions overlaid.

    Panels: root_x and root_z (m), trunk, hip and shoulder (deg), then the
    activations of the six actuators (0..1, solid) with their excitations
    (dotted).  x axis: percent of the gait cycle from crutch strike.  A
    dashed vertical line per solution marks the end of crutch stance.
    root_x is shown relative to its value at t = 0.  Returns the path.
    """
    from matplotlib.figure import Figure
    sols = _as_solutions(solutions)
    names = _labels(sols, labels)
    panels = _panels()
    ncols = 4
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(3.2 * ncols, 2.4 * nrows + 0.5), dpi=100)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, (title, unit, qi, ai) in zip(axes, panels):
        for k, s in enumerate(sols):
            col = SERIES_COLOURS[k % len(SERIES_COLOURS)]
            pct = 100.0 * s.t / s.cycle_time
            if qi is not None:
                y = s.qpos[:, qi] - (s.qpos[0, qi] if qi == 0 else 0.0)
                ax.plot(pct, np.degrees(y) if unit == "deg" else y, color=col, lw=1.5,
                        label=names[k])
            else:
                ax.plot(pct, s.act[:, ai], color=col, lw=1.5, label=names[k])
                ax.plot(pct, s.u[:, ai], color=col, lw=0.8, ls=":")
            end = crutch_stance_end(s)
            if end is not None:
                ax.axvline(100.0 * end / s.cycle_time, color=col, ls="--", lw=0.8, alpha=0.8)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel({"deg": "angle (deg)", "m": "position (m)"}.get(unit, "activation"),
                      fontsize=8)
        if ai is not None:
            ax.set_ylim(-0.03, 1.03)
        ax.set_xlim(0, 100)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels):]:
        ax.axis("off")
    for ax in axes[(nrows - 1) * ncols:]:
        ax.set_xlabel("gait cycle (%)", fontsize=8)
    handles, texts = axes[0].get_legend_handles_labels()
    spare = axes[len(panels)] if len(panels) < len(axes) else None
    where = spare if spare is not None else fig
    where.legend(handles, texts, loc="center", fontsize=8, frameon=False,
                 title="dashed: end of crutch stance\ndotted: excitation", title_fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)
