"""Cost of the crutchgait C plugins per MuJoCo step.

Times ``mj_step`` (RK4, dt 1 ms) of the crutch-gait model with its plugins
(Hill muscles, shoulder torque surfaces, contact law, passive joint moments)
against the same skeleton driven by MuJoCo's built-in actuators, built with
MjSpec from the same MJCF: every plugin actuator becomes a ``motor``-like
actuator with a first-order ``filter`` activation (tau = Tact, gain = Fmax or
1 N m), the plugin instances are removed, the passive joint moments become
joint stiffness/damping, and the ground is MuJoCo's native contact (foot and tip
spheres on the floor) or none.  Target: the plugins add at most 50 %
(checked against the cheaper baseline, the motors without contact).

Usage:  python benchmarks/bench_plugins.py [--steps 2000] [--repeats 10]
"""

from __future__ import annotations

import argparse
import platform
import time

import mujoco
import numpy as np

import crutchenv


def motor_spec(contact: str) -> mujoco.MjSpec:
    """The crutch-gait skeleton with built-in actuators and no plugins.

    contact: "native" (MuJoCo collisions of the foot/tip spheres with the floor)
    or "none".
    """
    spec = crutchenv.load_spec()
    reference = crutchenv.load_model()
    params = {name: crutchenv.model.actuator_parameters(reference, name)
              for name in crutchenv.ACTUATORS}
    for act in spec.actuators:
        p = params[act.name]
        act.plugin.active = False
        act.dyntype = mujoco.mjtDyn.mjDYN_FILTER
        act.dynprm = np.r_[p["tact"], np.zeros(len(act.dynprm) - 1)]
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.gainprm = np.r_[p.get("fmax", 100.0), np.zeros(len(act.gainprm) - 1)]
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        act.biasprm = np.zeros(len(act.biasprm))
    for body in spec.bodies:
        body.plugin.active = False
    for plugin in list(spec.plugins):
        spec.delete(plugin)
    passive = crutchenv.model.joint_passive_parameters(reference)
    for j, joint in enumerate(passive["joints"]):
        jnt = spec.joint(joint)
        jnt.stiffness = np.r_[passive["k1"][j], np.zeros(len(jnt.stiffness) - 1)]
        jnt.damping = np.r_[passive["b"][j], np.zeros(len(jnt.damping) - 1)]
    if contact == "native":
        for name in ("floor", "foot_geom", "tip_geom"):
            spec.geom(name).contype = spec.geom(name).conaffinity = 1
    return spec


def time_per_step(m: mujoco.MjModel, steps: int, repeats: int, ctrl: float) -> float:
    """Best of `repeats` runs of `steps` mj_steps from the `stand` keyframe, in
    microseconds per step."""
    d = mujoco.MjData(m)
    best = np.inf
    for _ in range(repeats):
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.ctrl[:] = ctrl
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=steps)
        best = min(best, time.perf_counter() - t0)
        if not np.all(np.isfinite(d.qpos)):
            raise RuntimeError("the simulation diverged")
    return 1e6 * best / steps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per run (default 2000)")
    parser.add_argument("--repeats", type=int, default=10, help="runs, best kept (default 10)")
    parser.add_argument("--ctrl", type=float, default=0.2, help="constant excitation 0..1")
    args = parser.parse_args()

    models = {
        "plugins (contact plugin)": crutchenv.load_model(),
        "plugins, contact='none'": crutchenv.load_model(contact="none"),
        "motors, native contact": motor_spec("native").compile(),
        "motors, no contact": motor_spec("none").compile(),
    }
    for m in models.values():   # warm up caches and the CPU clock
        time_per_step(m, args.steps, 1, args.ctrl)
    times = {name: time_per_step(m, args.steps, args.repeats, args.ctrl)
             for name, m in models.items()}

    print(f"mj_step, RK4 dt {models['plugins (contact plugin)'].opt.timestep * 1e3:g} ms, "
          f"{args.steps} steps x best of {args.repeats} from 'stand', ctrl {args.ctrl}; "
          f"mujoco {mujoco.__version__}, {platform.processor() or platform.machine()}")
    plugin_time = times["plugins (contact plugin)"]
    print(f"{'model':28s} {'us/step':>8s} {'plugins/this':>12s}")
    for name, t in times.items():
        print(f"{name:28s} {t:8.2f} {plugin_time / t:12.2f}")
    worst = max(plugin_time / times["motors, native contact"],
                plugin_time / times["motors, no contact"])
    verdict = "OK" if worst <= 1.5 else "OVER TARGET"
    print(f"plugins cost at most {worst:.2f} x the built-in motors "
          f"(target <= 1.50: {verdict})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
