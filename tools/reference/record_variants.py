"""Record parity traces for two variants of the paper env (highway-env 1.12.1).

Made tests/fixtures/traces_v1 and tests/fixtures/traces_speed_index (seeds 100..102 of
the output were copied there; see tests/fixtures/README.md). Needs the reference scenario
(paper_env.py, golden.py) in the folder $UWDT_REFERENCE names, and a venv with
highway-env==1.12.1.

    venv/bin/python record_variants.py plain       -> traces_plain/
    venv/bin/python record_variants.py v1          -> traces_v1/          (neighbour_vehicles_connected_lanes=True)
    venv/bin/python record_variants.py speedindex  -> traces_speedindex/  (stock speed-index speed reward)

Seeds 100..109 x policies idle, faster, scripted, random. Uses golden.record() from
/work/shared/reference; for the speedindex variant golden.make_env is monkeypatched so that
record() builds the subclass below.
"""
import json
import os
import shutil
import sys

REF = os.environ.get("UWDT_REFERENCE")
if not REF:
    sys.exit("set UWDT_REFERENCE to the folder holding the reference scenario (paper_env.py, golden.py)")
sys.path.insert(0, REF)

import numpy as np  # noqa: E402

import golden  # noqa: E402
import paper_env  # noqa: E402
from highway_env.vehicle.controller import MDPVehicle  # noqa: E402

HERE = os.getcwd()  # outputs go to the working folder
SEEDS = list(range(100, 110))
POLICIES = ["idle", "faster", "scripted", "random"]


class SpeedIndexPaperEnv(paper_env.PaperRoundaboutEnv):
    """Paper env, but the speed term is stock roundabout-v0's speed_index / (n - 1)."""

    def _rewards(self, action):
        r = super()._rewards(action)
        r["high_speed_reward"] = float(
            MDPVehicle.get_speed_index(self.vehicle) / (MDPVehicle.DEFAULT_TARGET_SPEEDS.size - 1)
        )
        return r


def make_speedindex_env(obs="grid", **overrides):
    obs_cfg = {"grid": paper_env.GRID_OBS, "kinematics": paper_env.KINEMATICS_OBS, "none": paper_env.NONE_OBS}[obs]
    cfg = {"observation": dict(obs_cfg)}
    cfg.update(overrides)
    return SpeedIndexPaperEnv(config=cfg)


VARIANTS = {
    "plain": dict(folder="traces_plain", overrides={}, extra_config={}),
    "v1": dict(folder="traces_v1", overrides={"neighbour_vehicles_connected_lanes": True}, extra_config={}),
    "speedindex": dict(folder="traces_speedindex", overrides={}, extra_config={"speed_reward": "speed_index"}),
}


def main(variant):
    spec = VARIANTS[variant]
    out = os.path.join(HERE, spec["folder"])
    os.makedirs(out, exist_ok=True)
    if variant == "speedindex":
        golden.make_env = make_speedindex_env  # record() looks make_env up in golden's globals
    index = []
    for seed in SEEDS:
        for policy in POLICIES:
            trace, grids = golden.record(seed, policy, env_overrides=dict(spec["overrides"]) or None)
            cfg = trace["initial_state"]["config"]
            for k, v in spec["overrides"].items():
                assert k in cfg and cfg[k] == v, (k, cfg.get(k))
            cfg.update(spec["extra_config"])
            if variant == "plain":
                assert cfg["neighbour_vehicles_connected_lanes"] is False
            paper_env.dump_json(trace, os.path.join(out, trace["name"] + ".json"))
            np.save(os.path.join(out, trace["grid_file"]), grids)
            sc = trace["initial_state"]["scenario"]
            last = trace["steps"][-1]["info"]
            index.append({
                "name": trace["name"], "file": trace["name"] + ".json", "grid_file": trace["grid_file"],
                "seed": seed, "policy": policy, "env_overrides": dict(spec["overrides"]),
                "n_circ": sc["n_circ"], "n_interact": sc["n_interact"], "n_vehicles": sc["n_vehicles"],
                "n_steps": trace["n_steps"], "crashed": last["crashed"], "arrived": last["arrived"],
                "grid_steps": trace["grid_steps"],
            })
            print(f"{variant} {trace['name']:<18} steps={trace['n_steps']:>2} crashed={last['crashed']!s:<5} "
                  f"arrived={last['arrived']!s:<5} n_veh={sc['n_vehicles']} "
                  f"rewards={sorted(set(round(s['reward'], 4) for s in trace['steps']))}", flush=True)
    paper_env.dump_json({"traces": index}, os.path.join(out, "index.json"))
    for f in ("network.json", "primitives.json"):
        shutil.copy(os.path.join(REF, "golden", f), os.path.join(out, f))


if __name__ == "__main__":
    main(sys.argv[1])
