"""`RoundaboutVectorEnv`: N roundabouts stepped together in Rust threads, with the GIL
released, into one numpy batch — `gymnasium.make_vec("uwdt/Roundabout-v0", num_envs=N)`."""
from __future__ import annotations

import numbers
from typing import Any, Optional

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _args, _uwdt


class RoundaboutVectorEnv(VectorEnv):
    """N independent roundabouts with gymnasium 1.x's next-step autoreset: the step after
    an environment's episode ends resets it (its action is ignored, its reward is 0).

    Environment i of `reset(seed=S)` is a `RoundaboutEnv` reset with seed S + i (or the
    i-th of a list of seeds), so the batch equals N single environments, whatever
    `threads` is (default: one per core). A first reset without a seed draws S from the
    operating system's entropy, as gymnasium does (`run_seed` says which).
    `info` holds arrays of length N (`speed`, `crashed`, `arrived`, `on_exit_lane`,
    `distance`, `raw_reward`, `episode_seed`, `n_circ`, `n_interact`, `lane_index` as
    `(from, to, id)` tuples, and `rewards`, a dict of arrays of highway-env's reward
    terms) with gymnasium's `_key` masks;
    after a step `_reset` marks the environments that were reset. `scenario` and `config`
    are `RoundaboutEnv`'s.

    Not thread-safe: one Python thread steps a vector environment at a time.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        scenario: Optional[str] = None,
        observation: Optional[str] = None,
        threads: Optional[int] = None,
        render_mode: Optional[str] = None,
    ):
        # numpy integers too, as elsewhere (gymnasium passes what the user gave)
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs: {num_envs!r}, expected a positive integer")
        num_envs = int(num_envs)
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1
        ):
            raise ValueError(f"threads: {threads!r}, expected a positive integer or None")
        threads = None if threads is None else int(threads)
        if render_mode is not None:
            raise ValueError(f"render_mode: {render_mode!r}: the vector environment does not render (use RoundaboutEnv)")
        toml_text, origin, json_text, config_observation = _args.config(config)
        observation = _args.observation(observation, config_observation)
        self._observation = observation
        self._sim = _uwdt.VecSimulator(
            num_envs,
            config_toml=toml_text,
            config_origin=origin,
            config_json=json_text,
            scenario=_args.scenario(scenario),
            observation=observation,
            threads=threads,
        )
        self.num_envs = num_envs
        self.render_mode = None
        self.single_observation_space = spaces.Box(
            low=-np.inf, high=np.inf, shape=tuple(self._sim.shape), dtype=np.float32
        )
        self.single_action_space = spaces.Discrete(5)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        # S of the last reset with one seed (None before it, or after a list of seeds)
        self.run_seed: Optional[int] = None
        self._seeded = False

    @property
    def config(self) -> dict:
        """As `RoundaboutEnv.config`: every environment of the batch has the same."""
        return _args.effective_config(self._sim.config_json, self._observation)

    def reset(self, *, seed: Any = None, options: Optional[dict] = None):
        if seed is None and not self._seeded:
            # S + N - 1 stays within 2**64 - 1
            seed = _args.fresh_seed() % (_args.MAX_SEED - self.num_envs + 2)
        if seed is None:
            seeds = None
        elif isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed: {len(seed)} seeds for {self.num_envs} environments")
            # as gymnasium's vector envs: None leaves that environment's stream to go on
            seeds = [None if s is None else _args.seed(s, f"seed[{i}]") for i, s in enumerate(seed)]
            self.run_seed = None
        else:
            s = _args.seed(seed)
            if s + self.num_envs - 1 > _args.MAX_SEED:
                raise ValueError(f"seed: {s} + {self.num_envs - 1} exceeds 2**64 - 1")
            seeds = [s + i for i in range(self.num_envs)]
            self.run_seed = s
        kwargs = _args.reset_options(options, allow_state=False)
        obs, info = self._sim.reset(seeds=seeds, **kwargs)
        self._seeded = True
        return obs, _masked(info, self.num_envs)

    def step(self, actions):
        a = _args.actions(actions, self.num_envs)
        obs, rewards, terminations, truncations, info = self._sim.step(a)
        return obs, rewards, terminations, truncations, _masked(info, self.num_envs)


def _masked(info: dict, n: int) -> dict:
    """gymnasium's vector info: every key has a boolean `_key` array (here all set), a
    nested dict (`rewards`) its own, and `lane_index` is an object array of tuples, as
    gymnasium's vector classes make of N single environments' infos."""
    out = dict(info)
    for k in list(info):
        if k.startswith("_"):
            continue
        if isinstance(info[k], dict):
            out[k] = _masked(info[k], n)
        elif isinstance(info[k], list):
            arr = np.empty(n, dtype=object)
            for i, x in enumerate(info[k]):
                arr[i] = x
            out[k] = arr
        out["_" + k] = np.ones(n, dtype=bool)
    return out
