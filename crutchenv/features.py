"""Gait features of a solution: the numbers a comparison table needs.

Timing and ranges come from the solution's nodes; contact forces from MuJoCo
(the contact plugin evaluated at the nodes' states), so they are the forces
the replay sees.  Units: s, m, m/s, deg, N, and forces also in body weights.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .model import ACTUATORS, SITES, load_model
from .contacts import contact_outputs, site_velocities
from .solution import Solution


CONTACT_SITES = SITES
LOADED_N = 50.0    # N: a contact point carrying more than this is loaded
SKATING_M = 0.01   # m per cycle: a point sliding more than this while loaded skates


def node_forces(solution: Solution, model: mujoco.MjModel,
                velocities: bool = False) -> dict[str, np.ndarray]:
    """Ground reaction forces (N) at the nodes: ``foot`` and ``crutch_tip``, (N, 2) [Fx, Fy].

    With ``velocities``, also ``foot_velocity`` and ``crutch_tip_velocity``:
    the points' horizontal velocity (m/s, forward +), (N,).
    """
    forces = contact_outputs(model, solution.x, solution.u)
    result = {site: forces[f"grf_{site}"] for site in CONTACT_SITES}
    if velocities:
        result.update({f"{k}_velocity": v for k, v in site_velocities(model, solution.x).items()})
    return result


def sliding(solution: Solution, forces: dict[str, np.ndarray]) -> dict:
    """How much each contact point slides (the smooth friction law needs some slip
    to make any friction force, and lets a loaded point skate).

    ``friction_work_J``: energy the friction force dissipates over the cycle,
    integral of |Fx vx| dt (J).  ``loaded_slide_m``: distance the point slides
    while it carries more than LOADED_N newtons (m per cycle, trapezoid over the
    nodes).  ``skating``: the points whose loaded slide exceeds SKATING_M.
    """
    t = solution.t
    work, slide = {}, {}
    for site in CONTACT_SITES:
        fx, fy = forces[site][:, 0], forces[site][:, 1]
        vx = forces[f"{site}_velocity"]
        work[site] = float(np.trapezoid(np.abs(fx * vx), t))
        slide[site] = float(np.trapezoid(np.abs(vx) * (fy > LOADED_N), t))
    return {"friction_work_J": work, "loaded_slide_m": slide,
            "skating": [s for s in CONTACT_SITES if slide[s] > SKATING_M]}


def solution_sliding(solution: Solution, model: mujoco.MjModel | None = None) -> dict:
    """:func:`sliding` of a solution, forces evaluated at its nodes in MuJoCo."""
    model = model if model is not None else load_model(solution.body)
    return sliding(solution, node_forces(solution, model, velocities=True))


def _range_deg(values: np.ndarray) -> list[float]:
    return [float(np.degrees(values.min())), float(np.degrees(values.max()))]


def gait_features(solution: Solution, model: mujoco.MjModel | None = None) -> dict:
    """Scalar features of one gait cycle (JSON-serializable)."""
    model = model if model is not None else load_model(solution.body)
    weight = float(np.sum(model.body_mass) * np.linalg.norm(model.opt.gravity))
    forces = node_forces(solution, model, velocities=True)
    durations = dict(zip(solution.phase_names, solution.phase_durations.tolist()))
    double_support = {k: v for k, v in durations.items() if k.startswith("double_support")}
    # time-mean activation (trapezoid over the nodes)
    t = solution.t
    mean_act = np.trapezoid(solution.act, t, axis=0) / t[-1]
    return {
        "sci": solution.options.get("sci"),
        "hip_strength": solution.options.get("hip_strength"),
        "status": solution.status,
        "speed_m_s": solution.speed,
        "cycle_time_s": solution.cycle_time,
        "stride_m": solution.stride_length,
        "crutch_stance_fraction": solution.crutch_stance_fraction,
        "double_support_s": double_support,
        "phase_durations_s": durations,
        "trunk_range_deg": _range_deg(solution.qpos[:, 2]),
        "hip_range_deg": _range_deg(solution.qpos[:, 3]),
        "shoulder_range_deg": _range_deg(solution.qpos[:, 4]),
        "peak_activation": dict(zip(ACTUATORS, solution.act.max(axis=0).tolist())),
        "mean_activation": dict(zip(ACTUATORS, mean_act.tolist())),
        "peak_foot_force_N": float(forces["foot"][:, 1].max()),
        "peak_tip_force_N": float(forces["crutch_tip"][:, 1].max()),
        "peak_foot_force_bw": float(forces["foot"][:, 1].max() / weight),
        "peak_tip_force_bw": float(forces["crutch_tip"][:, 1].max() / weight),
        **sliding(solution, forces),
        "effort_J": solution.objective,
    }


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, list) and len(value) == 2 and all(isinstance(v, float) for v in value):
        return f"{value[0]:.1f} .. {value[1]:.1f}"
    return str(value)


def feature_rows(features: list[dict]) -> list[tuple[str, list[str]]]:
    """Flatten features into (row label, one cell per solution) rows."""
    rows: list[tuple[str, list[str]]] = []
    for key in features[0]:
        values = [f.get(key) for f in features]
        if isinstance(values[0], dict):
            names = sorted({n for v in values if isinstance(v, dict) for n in v})
            for n in names:
                rows.append((f"{key}.{n}", [_fmt(v.get(n)) if isinstance(v, dict) else "-"
                                            for v in values]))
        else:
            rows.append((key, [_fmt(v) for v in values]))
    return rows


def format_table(features: list[dict], labels: list[str]) -> str:
    """A plain-text table, one column per solution."""
    rows = feature_rows(features)
    w0 = max(len(r[0]) for r in rows)
    widths = [max(len(labels[i]), *(len(r[1][i]) for r in rows)) for i in range(len(labels))]
    lines = ["  ".join([" " * w0] + [l.rjust(w) for l, w in zip(labels, widths)])]
    for label, cells in rows:
        lines.append("  ".join([label.ljust(w0)] + [c.rjust(w) for c, w in zip(cells, widths)]))
    return "\n".join(lines)
