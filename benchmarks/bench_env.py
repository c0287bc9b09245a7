"""Benchmark: environment steps per second of CrutchGait-v0 against Walker2d-v5.

Both environments come from ``gymnasium.make`` (with its default wrappers) and
take random actions (``action_space.sample()``, seeded), resetting on
termination or truncation; the sampling time is included, as for any agent.
To be fair on a shared machine, they run interleaved in rounds (default 20
rounds of 500 steps each: 10,000 steps per environment); besides the ratio of
the total rates, the median of the per-round ratios (each of two runs a few
tenths of a second apart) is printed, which a burst of other load in one round
moves little.  The default
CrutchGait-v0 steps at 1 ms with BDF2 inside mj_step (10 steps per 10 ms
control step, the crutchgait.bdf2 plugin; see the simulation paragraph of
crutchenv/env.py); further rows run IMPLICITFAST_PHYSICS (the MJCF's own 1 ms
implicitfast, the default before BDF2, the friction implicit through the
contact plugin's helpers), FAST_PHYSICS (2 ms implicitfast) and, on a fifth of
the steps, ACCURATE_PHYSICS (0.05 ms semi-implicit Euler, 200 steps per
control step).  Also
printed: the simulated time per wall second and the raw simulation speed of
the crutch-gait model (``mj_step`` alone at the model's step, random
excitations held for one 10 ms control step).  Target: CrutchGait-v0 at least
1.5x the steps per second of Walker2d-v5 (a ratio measured in one process).

    python benchmarks/bench_env.py [--steps 10000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import mujoco
import numpy as np

import crutchenv  # noqa: F401  (registers CrutchGait-v0)
from crutchenv.env import ACCURATE_PHYSICS, FAST_PHYSICS, IMPLICITFAST_PHYSICS

TARGET = 1.5
# (label, id, make kwargs, share of the steps): the default CrutchGait-v0 (100 Hz
# control, 10 BDF2 steps of 1 ms), Walker2d-v5 (125 Hz), the MJCF's own step (10
# implicitfast steps of 1 ms), the fast setting (5 implicitfast steps of 2 ms) and
# 200 Euler steps of 0.05 ms (a fifth of the steps)
ENVS = (("CrutchGait-v0", "CrutchGait-v0", {}, 1.0),
        ("Walker2d-v5", "Walker2d-v5", {}, 1.0),
        ("CrutchGait implicit", "CrutchGait-v0", dict(IMPLICITFAST_PHYSICS), 1.0),
        ("CrutchGait fast", "CrutchGait-v0", dict(FAST_PHYSICS), 1.0),
        ("CrutchGait 0.05ms", "CrutchGait-v0", dict(ACCURATE_PHYSICS), 0.2))


def run_steps(env: gym.Env, n: int) -> float:
    """Wall time (s) of n random steps, resetting on episode end."""
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - t0


def raw_simulation_speed(n_control: int) -> float:
    """Simulated seconds per wall second of mj_step alone on the crutch-gait model."""
    m = crutchenv.load_model()
    frame_skip = max(1, round(0.01 / m.opt.timestep))       # one 10 ms control step
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    rng = np.random.default_rng(0)
    ctrls = rng.uniform(0.0, 1.0, (n_control, crutchenv.model.n_excitations(m)))
    t0 = time.perf_counter()
    for u in ctrls:
        d.ctrl[:len(u)] = u          # the excitations; the plugin sets the helpers
        mujoco.mj_step(m, d, nstep=frame_skip)
        if not 0.5 < d.qpos[1] < 1.5:
            mujoco.mj_resetDataKeyframe(m, d, 0)
    wall = time.perf_counter() - t0
    return n_control * frame_skip * m.opt.timestep / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000, help="steps per environment")
    parser.add_argument("--rounds", type=int, default=20, help="interleaved rounds")
    args = parser.parse_args()
    per_round = max(1, args.steps // args.rounds)

    envs = {label: gym.make(env_id, **kw) for label, env_id, kw, _ in ENVS}
    share = {label: f for label, _, _, f in ENVS}
    for k, env in enumerate(envs.values()):
        env.reset(seed=k)
        env.action_space.seed(k)
        run_steps(env, 200)                      # warm-up
    wall = {name: [] for name in envs}
    n_round = {name: max(1, int(per_round * share[name])) for name in envs}
    for _ in range(args.rounds):
        for name, env in envs.items():
            wall[name].append(run_steps(env, n_round[name]))

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}; mujoco {mujoco.__version__}, "
          f"gymnasium {gym.__version__}; {args.rounds} x {per_round} steps each")
    print(f"{'environment':<20} {'steps/s':>9} {'best round':>11} {'dt (s)':>7} "
          f"{'sim s / wall s':>15}")
    rate = {}
    for name, env in envs.items():
        total = sum(wall[name])
        rate[name] = args.rounds * n_round[name] / total
        best = n_round[name] / min(wall[name])
        dt = env.unwrapped.dt
        print(f"{name:<20} {rate[name]:>9.0f} {best:>11.0f} {dt:>7.3f} "
              f"{rate[name] * dt:>15.1f}")
    raw = raw_simulation_speed(per_round)
    h = crutchenv.load_model().opt.timestep
    print(f"raw mj_step of the crutch-gait model ({h * 1000:g} ms steps): {raw:.1f} "
          f"simulated s per wall s")
    for label in (ENVS[0][0], *(e[0] for e in ENVS[2:])):
        ratio = rate[label] / rate["Walker2d-v5"]
        verdict = "meets" if ratio >= TARGET else "misses"
        rounds = sorted(w / c * n_round[label] / n_round["Walker2d-v5"]
                        for w, c in zip(wall["Walker2d-v5"], wall[label]))
        median = float(np.median(rounds))
        print(f"{label} / Walker2d-v5 steps/s = {ratio:.2f} ({verdict} the target "
              f">= {TARGET:g}); median of the {len(rounds)} round ratios {median:.2f} "
              f"({'meets' if median >= TARGET else 'misses'}; rounds {rounds[0]:.2f}-"
              f"{rounds[-1]:.2f})")
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
