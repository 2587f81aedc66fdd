"""`RoundaboutEnv`: the paper's roundabout (highway-env 1.12.1's `roundabout-v0` with the
paper's traffic) as a gymnasium environment, simulated in Rust."""
from __future__ import annotations

import importlib.util
import json
from typing import Any, List, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _args, _uwdt


class DiscreteMetaAction:
    """highway-env's `env.unwrapped.action_type` for its `DiscreteMetaAction`: the five
    meta-actions by id (`actions`) and by name (`actions_indexes`), in its order, and
    `get_available_actions()` of the environment it belongs to."""

    actions = {0: "LANE_LEFT", 1: "IDLE", 2: "LANE_RIGHT", 3: "FASTER", 4: "SLOWER"}
    actions_indexes = {name: i for i, name in actions.items()}

    def __init__(self, env: Optional["RoundaboutEnv"] = None):
        self._env = env

    def space(self) -> spaces.Discrete:
        return spaces.Discrete(len(self.actions))

    def get_available_actions(self) -> List[int]:
        if self._env is None:
            raise ValueError("get_available_actions: this action type belongs to no environment")
        return self._env.get_available_actions()


class _Window:
    """`render_mode="human"`: the frames in a pygame window, as highway-env and gymnasium
    show theirs (pygame is needed only for this mode: `pip install pygame`)."""

    def __init__(self, fps: int):
        try:
            import pygame
        except ImportError:
            raise ValueError(
                'render_mode="human" draws into a pygame window: pip install pygame '
                '(or use render_mode="rgb_array" for the frames as arrays)'
            ) from None
        self._pygame, self._fps = pygame, fps
        self._screen = self._clock = None

    def show(self, frame: np.ndarray) -> None:
        pg = self._pygame
        if self._screen is None:
            pg.display.init()
            pg.display.set_caption("uwdt roundabout")
            self._screen = pg.display.set_mode((frame.shape[1], frame.shape[0]))
            self._clock = pg.time.Clock()
        elif self._screen.get_size() != (frame.shape[1], frame.shape[0]):
            self._screen = pg.display.set_mode((frame.shape[1], frame.shape[0]))
        # pygame's surfaces are indexed (x, y); the frame is (row, column, rgb)
        self._screen.blit(pg.surfarray.make_surface(frame.swapaxes(0, 1)), (0, 0))
        pg.event.pump()
        pg.display.flip()
        self._clock.tick(self._fps)

    def close(self) -> None:
        if self._screen is not None:
            self._pygame.display.quit()
            self._screen = None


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
        render_mode: None, "rgb_array" (`render()` returns the frame) or "human" (every
            `reset` and `step` shows it in a pygame window; needs pygame).
        render_scale: pixels per metre of `render()`.

    Seeds: `reset(seed=S)` starts episode 0 of run seed S and each later `reset()` the
    next one, the same episodes as `uwdt eval --seed S`. An environment never seeded draws
    its run seed from the operating system's entropy on its first reset, as gymnasium
    does (`run_seed` says which; `reset(seed=env.run_seed)` replays it).
    `info["episode_seed"]` is a `numpy.uint64` (it spans 0 to 2**64 - 1, past a C long).
    `reset(options=...)` takes `density` ("low" | "medium" | "high"),
    `n_interact` (an int) or `state` (a world state in the golden-trace JSON schema).

    Not thread-safe: give each thread its own environment (a second thread stepping the
    same one gets a RuntimeError; the GIL is released while the world steps).
    """

    # "human" only where pygame is there to draw it (checkers try every listed mode)
    metadata = {
        "render_modes": ["rgb_array", "human"] if importlib.util.find_spec("pygame") else ["rgb_array"],
        "render_fps": 2,
    }

    def __init__(
        self,
        config: Any = None,
        scenario: Optional[str] = None,
        observation: Optional[str] = None,
        render_mode: Optional[str] = None,
        render_scale: float = 4.0,
    ):
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f'render_mode: {render_mode!r}, expected None, "rgb_array" or "human"')
        toml_text, origin, json_text, config_observation = _args.config(config)
        observation = _args.observation(observation, config_observation)
        self._observation = observation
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
        self.action_type = DiscreteMetaAction(self)
        self.action_space = self.action_type.space()
        dt, _ = self._sim.timing
        self.metadata = dict(self.metadata, render_fps=round(1.0 / dt))
        # the run seed of the episode stream; None until the first reset
        self.run_seed: Optional[int] = None
        # a configuration given to configure(), made at the next reset
        self._pending = None
        self._window = _Window(self.metadata["render_fps"]) if render_mode == "human" else None

    @property
    def config(self) -> dict:
        """The effective configuration as highway-env's `env.unwrapped.config` shows it:
        the `[scenario.env]` keys (`duration`, `policy_frequency`, ...) at the top level
        beside the scenario's fields, `observation` and `action` as highway-env types
        them. A copy: passed back as `config=`, it makes the same environment."""
        return _args.effective_config(self._sim.config_json, self._observation)

    def configure(self, config: dict) -> None:
        """highway-env's `configure`: `config` (highway-env's keys or the scenario's, as
        `config=` takes them) read over the current configuration, checked now and in
        effect from the next `reset()`, which goes on with the same episode stream."""
        if not isinstance(config, dict):
            raise ValueError(f"configure: {type(config).__name__}, expected a dict")
        update = dict(config)
        env = update.pop("env", None)
        if isinstance(env, dict):
            update.update(env)
        elif env is not None:
            raise ValueError(f'configure: config["env"] is a {type(env).__name__}, expected a dict')
        merged = {**self.config, **update}
        _, _, json_text, observation = _args.config(merged)
        self._pending = (
            _uwdt.Simulator(config_json=json_text, observation=observation),
            observation,
        )

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = _args.seed(seed)
        kwargs = _args.reset_options(options)
        if self._pending is not None:
            sim, observation = self._pending
            sim.restore(self._sim.snapshot())
            self._sim, self._observation, self._pending = sim, observation, None
            self.observation_space = spaces.Box(
                low=-np.inf, high=np.inf, shape=tuple(sim.shape), dtype=np.float32
            )
            dt, _ = sim.timing
            self.metadata = dict(self.metadata, render_fps=round(1.0 / dt))
        if seed is None and self.run_seed is None and "state_json" not in kwargs and "episode_seed" not in kwargs:
            seed = _args.fresh_seed()
        super().reset(seed=seed)
        obs, info = self._sim.reset(seed=seed, **kwargs)
        if seed is not None:
            self.run_seed = seed
        if self._window is not None:
            self.render()
        return obs, _typed(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self._sim.step(_args.action(action))
        if self._window is not None:
            self.render()
        return obs, reward, terminated, truncated, _typed(info)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('render(): this environment was made without a render_mode ("rgb_array" or "human")')
            return None
        frame = self._sim.render(scale=self.render_scale)
        if self._window is not None:
            self._window.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
        super().close()

    def get_available_actions(self) -> List[int]:
        """highway-env's `get_available_actions()`: the action ids that change something
        now, in its order (IDLE; a lane change to a reachable side lane; FASTER below the
        top target speed; SLOWER above the lowest); the others act as IDLE. Checked
        against highway-env at every decision of the 80 fixture traces."""
        return self._sim.available_actions()

    def __getstate__(self) -> dict:
        # the native simulator is carried as its configuration and a snapshot (the episode
        # stream's position and the world being played): pickle, copy.deepcopy and
        # subprocess vector envs get an environment that steps as this one does
        state = self.__dict__.copy()
        sim = state.pop("_sim")
        state["_window"] = None  # a window stays with its process; a copy opens its own
        state.pop("action_type")  # made again for the copy (it points at its environment)
        pending = state.pop("_pending")
        state["_pending_config"] = None if pending is None else (pending[0].config_json, pending[1])
        state["_sim_config_json"] = sim.config_json
        state["_sim_snapshot"] = sim.snapshot()
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        config_json = state.pop("_sim_config_json")
        snapshot = state.pop("_sim_snapshot")
        pending = state.pop("_pending_config")
        self.__dict__.update(state)
        if self.render_mode == "human":
            self._window = _Window(self.metadata["render_fps"])
        self.action_type = DiscreteMetaAction(self)
        self._sim = _uwdt.Simulator(config_json=config_json, observation=self._observation)
        self._sim.restore(snapshot)
        self._pending = None if pending is None else (
            _uwdt.Simulator(config_json=pending[0], observation=pending[1]),
            pending[1],
        )

    def state(self) -> dict:
        """The current world state, in the golden-trace JSON schema (`options["state"]`)."""
        return json.loads(self._sim.state_json())


def _typed(info: dict) -> dict:
    """`episode_seed` as numpy's uint64: gymnasium's vector classes make an array of a
    key's type, and a Python int past 2**63 - 1 overflows their int64."""
    if info.get("episode_seed") is not None:
        info["episode_seed"] = np.uint64(info["episode_seed"])
    return info
