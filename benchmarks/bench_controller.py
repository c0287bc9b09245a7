"""Benchmark: the controller's gain synthesis and its cost per control step,
and the library routines that could replace its two hand-written numerical ones.

For every gait in ``crutchenv/data/*.npz`` (or the files named) it prints the
wall time of a cold :func:`crutchenv.gains.compute_gains` (no cache; best of
``--repeat``) and, walking the gait for 3 cycles at the environment's default
physics (printed; no noise; of ``--repeat`` walks the one with the fastest
``act``), the wall time per control step of ``GaitController.act`` and of
``env.step``, and of the box QP within ``act`` (per call, with the share of
calls whose unconstrained step already lies in 0..1).

With scipy installed (it is not a dependency) it also compares, on the
matrices and problems of the gait walked longest (``low``: all 3 cycles):

- ``crutchenv.gains.expm`` against ``scipy.linalg.expm``: the largest entry
  error (relative to the largest entry) of each against a long-double Taylor
  series with scaling and squaring, the time per call, and the gains computed
  with scipy's (their relative change, the synthesis time);
- ``crutchenv.gains.box_qp`` against ``scipy.optimize.lsq_linear`` (method
  ``bvls``, the QP as a bounded least squares through the Cholesky factor of
  S): the largest difference of the solutions and the time per call.

    python benchmarks/bench_controller.py [--repeat 2] [SOLUTION.npz ...]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

from crutchenv import controller as ctl
from crutchenv import gains as gn
from crutchenv.env import DEFAULT_PHYSICS, CrutchGaitEnv
from crutchenv.references import data_dir
from crutchenv.solution import Solution


def cold_synthesis(solution: Solution, repeat: int) -> tuple[float, gn.Gains]:
    """Best wall time (s) of compute_gains with both caches empty, and the gains."""
    best = np.inf
    for _ in range(repeat):
        gn.clear_cache()
        t0 = time.perf_counter()
        gains = gn.compute_gains(solution)
        best = min(best, time.perf_counter() - t0)
    gn.clear_cache()
    return best, gains


def per_step(solution: Solution, cycles: int = 3) -> dict:
    """Wall time per control step of act() and env.step, and of the box QP in act()."""
    controller = ctl.GaitController(solution)
    env = CrutchGaitEnv(reference=solution, reset_noise_scale=0.0, **DEFAULT_PHYSICS)
    qp = ctl.box_qp
    calls: list = []
    qp_time = [0.0]

    def timed_qp(S, v0, lo, hi):
        t0 = time.perf_counter()
        v = qp(S, v0, lo, hi)
        qp_time[0] += time.perf_counter() - t0
        calls.append((S.copy(), v0.copy(), lo.copy(), hi.copy()))
        return v

    env.reset(seed=0)
    controller.reset()
    t_act = t_step = 0.0
    n = 0
    ctl.box_qp = timed_qp
    try:
        for _ in range(int(round(cycles * solution.cycle_time / env.dt))):
            t0 = time.perf_counter()
            u = controller.act(env)
            t1 = time.perf_counter()
            _, _, terminated, _, _ = env.step(u)
            t_act += t1 - t0
            t_step += time.perf_counter() - t1
            n += 1
            if terminated:
                break
    finally:
        ctl.box_qp = qp
    inside = sum(bool(np.all((lo <= v0) & (v0 <= hi))) for _, v0, lo, hi in calls)
    return dict(steps=n, act_us=1e6 * t_act / n, step_us=1e6 * t_step / n,
                qp_us=1e6 * qp_time[0] / max(1, len(calls)), inside=inside / max(1, len(calls)),
                calls=calls)


def _expm_reference(a: np.ndarray) -> np.ndarray:
    """exp(a) in long double: Taylor series (40 terms) at 1-norm <= 1/8, squared back."""
    a = a.astype(np.longdouble)
    norm = float(np.abs(a).sum(axis=0).max())
    n_sq = max(0, int(np.ceil(np.log2(norm / 0.125)))) if norm > 0.125 else 0
    x = a / np.longdouble(2.0) ** n_sq
    out = np.eye(len(a), dtype=np.longdouble)
    term = out.copy()
    for k in range(1, 40):
        term = term @ x / k
        out = out + term
    for _ in range(n_sq):
        out = out @ out
    return out


def _per_call_us(f, args: list, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for a in args:
            f(*a)
        best = min(best, (time.perf_counter() - t0) / len(args))
    return 1e6 * best


def compare_libraries(solution: Solution, calls: list, repeat: int) -> None:
    """The hand-written expm and box_qp against scipy's, on this gait's inputs."""
    try:
        import scipy
        import scipy.linalg
        import scipy.optimize
    except ImportError:
        print("scipy not installed: library comparison skipped")
        return
    print(f"scipy {scipy.__version__} (OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}):")
    hand_expm = gn.expm
    inputs: list = []

    def recording(a):
        inputs.append(a.copy())
        return hand_expm(a)

    gn.expm = recording
    try:
        t_hand, g_hand = cold_synthesis(solution, 1)
        gn.expm = scipy.linalg.expm
        t_scipy, g_scipy = cold_synthesis(solution, repeat)
        gn.expm = hand_expm
        t_hand = min(t_hand, cold_synthesis(solution, repeat)[0])
    finally:
        gn.expm = hand_expm
    norms = [float(np.abs(a).sum(axis=0).max()) for a in inputs]
    errors = {"hand-written": [], "scipy": []}
    for a in inputs[::5]:
        ref = _expm_reference(a)
        scale = float(np.abs(ref).max())
        errors["hand-written"].append(float(np.abs(hand_expm(a) - ref).max()) / scale)
        errors["scipy"].append(float(np.abs(scipy.linalg.expm(a) - ref).max()) / scale)
    print(f"  expm: {len(inputs)} matrices {inputs[0].shape}, 1-norm {min(norms):.0f}-"
          f"{max(norms):.0f}; error vs long double (max over {len(errors['scipy'])}): "
          + ", ".join(f"{k} {max(v):.1e}" for k, v in errors.items())
          + f"; per call: hand-written {_per_call_us(hand_expm, [(a,) for a in inputs]):.0f} us"
          f", scipy {_per_call_us(scipy.linalg.expm, [(a,) for a in inputs]):.0f} us")

    def rel(a, b):
        return float(np.abs(a - b).max() / np.abs(a).max())

    print(f"  gains with scipy's expm: K changes by {rel(g_hand.K, g_scipy.K):.1e} relative, "
          f"closed-loop rho {g_hand.closed_loop_rho:.6g} / {g_scipy.closed_loop_rho:.6g}; "
          f"synthesis {t_hand:.2f} s hand-written, {t_scipy:.2f} s scipy")

    def bvls(S, v0, lo, hi):
        A = np.linalg.cholesky(S).T          # (v - v0)' S (v - v0) = |A v - A v0|^2
        return scipy.optimize.lsq_linear(A, A @ v0, bounds=(lo, hi), method="bvls").x

    inside = [c for c in calls if np.all((c[2] <= c[1]) & (c[1] <= c[3]))]
    active = [c for c in calls if not np.all((c[2] <= c[1]) & (c[1] <= c[3]))]
    diff = max(float(np.abs(gn.box_qp(*c) - bvls(*c)).max()) for c in calls)
    rows = [(label, cs) for label, cs in (("inside the box", inside), ("bound active", active))
            if cs]
    print(f"  box QP: {len(calls)} calls of the walk, largest |box_qp - bvls| {diff:.1e}; per "
          "call " + ", ".join(f"{label} ({len(cs)}): box_qp {_per_call_us(gn.box_qp, cs):.1f} us"
                              f", bvls {_per_call_us(bvls, cs):.1f} us" for label, cs in rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("solutions", type=Path, nargs="*")
    parser.add_argument("--repeat", type=int, default=2, help="cold syntheses and walks per gait")
    args = parser.parse_args()
    paths = args.solutions or sorted(data_dir().glob("*.npz"))
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}; mujoco {mujoco.__version__}; physics "
          f"{DEFAULT_PHYSICS}")
    longest = None
    for path in paths:
        solution = Solution.load(path)
        wall, gains = cold_synthesis(solution, args.repeat)
        walks = [per_step(solution) for _ in range(args.repeat)]
        r = min(walks, key=lambda w: w["act_us"])
        if longest is None or len(r["calls"]) > len(longest[1]):
            longest = (solution, r["calls"])
        print(f"{path.name}: synthesis {wall:.2f} s cold ({len(gains.t)} knots, "
              f"{gains.info['clearance_passes']} clearance passes); act {r['act_us']:.0f} us "
              f"per step (box QP {r['qp_us']:.1f} us, step inside the box {r['inside']:.0%}), "
              f"env.step {r['step_us']:.0f} us ({r['steps']} steps)")
    compare_libraries(*longest, args.repeat)


if __name__ == "__main__":
    main()
