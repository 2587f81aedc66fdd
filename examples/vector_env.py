"""Many roundabouts at once: gymnasium.make_vec steps them all in Rust threads into one
numpy batch (next-step autoreset: the step after an episode ends resets that env).

    python examples/vector_env.py [--envs 16] [--steps 1000]
"""
import argparse
from time import perf_counter

import gymnasium as gym
import numpy as np

import uwdt  # noqa: F401

ap = argparse.ArgumentParser()
ap.add_argument("--envs", type=int, default=16)
ap.add_argument("--steps", type=int, default=1000)
args = ap.parse_args()

envs = gym.make_vec("uwdt/Roundabout-v0", num_envs=args.envs)
obs, info = envs.reset(seed=0)
rng = np.random.default_rng(0)
episodes = crashes = 0
t0 = perf_counter()
for _ in range(args.steps):
    obs, rewards, terminated, truncated, info = envs.step(rng.integers(0, 5, size=args.envs))
    ended = terminated | truncated
    episodes += int(ended.sum())
    crashes += int(terminated.sum())
dt = perf_counter() - t0
print(f"{args.envs} envs x {args.steps} steps in {dt:.2f} s: {args.envs * args.steps / dt:,.0f} env steps/s")
print(f"{episodes} episodes ended, {crashes} by a crash; batch {obs.shape} {obs.dtype}")
