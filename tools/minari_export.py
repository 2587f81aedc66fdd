"""Convert a uwdt expert dataset export (`uwdt dataset export --format npz`) into a Minari
dataset, the offline-RL community's standard, readable with `minari.load_dataset(ID)`.

    uwdt dataset export DATA --format npz --out expert.npz
    python tools/minari_export.py expert.npz --dataset-id uwdt/roundabout/expert-v0

Needs `pip install "minari[hdf5]" numpy`. The dataset is written under MINARI_DATASETS_PATH
(default ~/.minari/datasets). Observations are the paper's 4x50x41 occupancy grids
(float32 in [-1, 1]); actions are the five meta-actions (Discrete(5)); rewards are the
normalised rewards; each episode holds len + 1 observations (the last one after the final
step), as Minari requires. Per-step extras (raw reward, ego speed, MCTS root visits and
values, arrival flag) go into the episode infos.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np


def episodes(z):
    """Yield one dict of arrays per episode of the npz export."""
    starts, lengths = z["episode_starts"], z["episode_lengths"]
    obs, final = z["observations"], z["final_observations"]
    for e, (s, n) in enumerate(zip(starts, lengths)):
        sl = slice(int(s), int(s + n))
        yield {
            "seed": int(z["episode_seeds"][e]),
            "observations": np.concatenate([obs[sl], final[e : e + 1]], axis=0),
            "actions": z["actions"][sl],
            "rewards": z["rewards"][sl],
            "terminations": z["terminations"][sl],
            "truncations": z["truncations"][sl],
            "infos": {
                "raw_reward": z["raw_rewards"][sl],
                "speed": z["speeds"][sl],
                "arrived": z["arrived"][sl],
                "mcts_visits": z["mcts_visits"][sl],
                "mcts_values": z["mcts_values"][sl],
            },
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("npz", help="file written by `uwdt dataset export --format npz`")
    ap.add_argument("--dataset-id", default="uwdt/roundabout/expert-v0")
    ap.add_argument("--description", default="MCTS (UCT) expert roll-outs in the UWDT roundabout scenario (highway-env roundabout-v0 semantics), made with uwdt.")
    args = ap.parse_args()

    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    z = np.load(args.npz)
    if "observations" not in z:
        sys.exit(f"{args.npz}: no 'observations' array (export with --observations grid)")
    buffers = []
    for i, ep in enumerate(episodes(z)):
        infos = {k: np.concatenate([v[:1], v]) for k, v in ep["infos"].items()}  # len + 1 like observations
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=ep["seed"],
                observations=ep["observations"],
                actions=ep["actions"],
                rewards=ep["rewards"].tolist(),
                terminations=ep["terminations"].tolist(),
                truncations=ep["truncations"].tolist(),
                infos=infos,
            )
        )
    ds = minari.create_dataset_from_buffers(
        dataset_id=args.dataset_id,
        buffer=buffers,
        observation_space=gym.spaces.Box(-1.0, 1.0, shape=(4, 50, 41), dtype=np.float32),
        action_space=gym.spaces.Discrete(5),
        algorithm_name="MCTS (UCT)",
        author="uwdt",
        description=args.description,
        data_format="hdf5",
    )
    print(f"wrote Minari dataset {args.dataset_id}: {ds.total_episodes} episodes, {ds.total_steps} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
