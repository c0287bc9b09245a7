"""What would the BDF2 step of ``bench_second_order_step.py`` cost in C, with
analytic derivatives?  A measured answer to the open half of issue 14's
closed-loop bound (README, "A second-order step, prototyped outside mj_step").

The prototype differentiates the ODE by finite differences: 16 model
evaluations more per 1 ms step.  The derivatives can instead come from the
CasADi model (``optimize.dynamics``, built from the compiled MuJoCo model):
``R_y``, the Jacobian of the implicit residual ``M qdd + c - tau`` in the state
at the step's ``qacc``, and ``D = d act_dot / d act``; with them the step is
two small solves (``bench_second_order_step.reduced_increment``; 6x6 and 5x5).
This script

1. generates C for those derivatives with CasADi and compiles it, with a
   small C harness doing the reduced BDF2 solve, with the project's compiler
   (``crutchenv.plugins.find_compiler``, ``-O2``);
2. checks the C step against the NumPy one at the ``low`` gait's knots;
3. times, per 1 ms step: the derivatives and the solve in C, ``mj_step`` of
   the shipped model (Python loop, ``nstep`` = one control step) and
   ``mj_forward`` (Python loop; the finite-difference route's unit);
4. measures CrutchGait-v0 and Walker2d-v5 steps/s interleaved in one process
   (as ``bench_env.py``) and *projects* CrutchGait-v0 with the extra work of
   the step added to every 1 ms step: ten per control step.

A projection, not a measured environment: the C step is not a plugin yet, and
the projection keeps the shipped implicitfast ``mj_step`` underneath (a BDF2
plugin would step under Euler and replace its result).  About 30 s.

    python benchmarks/bench_bdf2_cost.py [--rounds 20]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import gymnasium as gym
import mujoco
import numpy as np
from mujoco import rollout

import crutchenv  # noqa: F401  (registers CrutchGait-v0)
from bench_env import run_steps
from bench_second_order_step import STEP, ResidualDerivatives, reduced_increment
from crutchenv import references
from crutchenv.env import CrutchGaitEnv
from crutchenv.gains import NA
from crutchenv.model import full_controls
from crutchenv.plugins import find_compiler
from crutchenv.solution import Solution
from crutchenv.state import set_state

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <time.h>
#include "bdf2_derivatives.h"
#define NQ %(nq)d
#define NX %(nx)d
#define NA %(na)d
#define NU %(nu)d
#define H %(h).17g
/* one sample: first-step flag, y, previous y, F(y), qacc, u, M (row-major) */
#define SAMPLE (1 + 3 * NX + NQ + NU + NQ * NQ)

/* Gaussian elimination with partial pivoting: A (row-major n x n) x = b, in place. */
static void solve(int n, double* A, double* b) {
  for (int c = 0; c < n; c++) {
    int p = c;
    for (int r = c + 1; r < n; r++) if (fabs(A[r*n+c]) > fabs(A[p*n+c])) p = r;
    if (p != c) {
      for (int j = 0; j < n; j++) { double t = A[c*n+j]; A[c*n+j] = A[p*n+j]; A[p*n+j] = t; }
      double t = b[c]; b[c] = b[p]; b[p] = t;
    }
    for (int r = c + 1; r < n; r++) {
      double l = A[r*n+c] / A[c*n+c];
      for (int j = c; j < n; j++) A[r*n+j] -= l * A[c*n+j];
      b[r] -= l * b[c];
    }
  }
  for (int r = n - 1; r >= 0; r--) {
    double v = b[r];
    for (int j = r + 1; j < n; j++) v -= A[r*n+j] * b[j];
    b[r] = v / A[r*n+r];
  }
}

/* The derivatives (CasADi's output: column-major) at one sample. */
static void derivatives(const double* s, double* R, double* D) {
  const double* arg[3] = {s + 1, s + 1 + 3 * NX, s + 1 + 3 * NX + NQ};
  double* res[2] = {R, D};
  bdf2_derivatives(arg, res, 0, 0, 0);
}

/* The reduced BDF2 increment dy (README; reduced_increment in Python). */
static void increment(const double* s, const double* R, const double* D, double* dy) {
  const double *y = s + 1, *prev = y + NX, *f = prev + NX, *M = f + NX + NQ + NU;
  double g = s[0] ? H : 2.0 * H / 3.0, r[NX], A[NQ * NQ], b[NQ];
  for (int i = 0; i < NX; i++) r[i] = s[0] ? H * f[i] : (y[i] - prev[i]) / 3.0 + g * f[i];
  double Aa[NA * NA], da[NA];
  for (int i = 0; i < NA; i++) {
    da[i] = r[2 * NQ + i];
    for (int j = 0; j < NA; j++) Aa[i*NA+j] = (i == j) - g * D[i + NA * j];
  }
  solve(NA, Aa, da);
  for (int i = 0; i < NQ; i++) {
    b[i] = 0.0;
    for (int j = 0; j < NQ; j++) {
      double Rq = R[i + NQ * j], Rv = R[i + NQ * (NQ + j)];
      A[i*NQ+j] = M[i*NQ+j] + g * Rv + g * g * Rq;
      b[i] += M[i*NQ+j] * r[NQ + j] - g * Rq * r[j];
    }
    for (int j = 0; j < NA; j++) b[i] -= g * R[i + NQ * (2 * NQ + j)] * da[j];
  }
  solve(NQ, A, b);
  for (int i = 0; i < NQ; i++) { dy[i] = r[i] + g * b[i]; dy[NQ + i] = b[i]; }
  for (int i = 0; i < NA; i++) dy[2 * NQ + i] = da[i];
}

static double now(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(int argc, char** argv) {
  int n = atoi(argv[1]), repeat = atoi(argv[2]);
  double* s = malloc(sizeof(double) * n * SAMPLE);
  FILE* in = fopen(argv[3], "rb");
  if (fread(s, sizeof(double), n * SAMPLE, in) != (size_t)(n * SAMPLE)) return 2;
  static double R[NQ * NX], D[NA * NA], dy[NX];
  FILE* out = fopen(argv[4], "wb");
  for (int k = 0; k < n; k++) {
    derivatives(s + k * SAMPLE, R, D);
    increment(s + k * SAMPLE, R, D, dy);
    fwrite(dy, sizeof(double), NX, out);
  }
  fclose(out);
  double sink = 0.0, best_derivatives = 1e9, best_solve = 1e9;
  for (int trial = 0; trial < 5; trial++) {       /* best of five */
    double t0 = now();
    for (int i = 0; i < repeat; i++)
      for (int k = 0; k < n; k++) { derivatives(s + k * SAMPLE, R, D); sink += R[i %% (NQ * NX)]; }
    double t1 = now();
    for (int i = 0; i < repeat; i++)
      for (int k = 0; k < n; k++) { increment(s + k * SAMPLE, R, D, dy); sink += dy[i %% NX]; }
    double t2 = now();
    if (t1 - t0 < best_derivatives) best_derivatives = t1 - t0;
    if (t2 - t1 < best_solve) best_solve = t2 - t1;
  }
  printf("%%.6g %%.6g %%g\n", best_derivatives / (n * repeat), best_solve / (n * repeat), sink);
  return 0;
}
"""


def samples(gait: str = "low") -> tuple[np.ndarray, list[tuple], mujoco.MjModel]:
    """Every knot of a shipped gait as a harness sample (its predecessor as the
    step's previous state, the first knot a first step), with the same inputs
    for :func:`reduced_increment`, and the gait's model."""
    sol = Solution.load(references.reference_path(gait))
    env = CrutchGaitEnv(sol.body, reference=sol, timestep=STEP)
    m, d = env.model, env.data
    rows, cases = [], []
    for k, (x, u) in enumerate(zip(sol.x, sol.u)):
        set_state(d, x)
        d.ctrl[:NA] = u
        mujoco.mj_forward(m, d)
        f = np.concatenate([d.qvel, d.qacc, d.act_dot])
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        previous = None if k == 0 else sol.x[k - 1]
        rows.append(np.concatenate([[float(k == 0)], x, x if k == 0 else previous, f,
                                    d.qacc, u, M.ravel()]))
        cases.append((x, previous, f, d.qacc.copy(), u, M))
    env.close()
    return np.array(rows), cases, m


def numpy_step(derivatives, model, x, previous, f, qacc, u, M) -> np.ndarray:
    """:func:`reduced_increment` at one sample, the derivatives from CasADi."""
    R, D = derivatives(x, qacc, u)
    return reduced_increment(x, previous, f, R, M, D, model.nq, model.nv)


def compile_harness(derivatives: ResidualDerivatives, model, folder: Path) -> Path:
    """The generated derivatives and the harness, compiled into ``folder``."""
    generator = ca.CodeGenerator("bdf2_derivatives.c", {"with_header": True})
    generator.add(derivatives.function)
    generator.generate(f"{folder}/")
    source = folder / "harness.c"
    source.write_text(HARNESS % dict(nq=model.nq, nx=model.nq + model.nv + model.na,
                                     na=model.na, nu=NA, h=STEP))
    exe = folder / "harness"
    built = subprocess.run([find_compiler(), "-O2", "-std=c11", "-o", str(exe), str(source),
                            str(folder / "bdf2_derivatives.c"), "-lm"],
                           capture_output=True, text=True)
    if built.returncode != 0:
        raise SystemExit(f"compiling the harness failed:\n{built.stderr}")
    return exe


def c_step(exe: Path, rows: np.ndarray, folder: Path, repeat: int) -> tuple:
    """(dy of every sample, derivatives s, solve s) from the harness."""
    rows.astype(np.float64).tofile(folder / "in.bin")
    out = subprocess.run([str(exe), str(len(rows)), str(repeat), str(folder / "in.bin"),
                          str(folder / "out.bin")], check=True, capture_output=True, text=True)
    t_derivatives, t_solve, _ = map(float, out.stdout.split())
    dy = np.fromfile(folder / "out.bin").reshape(len(rows), -1)
    return dy, t_derivatives, t_solve


def per_call(function, n: int) -> float:
    """Best of five: wall s per call of ``function`` run ``n`` times."""
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            function()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def step_times(integrators=("implicitfast", "Euler"), batches: int = 400,
               trials: int = 9) -> list[float]:
    """Wall s per 1 ms ``mj_step`` of the shipped model under each integrator:
    ``mujoco.rollout`` (a C loop) of ``batches`` control steps from the
    keyframe, excitations 0.3; the integrators alternate, best of ``trials``."""
    runs = []
    for integrator in integrators:
        m = crutchenv.load_model()
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, 0)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        frames = max(1, round(0.01 / m.opt.timestep))
        control = full_controls(m, np.full((batches, frames, NA), 0.3))
        runs.append((m, d, np.repeat(state[None], batches, axis=0), control))
    best = [np.inf] * len(runs)
    for _ in range(trials):
        for i, (m, d, initial, control) in enumerate(runs):
            t0 = time.perf_counter()
            rollout.rollout(m, d, initial, control)
            best[i] = min(best[i], (time.perf_counter() - t0) / control[..., 0].size)
    return best


def forward_time() -> float:
    """Wall s per ``mj_forward`` of the shipped model (a Python loop)."""
    m = crutchenv.load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    return per_call(lambda: mujoco.mj_forward(m, d), 4000)


def environment_rates(rounds: int, per_round: int = 500) -> dict[str, float]:
    """Steps/s of CrutchGait-v0 and Walker2d-v5, interleaved (``bench_env.py``)."""
    envs = {name: gym.make(name) for name in ("CrutchGait-v0", "Walker2d-v5")}
    for k, env in enumerate(envs.values()):
        env.reset(seed=k)
        env.action_space.seed(k)
        run_steps(env, 200)
    wall = {name: 0.0 for name in envs}
    for _ in range(rounds):
        for name, env in envs.items():
            wall[name] += run_steps(env, per_round)
    for env in envs.values():
        env.close()
    return {name: rounds * per_round / w for name, w in wall.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20, help="interleaved rounds of 500")
    args = parser.parse_args()
    rows, cases, model = samples()
    derivatives = ResidualDerivatives(model)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        exe = compile_harness(derivatives, model, folder)
        dy_c, t_derivatives, t_solve = c_step(exe, rows, folder, repeat=100)
    dy = np.array([numpy_step(derivatives, model, *case) for case in cases])
    agreement = np.abs(dy_c - dy).max() / np.abs(dy).max()
    (t_step, t_euler), t_forward = step_times(), forward_time()
    frames = max(1, round(0.01 / crutchenv.load_model().opt.timestep))
    extra = t_derivatives + t_solve
    rates = environment_rates(args.rounds)
    crutch, walker = rates["CrutchGait-v0"], rates["Walker2d-v5"]

    def projected(extra_per_step: float) -> float:
        return 1.0 / (1.0 / crutch + frames * extra_per_step)

    print(f"# the C step against NumPy's at the {len(rows)} knots of `low`: "
          f"max |dy| difference {agreement:.1e} of the largest |dy|")
    print(f"{'per 1 ms step (us)':<44} {'':>8}")
    print(f"{'analytic derivatives R_y, D (generated C)':<44} {t_derivatives * 1e6:>8.2f}")
    print(f"{'reduced BDF2 solve, 6x6 and 5x5 (C)':<44} {t_solve * 1e6:>8.2f}")
    print(f"{'mj_step, shipped model (implicitfast)':<44} {t_step * 1e6:>8.2f}")
    print(f"{'mj_step under Euler (a BDF2 plugin steps it)':<44} {t_euler * 1e6:>8.2f}")
    print(f"{'mj_forward (Python loop)':<44} {t_forward * 1e6:>8.2f}")
    print(f"{'finite differences: 16 x mj_forward':<44} {16 * t_forward * 1e6:>8.2f}")
    print(f"{'environment steps/s':<44} {'':>8}")
    print(f"{'Walker2d-v5 (measured)':<44} {walker:>8.0f}")
    print(f"{'CrutchGait-v0, default step (measured)':<44} {crutch:>8.0f}   "
          f"{crutch / walker:.2f}x")
    for label, cost in (("analytic BDF2", t_euler - t_step + extra),
                        ("finite-difference BDF2", t_euler - t_step + 16 * t_forward)):
        rate = projected(cost)
        print(f"{'CrutchGait-v0, ' + label + ' (projected)':<44} {rate:>8.0f}   "
              f"{rate / walker:.2f}x (target >= 1.5x)")


if __name__ == "__main__":
    main()
