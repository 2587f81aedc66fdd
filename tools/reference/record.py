#!/usr/bin/env python3
"""
Golden-trace recorder for the UWDT roundabout scenario (scenario.py beside this file, on
highway-env 1.12.1).  Writes traces in the schema of tests/fixtures/golden/SCHEMA.md, and
checks stored traces bit for bit.

    PY=venv/bin/python                                  # a venv with highway-env==1.12.1
    $PY tools/reference/record.py --out DIR             # the golden set: seeds 0 1 4 11 21 24
                                                        #   x idle/faster/scripted/random + solo_*
    $PY tools/reference/record.py --out DIR --seeds 100 101 --policies idle faster
    $PY tools/reference/record.py --out DIR --seeds 5 --set neighbour_vehicles_connected_lanes=true
    $PY tools/reference/record.py --check tests/fixtures/golden

Recording writes, per (seed, policy): <name>.json (initial state of every vehicle, then for
every decision step the action, reward, info, every vehicle's state after the step and a
compact row per vehicle after each of the step's 7 simulation frames) and <name>_grid.npy
(float32 (K, 4, 50, 41): the occupancy grids at the steps in the trace's grid_steps, 0 = the
observation returned by reset); then index.json, network.json (the lanes in graph order) and
primitives.json (point evaluations of highway-env's low-level functions).  Each trace uses a
fresh make_env("grid", **overrides) and reset(seed=seed).

--check DIR re-records every trace listed in DIR/index.json (its seed, policy, name and
env_overrides; --set adds overrides for the whole folder) and compares the JSON text and the
.npy bytes with the stored files; network.json and primitives.json are re-made and compared
too when DIR has them.  Exit status 0 iff everything is byte-identical.

Policies (action ids 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER): idle (1 always),
faster (3), slower (4), scripted (the fixed 22-action sequence SCRIPTED below, with lane and
speed changes), random (numpy.random.default_rng(10000 + seed).integers(0, 5, 22)).  A trace
stops at the first terminated or truncated step.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenario import (  # noqa: E402
    ACTION_NAMES,
    FASTER,
    IDLE,
    LANE_LEFT,
    LANE_RIGHT,
    SLOWER,
    initial_state_json,
    json_text,
    lane_json,
    make_env,
    network_json,
    step_state_json,
)

N_DECISIONS = 22
GOLDEN_SEEDS = [0, 1, 4, 11, 21, 24]
TRACE_POLICIES = ["idle", "faster", "scripted", "random"]
POLICIES = TRACE_POLICIES + ["slower"]
# grids are kept after these steps (0 = reset), and after the last step
GRID_STEPS = (0, 1, 2, 5, 10, 15, 21)
F, I, L, R, S = FASTER, IDLE, LANE_LEFT, LANE_RIGHT, SLOWER
SCRIPTED = (F, I, I, L, I, L, I, I, R, I, S, I, F, L, I, R, I, I, S, I, F, I)
SOLO = {"force_n_circ": 0, "force_n_interact": 0, "exit_longitudinals": []}  # the ego alone
FRAME_FIELDS = ["x", "y", "heading", "speed", "crashed", "lane_from", "lane_to", "lane_id"]


def planned_actions(policy: str, seed: int) -> list[int]:
    fixed = {"idle": IDLE, "faster": FASTER, "slower": SLOWER}
    if policy in fixed:
        return [fixed[policy]] * N_DECISIONS
    if policy == "scripted":
        return list(SCRIPTED)
    if policy == "random":
        return [int(a) for a in np.random.default_rng(10_000 + seed).integers(0, 5, size=N_DECISIONS)]
    raise ValueError(f"unknown policy {policy!r}")


def trace_specs(seeds: list[int] | None, policies: list[str]) -> list[dict]:
    """The golden set when seeds is None (with the four solo_* traces), else seeds x policies."""
    specs = [dict(seed=s, policy=p) for s in (seeds if seeds is not None else GOLDEN_SEEDS) for p in policies]
    if seeds is None:
        specs += [dict(seed=0, policy=p, env_overrides=dict(SOLO), name=f"solo_{p}")
                  for p in ("idle", "faster", "scripted", "slower")]
    return specs


class FrameRows:
    """Collects one compact row per vehicle after every Road.step (= simulation frame)."""

    def __init__(self, road):
        self.rows: list = []
        inner = road.step

        def stepped(dt):
            inner(dt)
            self.rows.append([self._row(v) for v in road.vehicles])

        road.step = stepped

    @staticmethod
    def _row(v) -> list:
        li = v.lane_index
        return [float(v.position[0]), float(v.position[1]), float(v.heading), float(v.speed),
                int(bool(v.crashed)), li[0], li[1], int(li[2])]

    def take(self) -> list:
        rows, self.rows = self.rows, []
        return rows


def record_trace(seed: int, policy: str, env_overrides: dict | None = None, name: str | None = None,
                 make=make_env) -> tuple[dict, np.ndarray]:
    """One trace (dict in the SCHEMA.md layout) and its grids (float32 (K, 4, 50, 41))."""
    env = make("grid", **(env_overrides or {}))
    obs, info0 = env.reset(seed=seed)
    initial = initial_state_json(env, seed=seed)
    frames = FrameRows(env.road)  # the road is rebuilt by reset, so hook it afterwards
    actions = planned_actions(policy, seed)
    grids, grid_steps, steps = [np.array(obs, copy=True)], [0], []
    for t, action in enumerate(actions, start=1):
        obs, reward, terminated, truncated, info = env.step(action)
        state = step_state_json(env)
        steps.append({
            "step": t,
            "action": int(action),
            "action_name": ACTION_NAMES[action],
            "reward": float(reward),
            "raw_reward": float(info["raw_reward"]),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
            "info": {
                "crashed": info["crashed"],
                "arrived": info["arrived"],
                "on_exit_lane": info["on_exit_lane"],
                "speed": info["speed"],
                "lane_index": info["lane_index"],
                "rewards": {k: float(v) for k, v in info["rewards"].items()},
            },
            "time": state["time"],
            "sim_steps": state["sim_steps"],
            "vehicles": state["vehicles"],
            "frames": frames.take(),
        })
        done = terminated or truncated
        if t in GRID_STEPS or done:
            grids.append(np.array(obs, copy=True))
            grid_steps.append(t)
        if done:
            break
    env.close()
    name = name or f"seed{seed}_{policy}"
    trace = {
        "schema_version": 1,
        "name": name,
        "seed": seed,
        "policy": policy,
        "planned_actions": actions,
        "applied_actions": [st["action"] for st in steps],
        "n_steps": len(steps),
        "terminated": steps[-1]["terminated"],
        "truncated": steps[-1]["truncated"],
        "initial_state": initial,
        "initial_info": {
            "crashed": bool(info0["crashed"]),
            "arrived": bool(info0["arrived"]),
            "speed": float(info0["speed"]),
            "lane_index": info0["lane_index"],
        },
        "frame_row_fields": list(FRAME_FIELDS),
        "grid_file": f"{name}_grid.npy",
        "grid_steps": grid_steps,
        "steps": steps,
    }
    return trace, np.stack(grids).astype(np.float32)


def index_entry(trace: dict, env_overrides: dict | None) -> dict:
    scen = trace["initial_state"]["scenario"]
    last = trace["steps"][-1]["info"]
    return {
        "name": trace["name"],
        "file": trace["name"] + ".json",
        "grid_file": trace["grid_file"],
        "seed": trace["seed"],
        "policy": trace["policy"],
        "env_overrides": dict(env_overrides or {}),
        "n_circ": scen["n_circ"],
        "n_interact": scen["n_interact"],
        "n_vehicles": scen["n_vehicles"],
        "n_steps": trace["n_steps"],
        "crashed": last["crashed"],
        "arrived": last["arrived"],
        "grid_steps": trace["grid_steps"],
    }


# ------------------------------------------------------------------------- primitives.json
def primitives(make=make_env) -> dict:
    """Point evaluations of highway-env's lane geometry, closest-lane search, speed index,
    polygon collision test, IDM, not_zero and wrap_to_pi, from default_rng(7) on the road of a
    solo reset(seed=0).  The draws happen in the order written here."""
    from highway_env import utils
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.kinematics import Vehicle

    env = make("grid", force_n_circ=0, force_n_interact=0)
    env.reset(seed=0)
    net = env.road.network
    rng = np.random.default_rng(7)
    xy = lambda p: [float(p[0]), float(p[1])]  # noqa: E731

    lanes = []
    for a, targets in net.graph.items():
        for b, lane_list in targets.items():
            for i, lane in enumerate(lane_list):
                samples = []
                for s in np.linspace(-5.0, lane.length + 5.0, 7):
                    s = float(s)
                    r = float(rng.uniform(-3, 3))
                    p = lane.position(s, r)
                    q = p + rng.normal(size=2) * 2.0
                    h = float(rng.uniform(-np.pi, np.pi))
                    samples.append({
                        "s": s, "r": r, "position": xy(p), "heading_at": float(lane.heading_at(s)),
                        "query": xy(q), "query_heading": h,
                        "local_coordinates": xy(lane.local_coordinates(q)),
                        "distance": float(lane.distance(q)),
                        "distance_with_heading": float(lane.distance_with_heading(q, h)),
                        "on_lane": bool(lane.on_lane(q)),
                        "on_lane_margin1": bool(lane.on_lane(q, margin=1)),
                        "is_reachable_from": bool(lane.is_reachable_from(q)),
                        "after_end": bool(lane.after_end(q)),
                    })
                lanes.append({"index": [a, b, i], "samples": samples})

    closest = []
    for _ in range(200):
        near = rng.random() < 0.7  # most points near the ring, some anywhere on the map
        q = rng.uniform(-60, 60, size=2) if near else rng.uniform(-180, 180, size=2)
        h = float(rng.uniform(-4, 4))
        closest.append({"position": xy(q), "heading": h,
                        "lane_index": lane_json(net.get_closest_lane_index(q, h))})

    ego = env.vehicle
    speeds = [-3, 0, 2, 3.99, 4, 4.01, 6, 7.99, 8, 10, 11.99, 12, 12.01, 14, 16, 20]
    speed_index = [{"speed": float(v), "index": int(ego.speed_to_index(v))} for v in speeds]

    dt = 1 / 15
    polygons = []
    for _ in range(100):
        c1 = rng.uniform(-5, 5, size=2)
        c2 = c1 + rng.uniform(-7, 7, size=2)
        h1, h2 = rng.uniform(-np.pi, np.pi, size=2)
        s1, s2 = rng.uniform(0, 16, size=2)
        va, vb = Vehicle(None, c1, h1, s1), Vehicle(None, c2, h2, s2)
        hit, will, shift = utils.are_polygons_intersecting(
            va.polygon(), vb.polygon(), va.velocity * dt, vb.velocity * dt)
        polygons.append({
            "a": {"position": c1.tolist(), "heading": float(h1), "speed": float(s1)},
            "b": {"position": c2.tolist(), "heading": float(h2), "speed": float(s2)},
            "dt": dt,
            "intersecting": bool(hit),
            "will_intersect": bool(will),
            "translation": None if shift is None else xy(shift),
        })

    idm = []
    straight = ("ser", "ses", 0)
    for _ in range(50):
        gap = float(rng.uniform(3, 60))
        v_back, v_front = rng.uniform(0, 18, size=2)
        delta = float(rng.uniform(3.5, 4.5))
        back = IDMVehicle.make_on_lane(env.road, straight, 10.0, speed=float(v_back))
        back.target_speed = float(rng.uniform(10, 25))
        back.DELTA = delta
        front = IDMVehicle.make_on_lane(env.road, straight, 10.0 + gap, speed=float(v_front))
        idm.append({
            "gap_centre_to_centre": gap,
            "speed": float(v_back),
            "front_speed": float(v_front),
            "target_speed": float(back.target_speed),
            "speed_limit": 20.0,
            "delta": delta,
            "desired_gap": float(back.desired_gap(back, front)),
            "acc_free": float(back.acceleration(back, None)),
            "acc": float(back.acceleration(back, front)),
        })

    return {
        "lanes": lanes,
        "closest_lane": closest,
        "speed_to_index": speed_index,
        "polygons": polygons,
        "idm": idm,
        "not_zero": [[x, float(utils.not_zero(x))] for x in [-1, -0.02, -0.01, -0.005, 0, 0.005, 0.01, 0.02, 1]],
        "wrap_to_pi": [[float(x), float(utils.wrap_to_pi(x))]
                       for x in [-10, -np.pi, -3, 0, 3, np.pi, 10, 7 * np.pi]],
    }


def network_file(make=make_env) -> dict:
    env = make("grid")
    env.reset(seed=0)
    return {"lanes": network_json(env.road.network)}


# ------------------------------------------------------------------------------ I/O, CLI
def npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def first_difference(old, new, path="") -> str | None:
    """Where two parsed JSON values first differ (types and float bits included)."""
    if type(old) is not type(new):
        return f"{path or '/'}: {type(old).__name__} vs {type(new).__name__}"
    if isinstance(old, dict):
        if list(old) != list(new):
            only_old = [k for k in old if k not in new]
            only_new = [k for k in new if k not in old]
            what = f"only stored {only_old}, only new {only_new}" if only_old or only_new else "key order"
            return f"{path or '/'}: keys differ ({what})"
        for k in old:
            d = first_difference(old[k], new[k], f"{path}/{k}")
            if d:
                return d
        return None
    if isinstance(old, list):
        if len(old) != len(new):
            return f"{path or '/'}: length {len(old)} vs {len(new)}"
        for i, (a, b) in enumerate(zip(old, new)):
            d = first_difference(a, b, f"{path}/{i}")
            if d:
                return d
        return None
    if isinstance(old, float):
        return None if old.hex() == new.hex() else f"{path}: {old!r} vs {new!r}"
    return None if old == new else f"{path}: {old!r} vs {new!r}"


def parse_sets(items: list[str]) -> dict:
    """KEY=VALUE with VALUE in JSON (true, 0, [], "text"); a bare word is taken as a string."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set wants KEY=VALUE, not {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def write_folder(out: str, specs: list[dict], extra: dict, make=make_env) -> None:
    os.makedirs(out, exist_ok=True)
    index = []
    for spec in specs:
        overrides = {**spec.get("env_overrides", {}), **extra}
        trace, grids = record_trace(spec["seed"], spec["policy"], overrides, spec.get("name"), make=make)
        with open(os.path.join(out, trace["name"] + ".json"), "w") as f:
            f.write(json_text(trace))
        with open(os.path.join(out, trace["grid_file"]), "wb") as f:
            f.write(npy_bytes(grids))
        e = index_entry(trace, overrides)
        index.append(e)
        print(f"{e['name']:<20} steps={e['n_steps']:>2} crashed={e['crashed']!s:<5} "
              f"arrived={e['arrived']!s:<5} n_veh={e['n_vehicles']}", flush=True)
    for fname, obj in (("network.json", network_file(make)), ("primitives.json", primitives(make)),
                       ("index.json", {"traces": index})):
        with open(os.path.join(out, fname), "w") as f:
            f.write(json_text(obj))
    print(f"wrote {len(index)} traces + index.json, network.json, primitives.json to {out}")


def _same_file(path: str, data: bytes, parse) -> tuple[bool, str]:
    with open(path, "rb") as f:
        old = f.read()
    if old == data:
        return True, ""
    if parse is None:
        return False, "bytes differ"
    return False, first_difference(parse(old), parse(data)) or "same values, different text"


def check_folder(folder: str, extra: dict, make=make_env) -> int:
    """Re-record everything DIR/index.json lists; returns the number of mismatching files."""
    with open(os.path.join(folder, "index.json")) as f:
        entries = json.load(f)["traces"]
    as_json = lambda b: json.loads(b.decode())  # noqa: E731
    n_ok = 0
    for e in entries:
        overrides = {**e.get("env_overrides", {}), **extra}
        trace, grids = record_trace(e["seed"], e["policy"], overrides, e["name"], make=make)
        problems = []
        ok, why = _same_file(os.path.join(folder, e["file"]), json_text(trace).encode(), as_json)
        if not ok:
            problems.append(f"json: {why}")
        ok, why = _same_file(os.path.join(folder, e["grid_file"]), npy_bytes(grids), None)
        if not ok:
            stored = np.load(os.path.join(folder, e["grid_file"]))
            same = stored.shape == grids.shape and np.array_equal(stored, grids)
            problems.append("grid: " + ("same values, different .npy bytes" if same else "values differ"))
        mine = index_entry(trace, e.get("env_overrides", {}))
        summary = {k: v for k, v in e.items() if k in mine}
        d = first_difference(summary, {k: mine[k] for k in summary})
        if d:
            problems.append(f"index entry: {d}")
        n_ok += not problems
        print(f"{'OK' if not problems else 'MISMATCH':<8} {e['name']}" + "".join(f"\n    {p}" for p in problems),
              flush=True)
    bad_extra = 0
    for fname, build in (("network.json", network_file), ("primitives.json", primitives)):
        path = os.path.join(folder, fname)
        if os.path.exists(path):
            ok, why = _same_file(path, json_text(build(make)).encode(), as_json)
            bad_extra += not ok
            print(f"{'OK' if ok else 'MISMATCH':<8} {fname}" + ("" if ok else f"\n    {why}"))
    print(f"{n_ok}/{len(entries)} traces bit-identical (JSON text and .npy bytes) in {folder}"
          + ("" if not bad_extra else f"; {bad_extra} of network.json/primitives.json differ"))
    return (len(entries) - n_ok) + bad_extra


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", help="record into this folder")
    mode.add_argument("--check", metavar="DIR", help="re-record the traces DIR/index.json lists and compare")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="scenario seeds (default: the golden set 0 1 4 11 21 24, plus solo_* traces)")
    ap.add_argument("--policies", nargs="+", default=TRACE_POLICIES, choices=POLICIES)
    ap.add_argument("--set", dest="sets", action="extend", nargs="+", default=[], metavar="KEY=VALUE",
                    help="config overrides for every trace (VALUE in JSON), e.g. "
                         "neighbour_vehicles_connected_lanes=true or speed_reward=speed_index")
    args = ap.parse_args()
    extra = parse_sets(args.sets)
    if args.check:
        return 1 if check_folder(args.check, extra) else 0
    write_folder(args.out, trace_specs(args.seeds, args.policies), extra)
    return 0


if __name__ == "__main__":
    sys.exit(main())
