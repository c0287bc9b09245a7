"""Benchmark: cost of the CasADi dynamics built from the MuJoCo model.

For the explicit form ``xdot(x, u)`` and the implicit form
``implicit_residual(x, qdd)`` of the reference model: the time to build the
function and its Jacobian (wrt all inputs), their size (SX instructions), and
the time to evaluate each at 100 collocation nodes at once (``.map(100)``),
the reference mesh size of docs/model.md sec. 9.1.

    python benchmarks/bench_dynamics.py [--repeat 200]
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from crutchenv.model import load_model
from optimize import model_functions

NODES = 100


def _best(fn, repeat: int) -> float:
    """Best wall time of ``fn()`` over ``repeat`` calls, s."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _jacobian(f: ca.Function) -> ca.Function:
    """Function (inputs of f) -> (Jacobian of f's output wrt all its inputs)."""
    args = [ca.SX.sym(f.name_in(k), f.size_in(k)) for k in range(f.n_in())]
    return ca.Function(f"{f.name()}_jac", args,
                       [ca.jacobian(f(*args), ca.vertcat(*args))], {"cse": True})


def bench(name: str, model, args, repeat: int) -> dict:
    """Build times (from a fresh model_functions, so the symbolic dynamics are
    included), sizes and map(NODES) evaluation times of one function."""
    t0 = time.perf_counter()
    f = getattr(model_functions(model), name)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    jac = _jacobian(f)
    t_jac = time.perf_counter() - t0
    fm, jm = f.map(NODES), jac.map(NODES)
    return {"name": name, "build_s": t_build, "jac_build_s": t_jac,
            "n_instr": f.n_instructions(), "jac_n_instr": jac.n_instructions(),
            "jac_shape": jac.size_out(0),
            "eval_s": _best(lambda: fm(*args), repeat),
            "jac_eval_s": _best(lambda: jm(*args), repeat)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200, help="timing repeats (best of)")
    opts = parser.parse_args()
    m = load_model()
    t0 = time.perf_counter()
    mf = model_functions(m)
    t_init = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    x = np.vstack([rng.uniform(-0.5, 0.5, (mf.nq, NODES)) + m.qpos0[:, None],
                   rng.normal(0, 1, (mf.nv, NODES)), rng.uniform(0, 1, (mf.na, NODES))])
    u = rng.uniform(0, 1, (mf.nu, NODES))
    qdd = rng.normal(0, 10, (mf.nv, NODES))
    rows = [bench("xdot", m, (x, u), opts.repeat),
            bench("implicit_residual", m, (x, qdd), opts.repeat)]
    print(f"model_functions(model): {1e3 * t_init:.1f} ms (checks, kinematics); "
          f"casadi {ca.__version__}, {NODES} nodes, best of {opts.repeat}; "
          f"build = the Function with its SX dynamics, jac = wrt all inputs")
    head = (f"{'function':<18} {'build ms':>9} {'jac build ms':>13} {'instr':>6} "
            f"{'jac instr':>9} {'jac shape':>10} {'eval us':>8} {'jac eval us':>12}")
    print(head)
    print("-" * len(head))
    for r in rows:
        shape = "x".join(map(str, r["jac_shape"]))
        print(f"{r['name']:<18} {1e3 * r['build_s']:>9.1f} {1e3 * r['jac_build_s']:>13.1f} "
              f"{r['n_instr']:>6} {r['jac_n_instr']:>9} {shape:>10} "
              f"{1e6 * r['eval_s']:>8.0f} {1e6 * r['jac_eval_s']:>12.0f}")


if __name__ == "__main__":
    main()
