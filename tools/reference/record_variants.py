"""Record parity traces for two variants of the paper scenario (highway-env 1.12.1).

Made tests/fixtures/traces_v1 and tests/fixtures/traces_speed_index (seeds 100..102 of
the output were copied there; see tests/fixtures/README.md).  Uses record.py and
scenario.py beside this file; needs a venv with highway-env==1.12.1.

    venv/bin/python tools/reference/record_variants.py plain       [--out-root DIR] -> DIR/traces_plain/
    venv/bin/python tools/reference/record_variants.py v1          [--out-root DIR] -> DIR/traces_v1/
        (neighbour_vehicles_connected_lanes = True: highway-env's roundabout-v1 neighbour search)
    venv/bin/python tools/reference/record_variants.py speedindex  [--out-root DIR] -> DIR/traces_speedindex/
        (speed_reward = "speed_index": stock roundabout-v0's speed term speed_index / 2)
    venv/bin/python tools/reference/record_variants.py calibrated  [--out-root DIR] -> DIR/traces_calibrated/
        (the calibrated scenario: interacting window [36, 80] m, the speed index, the exit straight)

Seeds 100..109 x policies idle, faster, scripted, random (--seeds to choose others); DIR
defaults to the working folder.  Each variant is one config override, recorded in the trace's
initial_state.config and in index.json's env_overrides, so `record.py --check DIR/<folder>`
verifies a folder made here as it is.  (The committed tests/fixtures/traces_speed_index was made
by an earlier recorder whose index lists no override: check it with
`record.py --check tests/fixtures/traces_speed_index --set speed_reward=speed_index`.)
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import record  # noqa: E402

POLICIES = ["idle", "faster", "scripted", "random"]

VARIANTS = {
    "plain": ("traces_plain", {}),
    "v1": ("traces_v1", {"neighbour_vehicles_connected_lanes": True}),
    "speedindex": ("traces_speedindex", {"speed_reward": "speed_index"}),
    # the calibrated scenario's three keys (docs/scenario.md)
    "calibrated": (
        "traces_calibrated",
        {
            "interact_upstream_range": [36.0, 80.0],
            "speed_reward": "speed_index",
            "arrival_roads": [["nxs", "nxr"]],
        },
    ),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("variant", choices=sorted(VARIANTS))
    ap.add_argument("--out-root", default=os.getcwd(), help="parent of the output folder (default: cwd)")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(100, 110)))
    args = ap.parse_args()
    folder, overrides = VARIANTS[args.variant]
    specs = [dict(seed=s, policy=p) for s in args.seeds for p in POLICIES]
    record.write_folder(os.path.join(args.out_root, folder), specs, dict(overrides))


if __name__ == "__main__":
    main()
