"""Checks of the arguments every entry point takes, so that bad input is a ValueError
naming the field before anything reaches Rust."""
from __future__ import annotations

import json
import numbers
import os
from typing import Any, Optional, Tuple

import numpy as np

from ._uwdt import MAX_INTERACT

MAX_SEED = 2**64 - 1
ACTIONS = "0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER"


# The keys of `[scenario.env]` (highway-env's env configuration as uwdt has it). Given at
# a config dict's top level, as highway-env takes them, they go into "env".
ENV_KEYS = (
    "simulation_frequency", "policy_frequency", "duration", "collision_reward",
    "high_speed_reward", "lane_change_reward", "reward_speed_range", "speed_reward",
    "normalize_reward", "reward_on_road_factor", "arrival_roads",
    "neighbour_vehicles_connected_lanes",
)

# highway-env's names for the observation kinds (its `observation.type`), and back
OBSERVATION_TYPES = {"OccupancyGrid": "grid", "Kinematics": "kinematics", "none": "none"}
OBSERVATION_NAMES = {v: k for k, v in OBSERVATION_TYPES.items()}

# highway-env keys with no counterpart here: refused by name, with what to use instead
_RENDERING = "rendering here is render_mode=\"rgb_array\" with render_scale (pixels per metre)"
_TRAFFIC = (
    "the traffic is the paper's scenario's: its fields are uwdt's ScenarioConfig "
    "(`uwdt config --scenario calibrated` prints them)"
)
NO_COUNTERPART = {
    **{k: _RENDERING for k in (
        "screen_width", "screen_height", "centering_position", "scaling",
        "show_trajectories", "render_agent", "offscreen_rendering", "manual_control",
        "real_time_rendering",
    )},
    **{k: _TRAFFIC for k in (
        "vehicles_count", "vehicles_density", "other_vehicles_type", "controlled_vehicles",
        "incoming_vehicle_destination", "initial_lane_id", "ego_spacing", "lanes_count",
    )},
}


def config(config: Any) -> Tuple[Optional[str], Optional[str], Optional[str], Optional[str]]:
    """`(toml_text, origin, json_text, observation)` for a scenario configuration given as
    None, a path to a TOML file (the `uwdt --config` format) or a dict of the same fields.
    A dict may also be written as highway-env's: the `[scenario.env]` keys (`duration`,
    `policy_frequency`, `collision_reward`, ...) at its top level, `observation` as
    `{"type": "OccupancyGrid" | "Kinematics"}` (returned as the observation kind) and
    `action` as `{"type": "DiscreteMetaAction"}`; highway-env keys with no counterpart are
    refused by name."""
    if config is None:
        return None, None, None, None
    if isinstance(config, (str, os.PathLike)):
        path = os.fspath(config)
        with open(path, encoding="utf-8") as f:
            return f.read(), path, None, None
    if isinstance(config, dict):
        fields, observation = _highway_keys(config)
        try:
            return None, None, json.dumps(fields), observation
        except (TypeError, ValueError) as e:
            raise ValueError(f"config: not representable as the scenario's fields: {e}") from None
    raise ValueError(
        f"config: {type(config).__name__}, expected None, a path to a scenario TOML file or a dict"
    )


def _highway_keys(config: dict) -> Tuple[dict, Optional[str]]:
    """The scenario's fields of a config dict, highway-env's top-level keys moved into
    "env", and the observation kind its `observation` names (None if it names none)."""
    fields = {}
    env = config.get("env")
    env = dict(env) if isinstance(env, dict) else env
    observation = None
    for k, v in config.items():
        if k == "env":
            continue
        if k in ENV_KEYS:
            if env is None:
                env = {}
            if not isinstance(env, dict):
                raise ValueError(f'config["env"]: {type(env).__name__}, expected a dict of the env keys')
            if k in env and env[k] != v:
                raise ValueError(f'config: {k!r} given twice, at the top level and in "env", with different values')
            env[k] = v
        elif k == "observation":
            observation = _observation_type(v)
        elif k == "action":
            if v != {"type": "DiscreteMetaAction"}:
                raise ValueError(
                    f'config["action"]: {v!r}, expected {{"type": "DiscreteMetaAction"}}: '
                    f"uwdt's actions are the five meta-actions ({ACTIONS})"
                )
        elif k in NO_COUNTERPART:
            raise ValueError(f"config: {k!r} is highway-env's and has no counterpart here: {NO_COUNTERPART[k]}")
        else:
            fields[k] = v
    if env is not None:
        fields["env"] = env
    return fields, observation


def _observation_type(v: Any) -> str:
    if not isinstance(v, dict) or set(v) != {"type"} or v["type"] not in OBSERVATION_TYPES:
        raise ValueError(
            f'config["observation"]: {v!r}, expected {{"type": "OccupancyGrid"}} (the paper\'s '
            f'4x50x41 grid) or {{"type": "Kinematics"}} (highway-env\'s stock 5x5); the grid\'s '
            f"shape and features are the paper's, not configurable"
        )
    return OBSERVATION_TYPES[v["type"]]


def observation(argument: Optional[str], from_config: Optional[str]) -> str:
    """The observation kind: the `observation` argument, or the config's when the argument
    was left at its default; the two disagreeing is an error."""
    if argument is not None and not isinstance(argument, str):
        raise ValueError(f'observation: {argument!r}, expected "grid", "kinematics" or "none"')
    if from_config is None:
        return argument or "grid"
    if argument is not None and argument != from_config:
        raise ValueError(
            f'observation: {argument!r}, but config["observation"] names {OBSERVATION_NAMES[from_config]!r}'
        )
    return from_config


def effective_config(config_json: str, observation: str) -> dict:
    """An environment's effective configuration as highway-env shows it: the `[scenario.env]`
    keys at the top level beside the scenario's fields, `observation` and `action` typed as
    highway-env's. Passed back as `config`, it makes the same environment."""
    fields = json.loads(config_json)
    env = fields.pop("env", {})
    out = dict(env)
    for k, v in fields.items():
        out[k] = v
    out["observation"] = {"type": OBSERVATION_NAMES[observation]}
    out["action"] = {"type": "DiscreteMetaAction"}
    return out


SCENARIOS = ("calibrated", "tight")


def scenario(name: Any) -> Optional[str]:
    """`scenario`: a named scenario, or None for the default (`calibrated`)."""
    if name is None:
        return None
    if not isinstance(name, str) or name not in SCENARIOS:
        raise ValueError(f'scenario: {name!r}, expected "calibrated" or "tight"')
    return name


def scale(value: Any) -> float:
    """`render_scale`: pixels per metre."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.5 <= value <= 16:
        raise ValueError(f"render_scale: {value!r}, expected 0.5 to 16 pixels per metre")
    return float(value)


def index(value: Any, n: int, field: str = "episode") -> int:
    """An index 0 .. n - 1 (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < n:
        raise ValueError(f"{field}: {value!r}, expected an integer 0 to {n - 1}")
    return int(value)


def seed(value: Any, field: str = "seed") -> Optional[int]:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{field}: {value!r}, expected an integer 0 to 2**64 - 1")
    v = int(value)
    if not 0 <= v <= MAX_SEED:
        raise ValueError(f"{field}: {v}, expected an integer 0 to 2**64 - 1")
    return v


def fresh_seed() -> int:
    """A run seed from the operating system's entropy, for an environment never given one
    (as gymnasium draws fresh entropy for `seed=None`)."""
    return int(np.random.SeedSequence().entropy) & MAX_SEED


def action(value: Any) -> int:
    """One action id, from an int, a numpy integer or a 0-d integer array."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"action: {value!r} ({type(value).__name__}), expected an integer: {ACTIONS}")
    v = int(value)
    if not 0 <= v <= 4:
        raise ValueError(f"action: {v}, expected an integer: {ACTIONS}")
    return v


def actions(value: Any, n: int) -> np.ndarray:
    a = np.asarray(value)
    if a.shape != (n,):
        raise ValueError(f"actions: shape {a.shape}, expected ({n},): one action per environment")
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"actions: dtype {a.dtype}, expected integers: {ACTIONS}")
    bad = np.flatnonzero((a < 0) | (a > 4))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"actions[{i}]: {a[i]}, expected an integer: {ACTIONS}")
    return np.ascontiguousarray(a, dtype=np.int64)


RESET_KEYS = ("density", "n_interact", "state", "episode_seed")


def reset_options(options: Any, allow_state: bool = True) -> dict:
    """`reset(options=...)`: `density` ("low" | "medium" | "high"), `n_interact` (an int)
    and, for a single environment, `state` (a world state in the golden-trace schema,
    as a dict or JSON text) or `episode_seed` (the scenario seed of the episode to play,
    as `info["episode_seed"]` and the datasets record it; the episode stream stays)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options: {type(options).__name__}, expected a dict or None")
    # the batch takes states per environment itself; an episode seed would make N copies
    keys = RESET_KEYS if allow_state else RESET_KEYS[:2]
    out = {}
    for k, v in options.items():
        if k not in keys:
            raise ValueError(f"options: unknown key {k!r}, expected one of {', '.join(keys)}")
        if v is None:
            continue
        if k == "density":
            if not isinstance(v, str):
                raise ValueError(f'options["density"]: {v!r}, expected "low", "medium" or "high"')
            out["density"] = v
        elif k == "episode_seed":
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 0 <= v <= MAX_SEED:
                raise ValueError(f'options["episode_seed"]: {v!r}, expected an integer 0 to 2**64 - 1')
            out["episode_seed"] = int(v)
        elif k == "n_interact":
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 0 <= v <= MAX_INTERACT:
                raise ValueError(f'options["n_interact"]: {v!r}, expected an integer 0 to {MAX_INTERACT}')
            out["n_interact"] = int(v)
        else:
            if isinstance(v, str):
                out["state_json"] = v
            elif isinstance(v, dict):
                try:
                    out["state_json"] = json.dumps(v)
                except (TypeError, ValueError) as e:
                    raise ValueError(f'options["state"]: not JSON: {e}') from None
            else:
                raise ValueError(f'options["state"]: {type(v).__name__}, expected a dict or JSON text')
    return out
