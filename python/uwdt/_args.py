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


def config(config: Any) -> Tuple[Optional[str], Optional[str], Optional[str]]:
    """`(toml_text, origin, json_text)` for a scenario configuration given as None, a
    path to a TOML file (the `uwdt --config` format) or a dict of the same fields."""
    if config is None:
        return None, None, None
    if isinstance(config, (str, os.PathLike)):
        path = os.fspath(config)
        with open(path, encoding="utf-8") as f:
            return f.read(), path, None
    if isinstance(config, dict):
        try:
            return None, None, json.dumps(config)
        except (TypeError, ValueError) as e:
            raise ValueError(f"config: not representable as the scenario's fields: {e}") from None
    raise ValueError(
        f"config: {type(config).__name__}, expected None, a path to a scenario TOML file or a dict"
    )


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


RESET_KEYS = ("density", "n_interact", "state")


def reset_options(options: Any, allow_state: bool = True) -> dict:
    """`reset(options=...)`: `density` ("low" | "medium" | "high"), `n_interact` (an int)
    and, for a single environment, `state` (a world state in the golden-trace schema,
    as a dict or JSON text)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options: {type(options).__name__}, expected a dict or None")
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
