"""Stable-Baselines3 DQN's training speed on the Rust batch (`uwdt.sb3.RoundaboutVecEnv`)
against SB3's `make_vec_env` of single environments, in the same run, interleaved; and
the bare stepping speed of the two through SB3's `VecEnv` interface. Needs SB3 and torch:

    pip install "stable-baselines3>=2.3" torch
    python examples/sb3_speed.py [--envs 16] [--timesteps 20000] [--repeats 2]

Prints one JSON line per measurement and a summary (median steps/s, the ratio).
"""
import argparse
import json
import statistics
import time

import numpy as np

import uwdt  # noqa: F401 (registers the environment)

ap = argparse.ArgumentParser()
ap.add_argument("--envs", type=int, default=16)
ap.add_argument("--timesteps", type=int, default=20_000)
ap.add_argument("--step-timesteps", type=int, default=40_000, help="env steps of the bare stepping test")
ap.add_argument("--repeats", type=int, default=2)
ap.add_argument("--observation", default="grid")
ap.add_argument("--torch-threads", type=int, default=1)
args = ap.parse_args()

import torch  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from uwdt.sb3 import RoundaboutVecEnv  # noqa: E402

torch.set_num_threads(args.torch_threads)
MAKERS = {
    "uwdt.sb3.RoundaboutVecEnv": lambda: RoundaboutVecEnv(num_envs=args.envs, seed=0, observation=args.observation),
    "make_vec_env": lambda: make_vec_env(
        "uwdt/Roundabout-v0", n_envs=args.envs, seed=0, env_kwargs={"observation": args.observation}
    ),
}


def stepping(make):
    env = make()
    env.reset()
    rng = np.random.default_rng(0)
    calls = args.step_timesteps // args.envs
    actions = rng.integers(0, 5, size=(calls, args.envs))
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    dt = time.perf_counter() - t
    env.close()
    return calls * args.envs / dt


def learning(make):
    env = make()
    model = DQN(
        "MlpPolicy", env, learning_rate=5e-4, buffer_size=20_000, learning_starts=1_000,
        batch_size=64, gamma=0.8, train_freq=4, target_update_interval=500,
        policy_kwargs={"net_arch": [256, 256]}, verbose=0, seed=0,
    )
    t = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    dt = time.perf_counter() - t
    env.close()
    return model.num_timesteps / dt


results = {name: {"stepping": [], "dqn": []} for name in MAKERS}
for r in range(args.repeats):
    for name, make in MAKERS.items():
        for what, fn in (("stepping", stepping), ("dqn", learning)):
            v = fn(make)
            results[name][what].append(v)
            print(json.dumps({"repeat": r, "vec_env": name, "measure": what, "env_steps_per_s": round(v, 1)}), flush=True)

ours, theirs = results["uwdt.sb3.RoundaboutVecEnv"], results["make_vec_env"]
for what in ("stepping", "dqn"):
    a, b = statistics.median(ours[what]), statistics.median(theirs[what])
    print(f"{what}: RoundaboutVecEnv {a:,.0f} env steps/s, make_vec_env {b:,.0f} env steps/s: {a / b:.2f}x "
          f"({args.envs} envs, observation {args.observation}, {args.repeats} repeats)")
