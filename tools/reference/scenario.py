"""
The UWDT paper's roundabout scenario as a highway-env 1.12.1 environment (the project's own
Python reference; the Rust simulator in crates/sim is tested against traces recorded with it).

Paper: Zhang, Peng, Zhu, Yurtsever, Redmill, "An Uncertainty-Weighted Decision Transformer for
Navigation in Dense, Complex Driving Scenarios", arXiv 2509.13132.

    from scenario import make_env
    env = make_env("grid")                 # "grid" (the paper's 4x50x41 OccupancyGrid),
                                           # "kinematics" (stock roundabout-v0 observation)
                                           # or "none" (no observation: statistics, planning)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(1)

What this module redefines on top of highway-env's `RoundaboutEnv` (roundabout-v0): the
configuration, the traffic placed at `reset`, the reward, `info`, and a null observation.
Everything else is highway-env's own code, unmodified: the road network, vehicle kinematics,
collisions, the MDPVehicle controller of the ego, IDM/MOBIL of the other vehicles and the
OccupancyGrid / Kinematics observations.

Traffic at reset (numpy Generator `env.np_random`, seeded by `reset(seed)`; the draws below
are made in exactly this order, so a seed gives the same initial state as the traces in
tests/fixtures):

 1. ego: MDPVehicle on (ser, ses, 0) at s = 125 m, 8 m/s, heading of the lane, route to nxs
    (no random draw);
 2. n_circ = integers(0, 3), then n_interact = integers(0, 5) (both drawn even when forced by
    `force_n_circ` / `force_n_interact`);
 3. each circulating vehicle k (west approach, s = 115 / 90 m): normal (s noise), normal
    (speed), integers(3) (destination), integers(0, 2) (ring lane of its route), uniform (DELTA,
    drawn by IDMVehicle.randomize_behavior);
 4. each interacting vehicle (already on the ring, upstream of the south entry): per placement
    try integers(0, 2) (ring lane), uniform(8, 48) (arc distance), normal (s noise), until the
    centre is >= 8 m from every vehicle placed so far (at most 100 tries, then it is skipped);
    then normal (speed), integers(3) (destination), uniform (DELTA);
 5. each exiting vehicle (east approach, s = 50 then 0 m): normal (s noise), normal (speed),
    uniform (DELTA).

Background speed = 16 + 0.1 * N(0, 1), longitudinal noise = 1.0 * N(0, 1). No random number is
drawn after reset: the dynamics are deterministic.

Reward (paper): raw r = -1 * crashed + 0.2 * [8 <= speed <= 16] - 0.05 * [action in {0, 2}],
normalized to (r + 1.05) / 1.25; not multiplied by on_road (unlike stock roundabout-v0) unless
`reward_on_road_factor` is set.  An optional config key `speed_reward = "speed_index"` (not in
the defaults, so absent from ordinary traces) replaces the speed term by stock roundabout-v0's
`speed_index / 2`. Two more optional keys serve the `calibrated` scenario (docs/scenario.md):
`interact_lanes` (the ring lanes an interacting vehicle is drawn on, default [0, 1]) and
`arrival_roads` (the roads that count as the exit, default nx->nxs and nxs->nxr).

`info` adds, besides highway-env's `speed`, `crashed`, `action`, `rewards` (the 0/1 indicators):
`arrived` (sticky: the ego's closest lane has been on nx->nxs or nxs->nxr after some step),
`on_exit_lane` (the same, this step), `lane_index` (as a list), `raw_reward`, and the scenario
counts (`n_circ`, `n_interact`, `n_interact_spawned`, `circ_ring_lanes`, `n_vehicles`).

The functions at the end turn the state into the golden-trace JSON schema
(tests/fixtures/golden/SCHEMA.md): `initial_state_json`, `step_state_json`, `vehicle_json`,
`network_json`, and `write_json` (compact JSON, floats as shortest round-trip repr).
"""
from __future__ import annotations

import copy
import json

import numpy as np
from gymnasium import spaces

import highway_env
from highway_env import utils
from highway_env.envs.common.action import action_factory
from highway_env.envs.common.observation import ObservationType
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

ACTION_NAMES = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)

# Ring nodes in the order they are driven (highway-env's world frame has y pointing south, and
# the ring is driven with decreasing polar angle: se at 66 deg, ex at 24 deg, ee at -24 deg ...).
RING_NODES = ("se", "ex", "ee", "nx", "ne", "wx", "we", "sx")
RING_ROADS = frozenset(zip(RING_NODES, RING_NODES[1:] + RING_NODES[:1]))
# The ego's exit (north): being on one of these roads counts as "arrived".
NORTH_EXIT_ROADS = frozenset({("nx", "nxs"), ("nxs", "nxr")})

# Observation configs, by the name make_env takes.
OBSERVATIONS = {
    # The paper's occupancy grid.  No features_range is given on purpose: highway-env's default
    # maps vx, vy from [-2 * MAX_SPEED, 2 * MAX_SPEED] = [-80, 80] m/s to [-1, 1].
    "grid": {
        "type": "OccupancyGrid",
        "features": ["presence", "vx", "vy", "on_road"],
        "grid_size": [[-50, 50], [-41, 41]],
        "grid_step": [2, 2],
        "absolute": False,
        "align_to_vehicle_axes": False,
        "clip": True,
    },
    # roundabout-v0's own observation (for the Kinematics fixtures and speed comparisons).
    "kinematics": {
        "type": "Kinematics",
        "absolute": True,
        "features_range": {"x": [-100, 100], "y": [-100, 100], "vx": [-15, 15], "vy": [-15, 15]},
    },
    # Nothing is computed (statistics, planners' copies of the env).
    "none": {"type": "None"},
}

# Stock keys whose value changes (or is restated) for the paper.
_STOCK_OVERRIDES = {
    "observation": OBSERVATIONS["grid"],
    "action": {"type": "DiscreteMetaAction", "target_speeds": [0, 8, 16]},
    "simulation_frequency": 15,  # Hz
    "policy_frequency": 2,  # Hz: int(15 // 2) = 7 simulation frames per decision
    "duration": 11,  # s of env.time (+0.5 per decision) -> 22 decisions
    "other_vehicles_type": "highway_env.vehicle.behavior.IDMVehicle",
    "collision_reward": -1.0,
    "high_speed_reward": 0.2,
    "lane_change_reward": -0.05,
    "right_lane_reward": 0.0,
    "normalize_reward": True,
}

# Keys this scenario adds (appended to the config in this order).
_SCENARIO_KEYS = {
    # reward
    "reward_speed_range": [8.0, 16.0],  # speed term = 1 iff lo <= ego speed <= hi
    "reward_on_road_factor": False,  # stock roundabout-v0 multiplies the reward by on_road
    # ego (as stock roundabout-v0)
    "ego_lane": ("ser", "ses", 0),
    "ego_longitudinal": 125.0,
    "ego_speed": 8.0,
    "ego_destination": "nxs",
    # every background vehicle
    "bg_speed_mean": 16.0,
    "bg_speed_std": 0.1,
    "bg_longitudinal_std": 1.0,
    # circulating traffic: comes in from the west approach
    "n_circ_range": [0, 2],  # inclusive
    "circ_lane": ("wer", "wes", 0),
    "circ_longitudinals": [115.0, 90.0],  # nominal s of slot k (the approach is 127.5 m long)
    "circ_destinations": ["exr", "nxr", "wxr"],
    # interacting traffic: on the ring, upstream of the south entry node "se"
    "n_interact_range": [0, 4],  # inclusive
    "interact_upstream_range": [8.0, 48.0],  # arc length upstream of "se" [m]
    "interact_destinations": ["exr", "nxr", "wxr"],
    "spawn_min_distance": 8.0,  # centre to centre, against every vehicle placed before [m]
    "spawn_max_tries": 100,
    # exiting traffic: the east approach, to the east exit (around most of the ring)
    "exit_lane": ("eer", "ees", 0),
    "exit_longitudinals": [50.0, 0.0],
    "exit_destination": "exr",
    # fixed counts for tests / stratified runs (None: drawn)
    "force_n_circ": None,
    "force_n_interact": None,
}


class _NoObservation(ObservationType):
    """An empty observation: the env then costs only its dynamics."""

    def space(self) -> spaces.Space:
        return spaces.Box(low=0.0, high=0.0, shape=(0,), dtype=np.float32)

    def observe(self) -> np.ndarray:
        return np.zeros(0, dtype=np.float32)


class UwdtRoundaboutEnv(RoundaboutEnv):
    """roundabout-v0 with the paper's traffic, reward, timing and observation."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        # A plain update: highway-env's utils.update_config would merge the observation dicts
        # key by key with the Kinematics default instead of replacing them.
        config.update(copy.deepcopy(_STOCK_OVERRIDES))
        config.update(copy.deepcopy(_SCENARIO_KEYS))
        return config

    # ------------------------------------------------------------------------------ spaces
    def define_spaces(self) -> None:
        if self.config["observation"].get("type") != "None":
            super().define_spaces()
            return
        self.observation_type = _NoObservation(self)
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    # ----------------------------------------------------------------------------- traffic
    def _reset(self) -> None:
        self._arrived = False
        self.roles: list[str] = []
        self.scenario: dict = {}
        self._make_road()  # stock roundabout-v0 road
        self._populate()

    def _add(self, vehicle, role: str) -> None:
        self.road.vehicles.append(vehicle)
        self.roles.append(role)

    def _background_speed(self) -> float:
        c = self.config
        return float(c["bg_speed_mean"] + c["bg_speed_std"] * self.np_random.normal())

    def _noisy(self, longitudinal: float) -> float:
        return longitudinal + self.config["bg_longitudinal_std"] * self.np_random.normal()

    def _pick(self, options: list):
        return options[int(self.np_random.integers(len(options)))]

    def _idm(self, lane_index: tuple, longitudinal: float, speed: float, destination: str):
        cls = utils.class_from_path(self.config["other_vehicles_type"])
        v = cls.make_on_lane(self.road, lane_index, longitudinal=longitudinal, speed=speed)
        v.plan_route_to(destination)
        return v

    def _clear_of_others(self, point: np.ndarray) -> bool:
        gap = self.config["spawn_min_distance"]
        return all(np.linalg.norm(point - other.position) >= gap for other in self.road.vehicles)

    def _before_south_entry(self, distance: float, lane_id: int) -> tuple[tuple, float]:
        """(lane index, s) of the point `distance` metres of ring lane `lane_id` upstream of
        node "se", walking backwards segment by segment (sx->se, we->sx, wx->we, ...)."""
        net = self.road.network
        left = float(distance)
        end = RING_NODES.index("se")
        for back in range(len(RING_NODES)):
            b = RING_NODES[(end - back) % len(RING_NODES)]
            a = RING_NODES[(end - back - 1) % len(RING_NODES)]
            length = net.get_lane((a, b, lane_id)).length
            if left <= length:
                return (a, b, lane_id), length - left
            left -= length
        raise ValueError(f"{distance} m is more than one lap of ring lane {lane_id}")

    def _populate(self) -> None:
        c = self.config
        rng = self.np_random
        net = self.road.network

        # ego, as in stock roundabout-v0 (no random draw)
        lane = net.get_lane(tuple(c["ego_lane"]))
        s = c["ego_longitudinal"]
        ego = self.action_type.vehicle_class(
            self.road, lane.position(s, 0.0), speed=c["ego_speed"], heading=lane.heading_at(s)
        )
        ego.plan_route_to(c["ego_destination"])
        self._add(ego, "ego")
        self.vehicle = ego

        # vehicle counts (always drawn, so that forcing one leaves the rest of the stream alone)
        n_circ = int(rng.integers(c["n_circ_range"][0], c["n_circ_range"][1] + 1))
        n_interact = int(rng.integers(c["n_interact_range"][0], c["n_interact_range"][1] + 1))
        if c["force_n_circ"] is not None:
            n_circ = int(c["force_n_circ"])
        if c["force_n_interact"] is not None:
            n_interact = int(c["force_n_interact"])

        # circulating: west approach; the route's ring segments all get the drawn lane id,
        # which makes MOBIL steer the vehicle to that ring lane once it is in the ring
        ring_lanes = []
        slots = c["circ_longitudinals"]
        for k in range(n_circ):
            s = self._noisy(slots[k % len(slots)])
            speed = self._background_speed()
            destination = self._pick(c["circ_destinations"])
            ring_lane = int(rng.integers(0, 2))
            v = self._idm(tuple(c["circ_lane"]), s, speed, destination)
            v.route = [(a, b, ring_lane) if (a, b) in RING_ROADS else (a, b, i) for a, b, i in v.route]
            v.randomize_behavior()
            self._add(v, "circulating")
            ring_lanes.append(ring_lane)

        # interacting: already in the ring, 8..48 m before the ego's entry; free lane choice
        lo, hi = c["interact_upstream_range"]
        placed = 0
        for _ in range(n_interact):
            spot = None
            for _try in range(c["spawn_max_tries"]):
                # optional key (absent from the defaults and the traces): the ring lanes to
                # draw from; two lanes draw exactly integers(0, 2)
                lanes = c.get("interact_lanes", [0, 1])
                ring_lane = int(lanes[int(rng.integers(0, len(lanes)))])
                lane_index, s = self._before_south_entry(float(rng.uniform(lo, hi)), ring_lane)
                s = self._noisy(s)
                if self._clear_of_others(net.get_lane(lane_index).position(s, 0.0)):
                    spot = (lane_index, s)
                    break
            if spot is None:
                continue  # no room found: one vehicle fewer (scenario["n_interact_spawned"])
            speed = self._background_speed()
            v = self._idm(spot[0], spot[1], speed, self._pick(c["interact_destinations"]))
            v.randomize_behavior()
            self._add(v, "interacting")
            placed += 1

        # exiting: east approach, to the east exit
        for s0 in c["exit_longitudinals"]:
            s = self._noisy(s0)
            speed = self._background_speed()
            v = self._idm(tuple(c["exit_lane"]), s, speed, c["exit_destination"])
            v.randomize_behavior()
            self._add(v, "exiting")

        self.scenario = {
            "n_circ": n_circ,
            "n_interact": n_interact,
            "n_interact_spawned": placed,
            "circ_ring_lanes": ring_lanes,
            "n_vehicles": len(self.road.vehicles),
        }

    # ------------------------------------------------------------------------------ reward
    _WEIGHTED = ("collision_reward", "high_speed_reward", "lane_change_reward")

    def _rewards(self, action) -> dict[str, float]:
        ego = self.vehicle
        if self.config.get("speed_reward", "range") == "speed_index":
            speed_term = MDPVehicle.get_speed_index(ego) / (MDPVehicle.DEFAULT_TARGET_SPEEDS.size - 1)
        else:
            lo, hi = self.config["reward_speed_range"]
            speed_term = lo <= ego.speed <= hi
        return {
            "collision_reward": float(ego.crashed),
            "high_speed_reward": float(speed_term),
            "lane_change_reward": float(action in (LANE_LEFT, LANE_RIGHT)),
            "on_road_reward": float(ego.on_road),
        }

    def raw_reward(self, rewards: dict[str, float]) -> float:
        """-1 * c + 0.2 * v - 0.05 * l (weights from the config), before normalisation."""
        return float(sum(self.config[k] * rewards[k] for k in self._WEIGHTED))

    def _reward(self, action) -> float:
        terms = self._rewards(action)
        r = self.raw_reward(terms)
        if self.config["normalize_reward"]:
            worst = self.config["collision_reward"] + self.config["lane_change_reward"]
            best = self.config["high_speed_reward"]
            r = (r - worst) / (best - worst)
        if self.config["reward_on_road_factor"]:
            r *= terms["on_road_reward"]
        return float(r)

    # -------------------------------------------------------------------------------- info
    def _info(self, obs, action=None) -> dict:
        info = super()._info(obs, action)
        ego = self.vehicle
        # optional key `arrival_roads` (absent from the defaults): the roads that count as
        # the exit, [[from, to], ...]
        roads = self.config.get("arrival_roads")
        exits = NORTH_EXIT_ROADS if roads is None else {tuple(r) for r in roads}
        on_exit = tuple(ego.lane_index[:2]) in exits
        self._arrived = bool(getattr(self, "_arrived", False) or on_exit)
        info["crashed"] = bool(ego.crashed)
        info["arrived"] = self._arrived
        info["on_exit_lane"] = on_exit
        info["speed"] = float(ego.speed)
        info["lane_index"] = lane_json(ego.lane_index)
        info["raw_reward"] = self.raw_reward(info["rewards"])
        info.update(getattr(self, "scenario", {}))
        return info


def make_env(obs: str = "grid", **config_overrides) -> UwdtRoundaboutEnv:
    """A fresh env with observation `obs` ("grid" | "kinematics" | "none"); keyword arguments
    override config keys (e.g. force_n_circ=0, neighbour_vehicles_connected_lanes=True)."""
    if obs not in OBSERVATIONS:
        raise ValueError(f"obs must be one of {sorted(OBSERVATIONS)}, not {obs!r}")
    config = {"observation": copy.deepcopy(OBSERVATIONS[obs])}
    config.update(config_overrides)
    return UwdtRoundaboutEnv(config=config)


# ==================================================================== golden-trace export
def _plain(x):
    """JSON-ready copy: numpy scalars to Python, tuples/arrays to lists (ints stay ints)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    return x


def lane_json(index) -> list | None:
    """[from, to, id] with id an int or None."""
    if index is None:
        return None
    return [index[0], index[1], None if index[2] is None else int(index[2])]


def _xy(v) -> list[float]:
    return [float(v[0]), float(v[1])]


CONTROLLER_PARAMS = ("TAU_ACC", "TAU_HEADING", "TAU_LATERAL", "TAU_PURSUIT", "KP_A", "KP_HEADING",
                     "KP_LATERAL", "MAX_STEERING_ANGLE", "DELTA_SPEED", "LENGTH", "WIDTH",
                     "MAX_SPEED", "MIN_SPEED")
IDM_PARAMS = ("ACC_MAX", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "DISTANCE_WANTED", "TIME_WANTED",
              "DELTA", "DELTA_RANGE", "POLITENESS", "LANE_CHANGE_MIN_ACC_GAIN",
              "LANE_CHANGE_MAX_BRAKING_IMPOSED", "LANE_CHANGE_DELAY")


def vehicle_json(env, i: int, full: bool = False) -> dict:
    """State of road.vehicles[i] (SCHEMA.md: VehicleState; with full=True: VehicleFull)."""
    v = env.road.vehicles[i]
    s, r = v.lane.local_coordinates(v.position)
    roles = getattr(env, "roles", [])
    out = {
        "id": i,
        "role": roles[i] if i < len(roles) else None,
        "position": _xy(v.position),
        "heading": float(v.heading),
        "speed": float(v.speed),
        "lane_index": lane_json(v.lane_index),
        "longitudinal": float(s),
        "lateral": float(r),
        "crashed": bool(v.crashed),
    }
    if isinstance(v, ControlledVehicle):
        out["target_lane_index"] = lane_json(v.target_lane_index)
        out["target_speed"] = float(v.target_speed)
        out["route"] = [lane_json(x) for x in v.route or []]
    out["action"] = {name: float(value) for name, value in v.action.items()}
    if isinstance(v, IDMVehicle):
        out["timer"] = float(v.timer)
    if isinstance(v, MDPVehicle):
        out["speed_index"] = int(v.speed_index)
    if not full:
        return out
    route = getattr(v, "route", None)
    out["class"] = f"{type(v).__module__}.{type(v).__qualname__}"
    out["destination"] = route[-1][1] if route else None
    out["destination_position"] = _xy(v.destination)
    out["on_road"] = bool(v.on_road)
    out["impact"] = None if v.impact is None else _xy(v.impact)
    out["controller_params"] = {k: _plain(getattr(v, k)) for k in CONTROLLER_PARAMS}
    if isinstance(v, IDMVehicle):
        params = {}
        for k in IDM_PARAMS:
            value = getattr(v, k)
            params[k] = [float(x) for x in value] if np.ndim(value) else float(value)
        out["idm_params"] = params
        out["enable_lane_change"] = bool(v.enable_lane_change)
    if isinstance(v, MDPVehicle):
        out["target_speeds"] = [float(x) for x in v.target_speeds]
    return out


def step_state_json(env) -> dict:
    """env.time, env.steps and every vehicle's state, in road.vehicles order."""
    return {
        "time": float(env.time),
        "sim_steps": int(env.steps),
        "vehicles": [vehicle_json(env, i) for i in range(len(env.road.vehicles))],
    }


def initial_state_json(env, seed: int | None = None) -> dict:
    """SCHEMA.md InitialState: config (rendering keys left out), scenario counts, roles and the
    full state of every vehicle right after reset."""
    config = {k: v for k, v in env.config.items() if not k.startswith("screen")}
    return {
        "seed": seed,
        "highway_env_version": highway_env.__version__,
        "config": _plain(config),
        "scenario": _plain(env.scenario),
        "roles": list(env.roles),
        "time": float(env.time),
        "sim_steps": int(env.steps),
        "vehicles": [vehicle_json(env, i, full=True) for i in range(len(env.road.vehicles))],
    }


def _lane_geometry(lane) -> dict:
    common = {
        "width": float(lane.width),
        "length": float(lane.length),
    }
    tail = {
        "line_types": [int(t) for t in lane.line_types],
        "speed_limit": float(lane.speed_limit),
        "forbidden": bool(lane.forbidden),
    }
    if isinstance(lane, CircularLane):
        return {
            "type": "CircularLane",
            "center": _xy(lane.center),
            "radius": float(lane.radius),
            "start_phase": float(lane.start_phase),
            "end_phase": float(lane.end_phase),
            "clockwise": bool(lane.clockwise),
            "direction": int(lane.direction),
            **common,
            **tail,
        }
    if isinstance(lane, StraightLane):  # SineLane is a StraightLane plus a sine
        head = {"type": type(lane).__name__, "start": _xy(lane.start), "end": _xy(lane.end)}
        if isinstance(lane, SineLane):
            head.update(amplitude=float(lane.amplitude), pulsation=float(lane.pulsation),
                        phase=float(lane.phase))
        return {**head, **common, "heading": float(lane.heading), **tail}
    raise TypeError(f"no JSON form for {type(lane).__name__}")


def network_json(network) -> list[dict]:
    """Every lane in graph iteration order (the order the closest-lane argmin and the on_road
    layer iterate: the first minimum wins)."""
    return [
        {"index": [a, b, i], **_lane_geometry(lane)}
        for a, targets in network.graph.items()
        for b, lanes in targets.items()
        for i, lane in enumerate(lanes)
    ]


def json_text(obj) -> str:
    """The traces' JSON form: compact, no NaN, floats as Python's shortest round-trip repr."""
    return json.dumps(_plain(obj), separators=(",", ":"), allow_nan=False)


def write_json(obj, path: str) -> None:
    with open(path, "w") as f:
        f.write(json_text(obj))
