"""`load_policy`: any trained run's policy (or a scripted one), played from Python."""
from __future__ import annotations

import numbers
import os
from typing import List, Optional

import numpy as np

from . import _uwdt


class _Loaded:
    """What a loaded policy and a batch of its players share: the native object, its name
    and algorithm, and `reset(seed)`."""

    def __init__(self, inner):
        self._p = inner

    @property
    def name(self) -> str:
        return self._p.name

    @property
    def algorithm(self) -> str:
        """`dt`, `uwdt`, `bc`, `cql`, `sac` or `scripted`."""
        return self._p.algorithm

    def reset(self, seed: int = 0) -> None:
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= seed < 2**64:
            raise ValueError(f"seed: {seed!r}, expected an integer 0 to 2**64 - 1")
        self._p.reset(int(seed))


class Policy(_Loaded):
    """A policy: `reset(seed)` at each episode's start, then `act(observation)` for the
    observation `reset` returned and `act(observation, reward)` after each step, with the
    reward that step returned (a return-conditioned model counts its return-to-go down
    with it). `probabilities` and `entropy` describe the last decision (None where the
    policy does not choose from a distribution: CQL, deterministic scripted ones).

    Not thread-safe: one thread per policy (a second one gets a RuntimeError)."""

    def act(self, observation, reward: Optional[float] = None) -> int:
        try:
            obs = np.ascontiguousarray(observation, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise ValueError(f"observation: not an array of numbers: {e}") from None
        if reward is not None:
            if isinstance(reward, bool) or not isinstance(reward, numbers.Real):
                raise ValueError(f"reward: {reward!r}, expected a number or None")
            reward = float(reward)
        return self._p.act(obs, reward)

    @property
    def probabilities(self) -> Optional[List[float]]:
        return self._p.probabilities

    @property
    def entropy(self) -> Optional[float]:
        return self._p.entropy

    def __repr__(self) -> str:
        return f"uwdt.Policy({self.name!r}, {self.algorithm})"


class PolicyBatch(_Loaded):
    """N players of one policy, one per environment of a batch (`load_policy(run,
    num_envs=N)`), deciding for all N in one call, in parallel threads:

        envs = gym.make_vec("uwdt/Roundabout-v0", num_envs=N)
        policy = uwdt.load_policy(run, num_envs=N)
        obs, info = envs.reset(seed=S)
        policy.reset(seed=S)
        actions = policy.act(obs)                       # every observation begins an episode
        obs, rewards, terminated, truncated, info = envs.step(actions)
        actions = policy.act(obs, rewards, starts=info["_reset"])   # next-step autoreset

    `starts[i]` marks an observation that begins an episode (its reward is not used);
    after `reset()` every player's next observation does. Player i of `reset(seed=S)`
    plays as `load_policy(run)` reset with `episode_seed(S + i, k)` for its k-th episode,
    whatever the thread count."""

    @property
    def num_envs(self) -> int:
        return self._p.num_envs

    def act(self, observations, rewards=None, starts=None) -> np.ndarray:
        try:
            obs = np.ascontiguousarray(observations, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise ValueError(f"observations: not an array of numbers: {e}") from None
        if rewards is not None:
            try:
                rewards = np.asarray(rewards, dtype=np.float64).reshape(-1).tolist()
            except (TypeError, ValueError) as e:
                raise ValueError(f"rewards: not an array of numbers: {e}") from None
        if starts is not None:
            arr = np.asarray(starts)
            if arr.dtype != np.bool_:
                raise ValueError(f"starts: {arr.dtype} values, expected booleans (info[\"_reset\"])")
            starts = arr.reshape(-1).tolist()
        return self._p.act(obs, rewards, starts)

    def __repr__(self) -> str:
        return f"uwdt.PolicyBatch({self.name!r}, {self.algorithm}, num_envs={self.num_envs})"


def load_policy(run: "os.PathLike[str] | str", sample: bool = False, target_return=None, num_envs=None):
    """The policy of the run folder `run` (made by `uwdt train` or `uwdt baseline`), or the
    scripted policy `idle`, `faster`, `slower` or `random`. `sample` draws actions instead
    of taking the most likely; `target_return` overrides the run's return target
    (sequence models). With `num_envs=N`, a `PolicyBatch` of N players for a vector
    environment of N; without, one `Policy`."""
    if not isinstance(sample, bool):
        raise ValueError(f"sample: {sample!r}, expected True or False")
    if target_return is not None:
        if isinstance(target_return, bool) or not isinstance(target_return, numbers.Real):
            raise ValueError(f"target_return: {target_return!r}, expected a number")
        target_return = float(target_return)
    if num_envs is None:
        return Policy(_uwdt.load_policy(os.fspath(run), sample=sample, target_return=target_return))
    if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or not 1 <= num_envs <= _uwdt.MAX_ENVS:
        raise ValueError(f"num_envs: {num_envs!r}, expected an integer 1 to {_uwdt.MAX_ENVS}")
    return PolicyBatch(
        _uwdt.load_policy_batch(os.fspath(run), int(num_envs), sample=sample, target_return=target_return)
    )
