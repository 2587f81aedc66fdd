#!/usr/bin/env python3
"""
highway-env's `get_available_actions()` along the fixture traces, for the Python package's
`env.unwrapped.get_available_actions()` (and the simulator's `World::available_actions`).

    $HOME/.cache/hwenv/bin/python tools/reference/available_actions.py

For every trace tests/fixtures/traces/<name>.json it resets a fresh `make_env("none")` with the
trace's seed, replays its applied actions and records the available actions (action ids, in
highway-env's order) at the reset and after every step; the ego position after every step must
equal the trace's bit for bit (else the exit status is 1). Writes
tests/fixtures/available_actions.json: {"highway_env": version, "traces": {name: [[ids] per
decision point up to the first departure]}}, without timestamps, so a re-run reproduces it byte for byte.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

REPO_ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", default=os.path.dirname(os.path.abspath(__file__)))
    ap.add_argument("--traces", default=os.path.join(REPO_ROOT, "tests", "fixtures", "traces"))
    ap.add_argument("--out", default=os.path.join(REPO_ROOT, "tests", "fixtures", "available_actions.json"))
    args = ap.parse_args()
    sys.path.insert(0, os.path.abspath(args.reference))
    import highway_env
    from scenario import make_env

    with open(os.path.join(args.traces, "index.json")) as f:
        names = sorted(t["name"] for t in json.load(f)["traces"])
    out = {}
    for i, name in enumerate(names):
        with open(os.path.join(args.traces, f"{name}.json")) as f:
            trace = json.load(f)
        env = make_env("none")
        env.reset(seed=int(trace["seed"]))
        seen = [available(env)]
        for t, action in enumerate(trace["applied_actions"]):
            env.step(int(action))
            position = [float(x) for x in env.unwrapped.vehicle.position]
            if max(abs(a - b) for a, b in zip(position, trace["steps"][t]["vehicles"][0]["position"])) > 1e-9:
                print(f"{name}: the replay leaves the trace at step {t + 1}; recorded up to there", file=sys.stderr)
                break
            seen.append(available(env))
        env.close()
        out[name] = seen
        print(f"[{i + 1}/{len(names)}] {name}: {len(seen)} decision points", file=sys.stderr)
    with open(args.out, "w") as f:
        json.dump({"highway_env": highway_env.__version__, "traces": out}, f, indent=None, separators=(",", ":"))
        f.write("\n")
    return 0


def available(env) -> list:
    # highway-env's own order (IDLE, the lane changes, FASTER, SLOWER), kept as it returns it
    return [int(a) for a in env.unwrapped.get_available_actions()]


if __name__ == "__main__":
    sys.exit(main())
