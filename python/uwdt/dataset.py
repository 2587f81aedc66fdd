"""Expert datasets made by `uwdt generate`, as numpy arrays, and their export to Minari."""
from __future__ import annotations

import dataclasses
import json
import numbers
import os
from typing import Any, Dict, Iterator, Optional

import numpy as np

from . import _args, _uwdt

#: per-step fields, flat over the decision steps of all episodes (the npz export's names)
STEP_FIELDS = (
    "actions", "executed_actions", "rewards", "raw_rewards", "terminations", "truncations",
    "arrived", "speeds", "lanes", "mcts_visits", "mcts_values", "episode_index",
)


class Dataset:
    """A dataset folder, verified on opening (every shard's checksum and the metadata).

    `arrays` holds every field of `uwdt dataset export --format npz` but the grids:
    per-step arrays flat over all steps, per-episode arrays (`episode_starts`,
    `episode_lengths`, `episode_seeds`, ...). The grids are computed on demand, one
    episode at a time: `observations(i)` is `(len_i + 1, 4, 50, 41)` float32, the last row
    the observation after the final step. `episode(i)` is one episode as a dict;
    iterating yields every episode.
    """

    def __init__(self, path: "os.PathLike[str] | str"):
        self.path = os.fspath(path)
        self._d = _uwdt.open_dataset(self.path)
        self.meta: Dict[str, Any] = json.loads(self._d.meta_json)
        self._arrays: Optional[Dict[str, np.ndarray]] = None

    def __len__(self) -> int:
        return len(self._d)

    def __repr__(self) -> str:
        return f"uwdt.Dataset({self.path!r}: {len(self)} episodes, {len(self.arrays['actions'])} steps)"

    @property
    def arrays(self) -> Dict[str, np.ndarray]:
        if self._arrays is None:
            self._arrays = self._d.arrays()
        return self._arrays

    def observations(self, episode: int) -> np.ndarray:
        return self._d.observations(_args.index(episode, len(self)))

    def episode(self, i: int) -> Dict[str, Any]:
        a = self.arrays
        i = _args.index(i, len(self))
        s, k = int(a["episode_starts"][i]), int(a["episode_lengths"][i])
        ep = {f: a[f][s : s + k] for f in STEP_FIELDS}
        ep["observations"] = self.observations(i)
        ep["seed"] = int(a["episode_seeds"][i])
        ep["n_circ"] = int(a["episode_n_circ"][i])
        ep["n_interact"] = int(a["episode_n_interact"][i])
        ep["crashed"] = bool(a["episode_crashed"][i])
        ep["arrived_at_end"] = bool(a["episode_arrived"][i])
        return ep

    def __getitem__(self, i: int) -> Dict[str, Any]:
        """`ds[i]`: `episode(i)`; a negative index counts from the end, as a list's."""
        if isinstance(i, numbers.Integral) and not isinstance(i, bool) and -len(self) <= i < 0:
            i = len(self) + int(i)
        return self.episode(i)

    def __iter__(self) -> Iterator[Dict[str, Any]]:
        for i in range(len(self)):
            yield self.episode(i)


def load_dataset(path: "os.PathLike[str] | str") -> Dataset:
    """Opens the dataset folder `path` (written by `uwdt generate`)."""
    return Dataset(path)


def to_minari(
    path: "os.PathLike[str] | str | Dataset",
    name: str,
    description: str = "MCTS (UCT) expert roll-outs in the UWDT roundabout scenario (highway-env roundabout-v0 semantics), made with uwdt.",
):
    """Writes the dataset as the Minari dataset `name` (under MINARI_DATASETS_PATH) and
    returns it. Needs `pip install "minari[hdf5]"`. Observations are the grids; each
    episode holds len + 1 of them, as Minari requires; per-step extras (raw reward, ego
    speed, MCTS root visits and values, arrival flag, the episode's scenario seed) go into
    the episode infos. `recover_environment()` makes the environment the episodes were
    played in (uwdt's, with the dataset's scenario configuration), and
    `reset(options={"episode_seed": int(ep.infos["episode_seed"][0])})` replays episode `ep`."""
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as e:
        raise ImportError('uwdt.to_minari needs Minari: pip install "minari[hdf5]"') from e
    import gymnasium as gym

    ds = path if isinstance(path, Dataset) else Dataset(path)
    buffers = []
    for i, ep in enumerate(ds):
        extras = {
            "raw_reward": ep["raw_rewards"],
            "speed": ep["speeds"],
            "arrived": ep["arrived"],
            "mcts_visits": ep["mcts_visits"],
            "mcts_values": ep["mcts_values"],
        }
        # infos have len + 1 rows like the observations: the reset's row repeats the first
        infos = {k: np.concatenate([v[:1], v]) for k, v in extras.items()}
        # the episode's scenario seed: `env.reset(options={"episode_seed": s})` replays it
        # (Minari's own `seed` is what `reset(seed=)` takes, which in uwdt starts a stream)
        infos["episode_seed"] = np.full(len(ep["actions"]) + 1, ep["seed"], dtype=np.uint64)
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=None,
                observations=ep["observations"],
                actions=ep["actions"],
                rewards=ep["rewards"].tolist(),
                terminations=ep["terminations"].tolist(),
                truncations=ep["truncations"].tolist(),
                infos=infos,
            )
        )
    shape = tuple(ds._d.grid_shape)
    # the environment the episodes were played in, so that `recover_environment()` makes it:
    # uwdt's gymnasium id with the dataset's own scenario configuration
    env_spec = gym.spec("uwdt/Roundabout-v0")
    env_spec = dataclasses.replace(
        env_spec, kwargs={"config": ds.meta["spec"]["scenario"], "observation": "grid"}
    )
    return minari.create_dataset_from_buffers(
        env=env_spec,
        dataset_id=name,
        buffer=buffers,
        observation_space=gym.spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32),
        action_space=gym.spaces.Discrete(5),
        algorithm_name="MCTS (UCT)",
        author="uwdt",
        description=description,
        data_format="hdf5",
    )
