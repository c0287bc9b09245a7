"""Faithfulness of the physics step: the model's default step (linearly
implicit BDF2 blended with the trapezoidal rule, 1 ms, inside mj_step, the
crutchgait.bdf2 plugin), the MJCF's
own implicitfast step (1 ms, the friction's slope handed to the integrator by
the contact plugin's helper actuators) and other settings against a converged
simulation.

For each shipped gait (``crutchenv/data/*.npz``):

- open loop: the gait's own excitations from its crutch strike for ``--window``
  seconds (0.3 s), ``crutchenv.replay`` at each setting, every sample of the
  coarse replay compared with the converged one (linear interpolation);
- closed loop: one whole cycle in ``CrutchGaitEnv`` under
  ``crutchenv.controller.GaitController`` (no reset noise), compared at the
  100 Hz control steps (positions, and the ground forces the environment
  reports).

The converged reference is semi-implicit Euler at 0.01 ms (``--reference-dt``):
0.005 ms changes it by < 0.03 mm / 0.02 deg in closed loop, whereas 0.05 ms
Euler (the former default) is *not* converged at a loaded crutch tip (its
friction mode, eigenvalue about -6e4 /s, is beyond explicit Euler's stability
there, and the tip's friction chatters).  Errors: hip position (root_x,
root_z) in mm, angles (trunk, hip, shoulder) in deg, ground forces as % of the
reference's peak |force| over the window, friction (Fx) and normal force (Fy)
apart: open loop the friction each coarse step applied (with the implicit
correction, ``crutchenv.contacts.StepFriction``) against the reference's mean
friction over that step, and the normal force at the samples; closed loop the
same, at the control steps: the environment's ``info`` friction (the one its last
step applied) against the converged run's mean over that step, and the normal
force at the samples.

Both runs start from the gait's state with its velocity moved half a step
back (``crutchenv.model.leapfrog_start``, in the replay and the environment's
reset).

    python benchmarks/bench_physics_step.py [--window 0.3] [--gaits low high ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from crutchenv import load_model, references
from crutchenv.contacts import StepFriction
from crutchenv.controller import GaitController
from crutchenv.env import CrutchGaitEnv
from crutchenv.replay import replay, replay_errors
from crutchenv.solution import Solution

SETTINGS = (("explicit Euler 0.05 ms", 5e-5, "Euler"),
            ("implicitfast 0.5 ms", 5e-4, "implicitfast"),
            ("implicitfast 1 ms (IMPLICITFAST)", 1e-3, "implicitfast"),
            ("implicitfast 2 ms", 2e-3, "implicitfast"),
            ("BDF2 1 ms (default)", 1e-3, "BDF2"))
SCALE = np.array([1e3, 1e3, *[180.0 / np.pi] * 3])     # m -> mm, rad -> deg


def open_loop_errors(solution: Solution, dt: float, integrator: str, ref, window: float):
    """Largest errors of a replay against the converged one ``ref`` over ``window`` s:
    (mm, deg, Fx %, Fy %) (``crutchenv.replay.replay_errors``)."""
    rep = replay(solution, dt=dt, integrator=integrator, stop_on_fall=False)
    model = load_model(solution.body, second_order=integrator == "BDF2")   # the one it stepped
    mm, deg, fx, fy = replay_errors(rep, ref, model, window)
    return mm, deg, 100 * fx, 100 * fy


class _FrictionLog(CrutchGaitEnv):
    """The environment, recording the friction (N, per contact site) that every
    ``mj_step`` applied (``StepFriction``), so the converged run gives the mean
    friction over any coarser step.  It runs the environment's own simulation
    step one physics step at a time (the extra ``mj_forward`` after each leaves
    the trajectory as it is)."""

    def _step_mujoco_simulation(self, ctrl, n_frames: int) -> None:
        if not hasattr(self, "log"):
            self.log, self._reader = [], StepFriction(self.model)
        for _ in range(n_frames):
            super()._step_mujoco_simulation(ctrl, 1)
            self.log.append(self._reader.read(self.model, self.data).copy())


def closed_loop(solution: Solution, controller: GaitController, physics: dict,
                env_class=CrutchGaitEnv):
    """One cycle under the controller: (qpos (K, 5), forces (K, 4), fell, env).
    The forces are the environment's ``info`` ones at the control steps: [Fx, Fy]
    of the foot, then of the crutch tip; Fx is the friction the last step applied."""
    env = env_class(solution.body, reference=solution, reset_noise_scale=0.0,
                    **physics)     # the body the gait was solved for (sci, ...)
    env.reset(seed=0)
    controller.reset()
    q, f, info = [env.data.qpos.copy()], [], env._get_reset_info()
    f.append(np.r_[info["grf_foot"], info["grf_crutch_tip"]])
    fell = False
    for _ in range(int(round(solution.cycle_time / env.dt))):
        _, _, terminated, _, info = env.step(controller.act(env))
        q.append(env.data.qpos.copy())
        f.append(np.r_[info["grf_foot"], info["grf_crutch_tip"]])
        if terminated:
            fell = True
            break
    return np.array(q), np.array(f), fell, env


def mean_friction(ref, step: float) -> np.ndarray:
    """The converged closed-loop run's friction (K, 2: foot, tip) at its control
    samples, averaged over the ``step`` s before each sample (the interval of a
    coarse run's last step, whose applied friction it is compared with); the
    first sample, a reset, keeps its own value."""
    _, f, _, env = ref
    log = np.asarray(env.log)                     # (K - 1) * frame_skip rows
    per = env.frame_skip
    k = max(1, int(round(step / env.model.opt.timestep)))
    ends = per * np.arange(1, len(f))
    out = f[:, ::2].copy()
    out[1:] = np.array([log[e - k:e].mean(axis=0) for e in ends])
    return out


def closed_loop_errors(run, ref, step: float):
    """(mm, deg, Fx %, Fy %, fell) of a closed-loop run of physics step ``step`` (s)
    against the converged run: positions at the control steps; friction against
    the converged run's mean over the same step; normal force at the samples."""
    q, f, fell, _ = run
    n = min(len(q), len(ref[0]))
    dq = np.abs(q[:n] - ref[0][:n]) * SCALE
    peak = np.abs(ref[1]).max()
    dfx = np.abs(f[:n, ::2] - mean_friction(ref, step)[:n]) / peak * 100
    dfy = np.abs(f[:n, 1::2] - ref[1][:n, 1::2]) / peak * 100
    return dq[:, :2].max(), dq[:, 2:].max(), dfx.max(), dfy.max(), fell


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=0.3, help="open-loop window (s)")
    parser.add_argument("--reference-dt", type=float, default=1e-5,
                        help="step of the converged Euler reference (s)")
    parser.add_argument("--gaits", nargs="*", default=list(references.NAMES),
                        help="shipped gaits (default: every one)")
    args = parser.parse_args()
    print(f"# reference: semi-implicit Euler at {args.reference_dt * 1e3:g} ms; open loop "
          f"{args.window:g} s from the crutch strike; closed loop one cycle, GaitController")
    print(f"{'gait':<11} {'setting':<28} {'open: mm':>8} {'deg':>6} {'Fx %':>6} {'Fy %':>6}"
          f" | {'closed: mm':>10} {'deg':>6} {'Fx %':>6} {'Fy %':>6}")
    for gait in args.gaits:
        t0 = time.perf_counter()
        sol = Solution.load(references.reference_path(gait))
        ref = replay(sol, dt=args.reference_dt, integrator="Euler", stop_on_fall=False)
        ctrl = GaitController(sol, dt=0.01)
        ref_closed = closed_loop(sol, ctrl, {"timestep": args.reference_dt,
                                             "integrator": "Euler"}, _FrictionLog)
        if ref_closed[2]:
            print(f"{gait:<11} the controller does not walk a cycle at the reference step")
        for label, dt, integrator in SETTINGS:
            ol = open_loop_errors(sol, dt, integrator, ref, args.window)
            cl = closed_loop_errors(closed_loop(sol, ctrl, {"timestep": dt,
                                                            "integrator": integrator}),
                                    ref_closed, dt)
            fell = " (falls)" if cl[4] else ""
            print(f"{gait:<11} {label:<28} {ol[0]:>8.2f} {ol[1]:>6.2f} {ol[2]:>6.1f} "
                  f"{ol[3]:>6.1f} | {cl[0]:>10.2f} {cl[1]:>6.2f} {cl[2]:>6.1f} {cl[3]:>6.1f}"
                  f"{fell}")
        print(f"# {gait}: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
