"""Train Stable-Baselines3's DQN on the roundabout's occupancy grid, then evaluate it.
Not run in CI (it needs torch):

    pip install "stable-baselines3>=2.3" torch
    python examples/sb3_dqn.py [--timesteps 50000] [--envs 8] [--out dqn_roundabout]

The grid (4x50x41, float32 in [-1, 1]) goes through SB3's MLP policy as a flat vector;
`--cnn` uses a small CNN instead (SB3's NatureCNN needs images of 36x36 or more: ours is
50x41, so it fits, with `normalize_images=False` since the values are not pixels).
"""
import argparse

import gymnasium as gym
import numpy as np

import uwdt  # noqa: F401

ap = argparse.ArgumentParser()
ap.add_argument("--timesteps", type=int, default=50_000)
ap.add_argument("--envs", type=int, default=8)
ap.add_argument("--cnn", action="store_true")
ap.add_argument("--eval-episodes", type=int, default=100)
ap.add_argument("--out", default="dqn_roundabout")
args = ap.parse_args()

from stable_baselines3 import DQN  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

# SB3 has its own vector-env interface: it steps gymnasium envs one by one
train_env = make_vec_env("uwdt/Roundabout-v0", n_envs=args.envs, seed=0)
policy = "CnnPolicy" if args.cnn else "MlpPolicy"
kwargs = {"normalize_images": False} if args.cnn else {"net_arch": [256, 256]}
model = DQN(
    policy, train_env, learning_rate=5e-4, buffer_size=50_000, learning_starts=1_000,
    batch_size=64, gamma=0.8, train_freq=1, target_update_interval=500,
    exploration_fraction=0.3, policy_kwargs=kwargs, verbose=1, seed=0,
)
model.learn(total_timesteps=args.timesteps, progress_bar=False)
model.save(args.out)

env = gym.make("uwdt/Roundabout-v0")
crashed = arrived = 0
for k in range(args.eval_episodes):
    obs, info = env.reset(seed=777) if k == 0 else env.reset()
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(int(action))
        if terminated or truncated:
            break
    crashed += info["crashed"]
    arrived += info["arrived"]
n = args.eval_episodes
print(f"DQN over {n} episodes (seed 777): exit {arrived / n:.2%}, collisions {crashed / n:.2%}")
print(f"compare: uwdt eval --policy faster --episodes {n} --seed 777")
