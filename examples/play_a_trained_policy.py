"""Play a trained run (DT, UWDT, BC, CQL or SAC) in your own Python loop.

    uwdt pipeline                    # or any `uwdt train ...` run folder
    python examples/play_a_trained_policy.py runs/quick/dt [--episodes 50] [--seed 777]

The episodes are the ones `uwdt eval --policy RUN --seed 777` plays, and so are the actions.
"""
import argparse

import uwdt

ap = argparse.ArgumentParser()
ap.add_argument("run")
ap.add_argument("--episodes", type=int, default=50)
ap.add_argument("--seed", type=int, default=777)
args = ap.parse_args()

policy = uwdt.load_policy(args.run)
env = uwdt.RoundaboutEnv()
crashed = arrived = 0
for k in range(args.episodes):
    obs, info = env.reset(seed=args.seed) if k == 0 else env.reset()
    policy.reset(info["episode_seed"])
    action = policy.act(obs)
    while True:
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
        action = policy.act(obs, reward)
    crashed += info["crashed"]
    arrived += info["arrived"]
n = args.episodes
print(f"{policy.name} ({policy.algorithm}) over {n} episodes: exit {arrived / n:.1%}, collisions {crashed / n:.1%}")
