"""Random actions in one roundabout: the gymnasium loop, with per-episode outcomes.

    python examples/random_policy.py [--episodes 20] [--seed 0]
"""
import argparse

import gymnasium as gym

import uwdt  # noqa: F401  (registers uwdt/Roundabout-v0)

ap = argparse.ArgumentParser()
ap.add_argument("--episodes", type=int, default=20)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

env = gym.make("uwdt/Roundabout-v0")
env.action_space.seed(args.seed)
crashed = arrived = 0
for k in range(args.episodes):
    obs, info = env.reset(seed=args.seed) if k == 0 else env.reset()
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        steps += 1
        if terminated or truncated:
            break
    crashed += info["crashed"]
    arrived += info["arrived"]
    print(f"episode {k:>3}: {steps:>2} steps, return {total:5.2f}, "
          f"{'crashed' if info['crashed'] else 'arrived' if info['arrived'] else 'timed out'}")
print(f"{args.episodes} episodes: {arrived} reached the exit, {crashed} crashed")
