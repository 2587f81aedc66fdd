"""`RoundaboutVecEnv`: the Rust batch as a Stable-Baselines3 `VecEnv` (needs
stable-baselines3), so SB3's algorithms step N roundabouts in one call:

    from stable_baselines3 import DQN
    from uwdt.sb3 import RoundaboutVecEnv
    env = RoundaboutVecEnv(num_envs=16, seed=0)
    DQN("CnnPolicy", env, ...).learn(100_000)

It equals SB3's `DummyVecEnv` over N `RoundaboutEnv`s (what `make_vec_env` makes) step for
step: SB3's same-step autoreset (an episode that ends is reset in the same `step`; its last
observation is `infos[i]["terminal_observation"]`, `infos[i]["TimeLimit.truncated"]` says
whether the time ran out), environment i seeded with `seed + i` (`seed()` and `seed=`, as
SB3 seeds its environments), `infos[i]` the single environment's `info`.
"""
from __future__ import annotations

from typing import Any, List, Optional, Sequence

import numpy as np
from gymnasium import spaces

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError(
        "uwdt.sb3 needs Stable-Baselines3: pip install stable-baselines3"
    ) from e

from .vector import RoundaboutVectorEnv

# batched info keys that hold one value per environment (the rest are masks)
_NESTED = ("rewards",)


class RoundaboutVecEnv(VecEnv):
    """N roundabouts stepped in Rust threads, as an SB3 `VecEnv`. Takes
    `RoundaboutVectorEnv`'s arguments (`num_envs`, `config`, `scenario`, `observation`,
    `threads`, `render_mode`, `render_scale`) and `seed` (None: SB3's `seed()` or fresh
    entropy at the first reset)."""

    def __init__(self, num_envs: int = 1, seed: Optional[int] = None, **kwargs: Any):
        self._batch = RoundaboutVectorEnv(num_envs=num_envs, **kwargs)
        n = self._batch.num_envs
        super().__init__(n, self._batch.single_observation_space, spaces.Discrete(5))
        self._actions: Optional[np.ndarray] = None
        if seed is not None:
            self.seed(seed)

    # the VecEnv protocol
    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = _merged_options(self._options, self.num_envs)
        obs, info = self._batch.reset(seed=seeds, options=options)
        self.reset_infos = _per_env(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(-1).astype(np.int64)

    def step_wait(self):
        if self._actions is None:
            raise ValueError("step_wait: call step_async(actions) first")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self._batch._sim.step(actions)
        dones = terminated | truncated
        infos = _per_env(info, self.num_envs)
        for i, a in enumerate(actions.tolist()):
            infos[i]["action"] = a
        ended = np.flatnonzero(dones)
        if ended.size:
            for i in ended:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            fresh, reset_info = self._batch._sim.reset_envs([int(i) for i in ended])
            obs[ended] = fresh
            for j, d in zip(ended, _per_env(reset_info, ended.size)):
                self.reset_infos[j] = d
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self._batch.close()

    def get_attr(self, attr_name: str, indices=None) -> List[Any]:
        values = self._batch.get_attr(attr_name)
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        current = list(self._batch.get_attr(attr_name)) if attr_name == "render_scale" else None
        if current is None:
            self._batch.set_attr(attr_name, value)  # refuses by name
            return
        for i in self._get_indices(indices):
            current[i] = value
        self._batch.set_attr(attr_name, current)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> List[Any]:
        values = self._batch.call(method_name, *method_args, **method_kwargs)
        return [values[i] for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> List[bool]:
        # the batch's environments are native: no gymnasium wrapper around any of them
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        if self._batch.render_mode != "rgb_array":
            return [None] * self.num_envs
        return list(self._batch.render())


def _per_env(info: dict, n: int) -> List[dict]:
    """The batch's info (arrays of n) as n single-environment info dicts."""
    out: List[dict] = [{} for _ in range(n)]
    for k, v in info.items():
        if k.startswith("_"):
            continue
        if k in _NESTED:
            terms = {t: a.tolist() for t, a in v.items() if not t.startswith("_")}
            for i in range(n):
                out[i][k] = {t: a[i] for t, a in terms.items()}
            continue
        if k == "episode_seed":  # numpy's uint64, as the single environment gives it
            values = [None if x is None else np.uint64(x) for x in v]
        else:
            # Python scalars and tuples, as the single environment gives them
            values = v.tolist() if isinstance(v, np.ndarray) else list(v)
        for d, x in zip(out, values):
            d[k] = x
    return out


def _merged_options(options: List[dict], n: int) -> Optional[dict]:
    """SB3's per-environment reset options as the batch's: `state` may differ by
    environment; `density` and `n_interact` must be the same for all."""
    if not any(options):
        return None
    keys = {k for o in options for k in o}
    merged: dict = {}
    for k in keys:
        values = [o.get(k) for o in options]
        if k == "state":
            merged[k] = values
        elif all(v == values[0] for v in values):
            merged[k] = values[0]
        else:
            raise ValueError(
                f'set_options: {k!r} differs between environments; the Rust batch takes one '
                f'{k!r} for all (only "state" may differ)'
            )
    return merged
