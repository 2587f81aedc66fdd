"""`RoundaboutEnv`: the paper's roundabout (highway-env 1.12.1's `roundabout-v0` with the
paper's traffic) as a gymnasium environment, simulated in Rust."""
from __future__ import annotations

import json
from typing import Any, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _args, _uwdt


class RoundaboutEnv(gym.Env):
    """One roundabout episode per `reset`.

    Args:
        scenario: the named scenario, "calibrated" (the paper's regime, the default) or
            "tight" (docs/scenario.md), as `uwdt --scenario` takes it.
        config: the scenario's keys, as a path to a TOML file (the `uwdt --config` format)
            or a dict of the same fields, read over `scenario` (a dict over "calibrated"
            when no scenario is named), or None.
        observation: "grid" (the paper's 4x50x41 occupancy grid, float32), "kinematics"
            (highway-env's stock 5x5 Kinematics) or "none".
        render_mode: None or "rgb_array".
        render_scale: pixels per metre of `render()`.

    Seeds: `reset(seed=S)` starts episode 0 of run seed S and each later `reset()` the
    next one, the same episodes as `uwdt eval --seed S`; an environment never seeded plays
    run seed 0. `reset(options=...)` takes `density` ("low" | "medium" | "high"),
    `n_interact` (an int) or `state` (a world state in the golden-trace JSON schema).

    Not thread-safe: give each thread its own environment (a second thread stepping the
    same one gets a RuntimeError; the GIL is released while the world steps).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        config: Any = None,
        scenario: Optional[str] = None,
        observation: str = "grid",
        render_mode: Optional[str] = None,
        render_scale: float = 4.0,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f'render_mode: {render_mode!r}, expected None or "rgb_array"')
        if not isinstance(observation, str):
            raise ValueError(f'observation: {observation!r}, expected "grid", "kinematics" or "none"')
        toml_text, origin, json_text = _args.config(config)
        self._sim = _uwdt.Simulator(
            config_toml=toml_text,
            config_origin=origin,
            config_json=json_text,
            scenario=_args.scenario(scenario),
            observation=observation,
        )
        self.render_mode = render_mode
        self.render_scale = _args.scale(render_scale)
        self.observation_space = spaces.Box(
            low=-np.inf, high=np.inf, shape=tuple(self._sim.shape), dtype=np.float32
        )
        self.action_space = spaces.Discrete(5)
        dt, _ = self._sim.timing
        self.metadata = dict(self.metadata, render_fps=round(1.0 / dt))

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = _args.seed(seed)
        kwargs = _args.reset_options(options)
        super().reset(seed=seed)
        return self._sim.reset(seed=seed, **kwargs)

    def step(self, action):
        return self._sim.step(_args.action(action))

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('render(): this environment was made without render_mode="rgb_array"')
            return None
        return self._sim.render(scale=self.render_scale)

    def state(self) -> dict:
        """The current world state, in the golden-trace JSON schema (`options["state"]`)."""
        return json.loads(self._sim.state_json())
