"""`load_policy`: any trained run's policy (or a scripted one), played from Python."""
from __future__ import annotations

import numbers
import os
from typing import List, Optional

import numpy as np

from . import _uwdt


class Policy:
    """A policy: `reset(seed)` at each episode's start, then `act(observation)` for the
    observation `reset` returned and `act(observation, reward)` after each step, with the
    reward that step returned (a return-conditioned model counts its return-to-go down
    with it). `probabilities` and `entropy` describe the last decision (None where the
    policy does not choose from a distribution: CQL, deterministic scripted ones).

    Not thread-safe: one thread per policy (a second one gets a RuntimeError)."""

    def __init__(self, inner: "_uwdt.Policy"):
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


def load_policy(run: "os.PathLike[str] | str", sample: bool = False, target_return=None) -> Policy:
    """The policy of the run folder `run` (made by `uwdt train` or `uwdt baseline`), or the
    scripted policy `idle`, `faster`, `slower` or `random`. `sample` draws actions instead
    of taking the most likely; `target_return` overrides the run's return target
    (sequence models)."""
    if not isinstance(sample, bool):
        raise ValueError(f"sample: {sample!r}, expected True or False")
    if target_return is not None:
        if isinstance(target_return, bool) or not isinstance(target_return, numbers.Real):
            raise ValueError(f"target_return: {target_return!r}, expected a number")
        target_return = float(target_return)
    return Policy(_uwdt.load_policy(os.fspath(run), sample=sample, target_return=target_return))
