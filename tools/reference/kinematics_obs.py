#!/usr/bin/env python3
"""
Kinematics-observation fixtures for the UWDT roundabout scenario, recorded on the Python
reference (highway-env 1.12.1 + tools/reference/scenario.py).

    $HOME/.cache/hwenv/bin/python tools/reference/kinematics_obs.py

For every golden trace tests/fixtures/traces/seed<S>_<policy>.json (S in 100..119, policy in
idle, faster, scripted, random; --seeds and --policies choose others) it

  1. reads the trace JSON ("name", "seed", "applied_actions"),
  2. creates a fresh `make_env("kinematics")` (the paper env with the stock roundabout-v0
     Kinematics observation: absolute coordinates, features_range x,y in [-100, 100],
     vx,vy in [-15, 15], everything else the highway-env default),
  3. records the observation returned by `env.reset(seed=seed)` and the one returned by
     `env.step(a)` for every a in applied_actions, stopping at the first terminated or
     truncated step (asserting that this happens exactly after len(applied_actions) steps),
  4. saves them as float32 `(n_steps + 1, 5, 5)` to
     tests/fixtures/kinematics/<name>_kin.npy (row 0 = reset; row t = after step t;
     axis 1 = observed vehicle, ego first; axis 2 = feature [presence, x, y, vx, vy]).

It also checks that the Kinematics env runs the same simulation as the grid env that
recorded the traces (record.py): after every step the ego position (env.vehicle.position)
must equal the trace's step["vehicles"][0]["position"] bit for bit, and terminated /
truncated must equal the trace's.  Mismatches are reported (stderr and index.json) and make
the exit status 1; the files are still written.

tests/fixtures/kinematics/index.json gets, besides one entry per trace (name, file, seed,
policy, n_obs = n_steps + 1, n_steps, terminated, truncated, ego_position_match_last_step,
ego_position_match_all_steps, mismatches), the versions used and the exact observation
config: env.config["observation"] as highway-env saw it, and the attributes
of env.observation_type after the first observe() (features, vehicles_count, absolute, order,
normalize, clip, see_behind, observe_intentions, include_obstacles, features_range), plus
env.PERCEPTION_DISTANCE (the radius of road.close_objects_to).  The file holds no timestamps,
so a re-run with the same versions reproduces every file byte for byte.

Single process, sequential (about 1 min); progress on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys

REPO_ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
DEFAULT_REFERENCE = os.path.dirname(os.path.abspath(__file__))  # scenario.py beside this file
DEFAULT_TRACES = os.path.join(REPO_ROOT, "tests", "fixtures", "traces")
DEFAULT_OUT = os.path.join(REPO_ROOT, "tests", "fixtures", "kinematics")

POLICIES = ["idle", "faster", "scripted", "random"]
OBS_ATTRIBUTES = [
    "features",
    "vehicles_count",
    "absolute",
    "order",
    "normalize",
    "clip",
    "see_behind",
    "observe_intentions",
    "include_obstacles",
    "features_range",
]


def _plain(x):
    """JSON-friendly copy of a config value (numpy scalars/arrays, tuples -> lists)."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


def observation_config(env) -> dict:
    """The observation settings in effect (call after the first observe())."""
    ot = env.observation_type
    return {
        "env_config_observation": _plain(env.config["observation"]),
        "observation_type_class": type(ot).__module__ + "." + type(ot).__qualname__,
        "attributes": {k: _plain(getattr(ot, k)) for k in OBS_ATTRIBUTES},
        "perception_distance": float(env.PERCEPTION_DISTANCE),
        "observation_space": {
            "shape": list(env.observation_space.shape),
            "dtype": str(env.observation_space.dtype),
        },
    }


def record(make_env, np, trace: dict):
    """Run one trace in a fresh Kinematics env.  Returns (obs array, entry, obs config)."""
    seed = int(trace["seed"])
    actions = [int(a) for a in trace["applied_actions"]]
    steps = trace["steps"]
    assert len(steps) == len(actions), (trace["name"], len(steps), len(actions))

    env = make_env("kinematics")
    obs, _info = env.reset(seed=seed)
    obs_cfg = observation_config(env)  # features_range is final after the first observe()
    observations = [np.asarray(obs, dtype=np.float32)]

    mismatches = []  # (step, what, ours, trace's)
    terminated = truncated = False
    n = 0
    for t, action in enumerate(actions, start=1):
        assert not (terminated or truncated), f"{trace['name']}: episode ended before step {t}"
        obs, _r, terminated, truncated, _info = env.step(action)
        observations.append(np.asarray(obs, dtype=np.float32))
        n = t
        ref = steps[t - 1]
        ours_pos = [float(env.vehicle.position[0]), float(env.vehicle.position[1])]
        if ours_pos != ref["vehicles"][0]["position"]:
            mismatches.append((t, "ego_position", ours_pos, ref["vehicles"][0]["position"]))
        if (bool(terminated), bool(truncated)) != (bool(ref["terminated"]), bool(ref["truncated"])):
            mismatches.append(
                (t, "terminated/truncated", [bool(terminated), bool(truncated)],
                 [bool(ref["terminated"]), bool(ref["truncated"])])
            )
    env.close()

    # the episode must end exactly at the last applied action, as in the trace
    assert terminated or truncated, f"{trace['name']}: not done after {n} steps"
    assert n == len(actions), (trace["name"], n, len(actions))

    arr = np.stack(observations).astype(np.float32)
    assert arr.shape == (len(actions) + 1, 5, 5), (trace["name"], arr.shape)
    last_ok = not any(m[0] == n and m[1] == "ego_position" for m in mismatches)
    entry = {
        "name": trace["name"],
        "file": f"{trace['name']}_kin.npy",
        "seed": seed,
        "policy": trace.get("policy"),
        "n_obs": int(arr.shape[0]),
        "n_steps": n,
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "ego_position_match_last_step": last_ok,
        "ego_position_match_all_steps": not any(m[1] == "ego_position" for m in mismatches),
        "mismatches": [
            {"step": s, "what": w, "kinematics_env": a, "trace": b} for (s, w, a, b) in mismatches
        ],
    }
    return arr, entry, obs_cfg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", default=DEFAULT_REFERENCE,
                    help="folder holding scenario.py (default: this script's folder, %(default)s)")
    ap.add_argument("--traces", default=DEFAULT_TRACES, help="dir with the trace JSONs (default: %(default)s)")
    ap.add_argument("--out", default=DEFAULT_OUT, help="output dir (default: %(default)s)")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(100, 120)))
    ap.add_argument("--policies", nargs="+", default=POLICIES, choices=POLICIES)
    args = ap.parse_args()

    sys.path.insert(0, os.path.abspath(args.reference))
    import numpy as np
    import highway_env
    import gymnasium
    from scenario import make_env

    os.makedirs(args.out, exist_ok=True)
    entries = []
    obs_cfg_all = None
    n_bad = 0
    for seed in args.seeds:
        for policy in args.policies:
            path = os.path.join(args.traces, f"seed{seed}_{policy}.json")
            with open(path) as f:
                trace = json.load(f)
            assert trace["seed"] == seed, (path, trace["seed"])
            arr, entry, obs_cfg = record(make_env, np, trace)
            if obs_cfg_all is None:
                obs_cfg_all = obs_cfg
            elif obs_cfg != obs_cfg_all:
                raise AssertionError(f"{trace['name']}: observation config differs between envs")
            np.save(os.path.join(args.out, entry["file"]), arr)
            entries.append(entry)
            status = "ok" if not entry["mismatches"] else f"{len(entry['mismatches'])} MISMATCH(ES)"
            n_bad += bool(entry["mismatches"])
            print(f"{entry['name']}: {entry['n_obs']} obs, {status}", file=sys.stderr)
            for m in entry["mismatches"]:
                print(f"    step {m['step']} {m['what']}: kinematics env {m['kinematics_env']}"
                      f" vs trace {m['trace']}", file=sys.stderr)

    index = {
        "description": "highway-env Kinematics observations along the golden traces; "
        "<name>_kin.npy is float32 (n_steps + 1, vehicles_count, len(features)); "
        "row 0 = observation returned by reset(seed), row t = observation returned by step t",
        "command": "tools/reference/kinematics_obs.py",
        "versions": {
            "highway_env": highway_env.__version__,
            "numpy": np.__version__,
            "gymnasium": gymnasium.__version__,
            "python": platform.python_version(),
        },
        "observation": obs_cfg_all,
        "all_ego_positions_match": n_bad == 0,
        "traces": entries,
    }
    with open(os.path.join(args.out, "index.json"), "w") as f:
        json.dump(index, f, indent=1)
        f.write("\n")
    print(f"wrote {len(entries)} observation files + index.json to {args.out}; "
          f"{n_bad} trace(s) with mismatches", file=sys.stderr)
    print(json.dumps(obs_cfg_all, indent=1))
    return 1 if n_bad else 0


if __name__ == "__main__":
    sys.exit(main())
