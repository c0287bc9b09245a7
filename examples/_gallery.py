"""Shared plumbing of the example gallery (not an example itself).

Every gallery script answers one question and writes one figure,
``docs/<name>.png`` by default.  ``--quick`` (or the environment variable
``CRUTCHGAIT_QUICK=1``) runs it at a reduced size, the one CI runs; ``--out DIR``
writes the figure (and any other output) elsewhere.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"


def arguments(doc: str, **extra) -> argparse.Namespace:
    """Parse ``--quick`` and ``--out`` (plus ``extra``: name -> add_argument kwargs)."""
    parser = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        default=os.environ.get("CRUTCHGAIT_QUICK", "") not in ("", "0"),
                        help="reduced size (what CI runs); also CRUTCHGAIT_QUICK=1")
    parser.add_argument("--out", type=Path, default=DOCS,
                        help="folder for the figure (default: docs/)")
    for name, kwargs in extra.items():
        parser.add_argument(f"--{name.replace('_', '-')}", **kwargs)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def quiet_optimizer():
    """An :class:`optimize.Optimizer` that prints nothing per iteration."""
    from optimize import Optimizer
    return Optimizer(print_every=0, printer=lambda s: None)


def base_options(reference: str, nodes: int):
    """The solve options of a shipped reference gait on a mesh of ``nodes``."""
    from crutchenv.references import reference_path
    from crutchenv.solution import Solution
    from optimize import SolveOptions
    ref = Solution.load(reference_path(reference))
    return ref, SolveOptions.from_dict(ref.options).replace(nodes=nodes)


def walk(optimizer, start, make, values, label: str) -> dict:
    """Solutions along ``values`` (a sorted list containing ``start``'s own value
    ``values[i0]``): warm-started outward from ``start`` in both directions, each
    step from its converged neighbour by branch-following continuation
    (:class:`optimize.paths.Continuation`, a failed step halved at most twice).  Returns {value: Solution or None}; a
    direction stops at its first failure (the rest stay None)."""
    from optimize.paths import Continuation
    path = Continuation(optimizer, lambda s: None)
    own = next(v for v in values if math.isclose(v, start[0]))
    out = {v: None for v in values}
    out[own] = start[1]
    i0 = values.index(own)
    for side in (values[i0 + 1:], values[:i0][::-1]):
        current, value = start[1], own
        for target in side:
            t0 = time.perf_counter()
            size = abs(target - value)   # one step, halved at most twice on failure
            trial = path.walk(current, make, value, target, label, (size, size, size / 4))
            ok = trial.success
            print(f"  {label} {target:g}: {trial.status} ({time.perf_counter() - t0:.1f} s"
                  f"{'' if ok else ', stop'})", flush=True)
            if not ok:
                break
            out[target], current, value = trial, trial, target
    return out


def gait_numbers(solution, model=None) -> dict:
    """Effort J (the objective, mean sum a^2), crutch-stance fraction and peak
    crutch-tip force (body weights) of a solved gait; NaN for None."""
    if solution is None:
        return {"effort": math.nan, "crutch_stance": math.nan, "peak_tip_bw": math.nan}
    from crutchenv.features import gait_features
    f = gait_features(solution, model)
    return {"effort": f["effort_J"], "crutch_stance": f["crutch_stance_fraction"],
            "peak_tip_bw": f["peak_tip_force_bw"]}


FEATURE_LABELS = {"effort": "effort J (mean sum a²)",
                  "crutch_stance": "crutch-stance fraction",
                  "peak_tip_bw": "peak crutch force (body weights)"}


def feature_figure(curves: dict, xlabel: str, title: str, path: Path):
    """Three panels (effort, crutch-stance fraction, peak crutch force) against
    x, one line per curve: ``curves[label] = (x values, [gait_numbers dicts])``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), constrained_layout=True)
    for label, (xs, rows) in curves.items():
        for ax, key in zip(axes, FEATURE_LABELS):
            ax.plot(xs, [r[key] for r in rows], "o-", label=label)
    for ax, key in zip(axes, FEATURE_LABELS):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(FEATURE_LABELS[key])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")
    return path


def table(curves: dict, xname: str) -> str:
    """The numbers of ``feature_figure`` as text."""
    lines = [f"{'curve':24s} {xname:>8s} {'J':>7s} {'crutch':>7s} {'tip BW':>7s}"]
    for label, (xs, rows) in curves.items():
        for x, r in zip(xs, rows):
            lines.append(f"{label:24s} {x:8.3f} {r['effort']:7.3f} {r['crutch_stance']:7.3f} "
                         f"{r['peak_tip_bw']:7.2f}")
    return "\n".join(lines)


def finite(values) -> np.ndarray:
    return np.asarray([v for v in values if np.isfinite(v)])
