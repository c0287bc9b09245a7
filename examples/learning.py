"""Learning: can a linear residual on top of the LQR controller, trained with the
Gymnasium API on vector environments, raise the return under random pushes?

Method: ``gymnasium.make_vec("CrutchGait-v0", vectorization_mode="sync")`` with
``crutchenv.perturb.RandomPushes`` on every sub-environment (one push per
episode on the trunk, 10-30 N s forward or backward, at a random time in 0.5-1.5
s), episodes of 2.5 s at the faithful physics.  The policy is the controller of
``crutchenv.controller`` (one per sub-environment: it keeps its own clock) plus
a linear residual ``W @ phi(obs)``, ``phi`` the observation normalized by the
controller's state scales, with the phase clock and a bias; actions clipped to
0..1.  W (6 x 18) is trained by the cross-entropy method (numpy only): each
iteration samples a population of W around the mean, scores every candidate on
the same episodes (same seeds: common random numbers), and moves the mean and
spread to the elite.  The learning curve shows the return of the new mean W and
of the controller alone (W = 0) on fresh episodes after each iteration (seeds not
used for selection, so the curve is not biased by it); at the end both are scored
on more held-out episodes: mean return and the fraction that did not fall.

    python examples/learning.py           # 10 iterations, population 10, 8 envs, 6 held out
    python examples/learning.py --quick   # 2 iterations, population 3, 2 envs, 0.3 s
"""

import sys
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gallery import arguments  # noqa: E402

import crutchenv  # noqa: E402,F401  (registers CrutchGait-v0)
from crutchenv.controller import DEFAULT_STATE_SCALE, GaitController  # noqa: E402
from crutchenv.perturb import RandomPushes  # noqa: E402

args = arguments(__doc__, seed=dict(type=int, default=0, help="random seed"))
if args.quick:
    iterations, population, n_envs, steps, held_out = 2, 3, 2, 30, 1
else:
    iterations, population, n_envs, steps, held_out = 10, 10, 8, 250, 6
elite, sigma0 = max(1, population // 4), 0.02

spec = replace(gym.spec("CrutchGait-v0"), max_episode_steps=steps)
envs = gym.make_vec(spec, num_envs=n_envs, vectorization_mode="sync", wrappers=[
    lambda env: RandomPushes(env, impulse_range=(10.0, 30.0), time_range=(0.5, 1.5))])
gait = envs.envs[0].unwrapped.reference
controllers = [GaitController(gait) for _ in range(n_envs)]   # gains computed once, cached
s_ref = np.column_stack([gait.x[:, 1:5], gait.x[:, 5:16]])
s_mean, s_scale = s_ref.mean(axis=0), np.asarray(DEFAULT_STATE_SCALE)
n_features, n_actions = 15 + 3, 6


def features(obs: np.ndarray) -> np.ndarray:
    """(n, 18): the state normalized by the controller's scales, sin, cos, 1."""
    return np.hstack([(obs[:, :15] - s_mean) / s_scale, obs[:, 15:17], np.ones((len(obs), 1))])


def episode(w: np.ndarray, seed: int) -> tuple[float, float]:
    """(mean return, fraction not fallen) over the sub-environments, one episode
    each (no reward after a sub-environment's first termination or truncation)."""
    for c in controllers:
        c.reset()
    obs, _ = envs.reset(seed=seed)
    total, alive, fell = np.zeros(n_envs), np.ones(n_envs, bool), np.zeros(n_envs, bool)
    for _ in range(steps):
        base = np.stack([c.policy(o) for c, o in zip(controllers, obs)])
        action = np.clip(base + features(obs) @ w.reshape(n_actions, n_features).T, 0, 1)
        obs, reward, terminated, truncated, _ = envs.step(action.astype(np.float32))
        total += np.where(alive, reward, 0.0)
        fell |= alive & terminated
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    return float(total.mean()), float(1.0 - fell.mean())


def episode_return(w: np.ndarray, seed: int) -> float:
    return episode(w, seed)[0]


rng = np.random.default_rng(args.seed)
mean = np.zeros(n_actions * n_features)
sigma = np.full_like(mean, sigma0)
curve = []
t0 = time.perf_counter()
for it in range(iterations):
    seed = args.seed * 1000 + it
    candidates = mean + sigma * rng.standard_normal((population, mean.size))
    scores = np.array([episode_return(w, seed) for w in candidates])
    best = candidates[np.argsort(scores)[-elite:]]
    mean, sigma = best.mean(axis=0), np.maximum(best.std(axis=0), 0.1 * sigma0)
    fresh = 10_000 + seed                       # episodes the selection did not see
    row = {"iteration": it + 1, "mean_W": episode_return(mean, fresh),
           "controller": episode_return(np.zeros_like(mean), fresh),
           "best": float(scores.max()), "population": float(scores.mean())}
    curve.append(row)
    print(f"iteration {it + 1:2d}: mean W {row['mean_W']:7.2f}  controller alone "
          f"{row['controller']:7.2f}  population mean {row['population']:7.2f}  best "
          f"{row['best']:7.2f}  ({time.perf_counter() - t0:.0f} s)", flush=True)

held = {}
for label, w in (("controller alone", np.zeros_like(mean)), ("controller + residual", mean)):
    scores = np.array([episode(w, 10**6 + k) for k in range(held_out)])
    held[label] = scores.mean(axis=0)
    print(f"held out ({held_out} x {n_envs} episodes), {label}: mean return "
          f"{held[label][0]:.1f}, not fallen {100 * held[label][1]:.0f}%")
envs.close()

import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

x = [r["iteration"] for r in curve]
fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4), width_ratios=(2.2, 1),
                             constrained_layout=True)
ax.plot(x, [r["mean_W"] for r in curve], "o-", label="controller + residual (mean W)")
ax.plot(x, [r["controller"] for r in curve], "s--", label="controller alone (W = 0)")
ax.plot(x, [r["population"] for r in curve], ".:", label="population mean (training episodes)")
ax.set_xlabel("CEM iteration (mean W and W = 0 scored on fresh pushed episodes)")
ax.set_ylabel(f"mean episode return ({steps * 0.01:g} s episodes)")
ax.set_title(f"Learning a linear residual with CEM on {n_envs} vector envs "
             f"(population {population})", fontsize=10)
ax.grid(alpha=0.3)
ax.legend(fontsize=8)
labels = list(held)
bars = bx.bar(labels, [100 * held[k][1] for k in labels], color=["#999999", "#1f77b4"])
for b, k in zip(bars, labels):
    bx.text(b.get_x() + b.get_width() / 2, b.get_height() + 1,
            f"return {held[k][0]:.0f}", ha="center", fontsize=8)
bx.set_ylim(0, 110)
bx.set_ylabel("held-out episodes not fallen (%)")
bx.set_title(f"{held_out * n_envs} held-out pushed episodes", fontsize=10)
bx.tick_params(axis="x", labelsize=8)
path = args.out / "learning.png"
fig.savefig(path, dpi=110)
print(f"wrote {path}")
