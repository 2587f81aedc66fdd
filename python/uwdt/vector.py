"""`RoundaboutVectorEnv`: N roundabouts stepped together in Rust threads, with the GIL
released, into one numpy batch — `gymnasium.make_vec("uwdt/Roundabout-v0", num_envs=N)`."""
from __future__ import annotations

import json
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

    `reset(options={"state": S})` starts every environment from the world state S, and
    `{"state": [S0, None, ...]}` environment i from Si (None: a sampled episode, as
    without the option). `render_mode="rgb_array"`: `render()` returns a tuple of the N
    frames. gymnasium's `call`, `get_attr` and `set_attr` reach what a `RoundaboutEnv` of
    the batch would answer (`call("get_available_actions")`, `call("state")`,
    `get_attr("config")`, `set_attr("render_scale", ...)`, ...); the batch has no Python
    environment objects, so other names are refused by name.

    Not thread-safe: one Python thread steps a vector environment at a time.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        num_envs: int = 1,
        config: Any = None,
        scenario: Optional[str] = None,
        observation: Optional[str] = None,
        threads: Optional[int] = None,
        render_mode: Optional[str] = None,
        render_scale: float = 4.0,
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
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f'render_mode: {render_mode!r}, expected None or "rgb_array" (a window per '
                'environment: RoundaboutEnv(render_mode="human"))'
            )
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
        self.render_mode = render_mode
        self.render_scale = [_args.scale(render_scale)] * num_envs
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
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options: {type(options).__name__}, expected a dict or None")
        options = dict(options or {})
        states = _states(options.pop("state", None), self.num_envs)
        kwargs = _args.reset_options(options, allow_state=False)
        given = seed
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
        if states is not None and seeds is not None:
            # an environment started from a state draws nothing: a seed the user gave it
            # is a contradiction; one drawn here for an unseeded batch is simply not used
            for i, st in enumerate(states):
                if st is not None and given is not None and (not isinstance(given, (list, tuple)) or given[i] is not None):
                    raise ValueError(
                        f'seed: environment {i} starts from options["state"], which draws nothing; '
                        "give no seed for it (None, or None at its place in a list)"
                    )
            seeds = [None if st is not None else x for x, st in zip(seeds, states)]
        obs, info = self._sim.reset(seeds=seeds, states_json=states, **kwargs)
        self._seeded = True
        return obs, _masked(info, self.num_envs)

    def step(self, actions):
        a = _args.actions(actions, self.num_envs)
        obs, rewards, terminations, truncations, info = self._sim.step(a)
        return obs, rewards, terminations, truncations, _masked(info, self.num_envs)

    def render(self):
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn('render(): this vector environment was made without render_mode="rgb_array"')
            return None
        # one batch render per distinct scale (usually one)
        drawn = {x: self._sim.render(scale=x) for x in set(self.render_scale)}
        return tuple(drawn[x][i] for i, x in enumerate(self.render_scale))

    # gymnasium's VectorEnv attribute access, answered for the environments of the batch
    def call(self, name: str, *args, **kwargs) -> tuple:
        if name in _CALLS:
            if args or kwargs:
                raise ValueError(f"call({name!r}): takes no arguments")
            return _CALLS[name](self)
        return self.get_attr(name)

    def get_attr(self, name: str) -> tuple:
        if name == "render_scale":
            return tuple(self.render_scale)
        if name in _SHARED:
            value = getattr(self, _SHARED[name])
            return tuple(value for _ in range(self.num_envs))
        raise AttributeError(
            f"{name!r}: the Rust batch has no Python environments to ask; it answers "
            f"call() with {', '.join(sorted(_CALLS))} and get_attr() with "
            f"{', '.join(sorted([*_SHARED, 'render_scale']))}"
        )

    def set_attr(self, name: str, values: Any) -> None:
        if name != "render_scale":
            raise AttributeError(
                f"set_attr({name!r}): of a Rust batch's environments only render_scale can be "
                "set (the others are fixed by its configuration: make a new vector environment)"
            )
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr: {len(values)} values for {self.num_envs} environments")
        self.render_scale = [_args.scale(v) for v in values]


def _states(value: Any, n: int) -> Optional[list]:
    """`options["state"]`: one world state for every environment or a list of N (None:
    that environment samples its episode), each a dict or JSON text, as JSON text."""
    if value is None:
        return None
    many = value if isinstance(value, (list, tuple)) else [value] * n
    if len(many) != n:
        raise ValueError(f'options["state"]: {len(many)} states for {n} environments')
    out = []
    for i, st in enumerate(many):
        if st is None or isinstance(st, str):
            out.append(st)
        elif isinstance(st, dict):
            try:
                out.append(json.dumps(st))
            except (TypeError, ValueError) as e:
                raise ValueError(f'options["state"][{i}]: not JSON: {e}') from None
        else:
            raise ValueError(f'options["state"][{i}]: {type(st).__name__}, expected a dict, JSON text or None')
    return out


# what call() computes per environment, and what get_attr() reads, shared by the batch
_CALLS = {
    "get_available_actions": lambda v: tuple(v._sim.available_actions()),
    "state": lambda v: tuple(json.loads(j) for j in v._sim.state_json()),
    "render": lambda v: v.render() or (None,) * v.num_envs,
}
_SHARED = {
    "config": "config",
    "render_mode": "render_mode",
    "observation_space": "single_observation_space",
    "action_space": "single_action_space",
    "metadata": "metadata",
    "spec": "spec",
}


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
