"""uwdt: the roundabout of "An Uncertainty-Weighted Decision Transformer for Navigation in
Dense, Complex Driving Scenarios" from Python.

- `RoundaboutEnv` / `gymnasium.make("uwdt/Roundabout-v0")`: one environment, equal to
  highway-env 1.12.1's `roundabout-v0` with the paper's traffic, simulated in Rust.
- `RoundaboutVectorEnv` / `gymnasium.make_vec("uwdt/Roundabout-v0", num_envs=N)`: N of
  them stepped in Rust threads into one numpy batch.
- `load_dataset(path)`: an expert dataset made by `uwdt generate`; `to_minari` exports it.
- `load_policy(run)`: the policy of a trained run folder (DT, UWDT, BC, CQL, SAC) or a
  scripted one, with `reset()` / `act(observation, reward)`.
"""
from __future__ import annotations

import gymnasium as _gym

from . import _uwdt
from .dataset import Dataset, load_dataset, to_minari
from .env import RoundaboutEnv
from .policy import Policy, PolicyBatch, load_policy
from .vector import RoundaboutVectorEnv

__version__ = _uwdt.__version__
ACTIONS = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")


if "uwdt/Roundabout-v0" not in _gym.registry:
    _gym.register(
        id="uwdt/Roundabout-v0",
        entry_point="uwdt.env:RoundaboutEnv",
        vector_entry_point="uwdt.vector:RoundaboutVectorEnv",
    )

__all__ = [
    "ACTIONS", "Dataset", "Policy", "PolicyBatch", "RoundaboutEnv", "RoundaboutVectorEnv",
    "load_dataset", "load_policy", "to_minari",
]
