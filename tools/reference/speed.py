#!/usr/bin/env python3
"""
Decision-step throughput of highway-env 1.12.1 on the UWDT roundabout scenario (scenario.py
beside this file), single process; the Python side of `uwdt bench sim --reference-python PY`.

    PY tools/reference/speed.py [--steps 200] [--runs 3] [--out speed.json]

For each observation ("grid": the paper's 4x50x41 OccupancyGrid, "kinematics": stock
roundabout-v0 Kinematics, "none": no observation) and each run r = 0 .. runs-1: a fresh
make_env(obs), reset(seed=50000 + 1000 r), then `steps` decision steps with actions from
numpy.random.default_rng(r).integers(0, 5); when an episode ends the env is reset with the next
seed.  Only env.step is timed for the step rate; resets are timed apart.  After the run,
observe() alone is timed 20 times on the final state.

JSON written to --out (keys read by src/bench_cmd.rs: obs.grid.median_steps_per_s and
obs.none.median_steps_per_s):

  steps_per_run, runs, loadavg_start, loadavg_end,
  obs.<grid|kinematics|none>: median_steps_per_s, median_ms_per_step, median_observe_ms,
      median_ms_per_reset (medians over runs) and runs: [{steps_per_s, ms_per_step, resets,
      ms_per_reset, observe_ms, mean_vehicles}]

One summary line per observation goes to stdout.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from time import perf_counter

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenario import make_env  # noqa: E402

OBS_KINDS = ("grid", "kinematics", "none")
OBSERVE_REPEATS = 20


def timed_run(obs: str, steps: int, run: int) -> dict:
    env = make_env(obs)
    actions = np.random.default_rng(run)
    first_seed = 50_000 + 1000 * run
    seed = first_seed
    env.reset(seed=seed)
    step_s = reset_s = 0.0
    vehicles = 0
    for _ in range(steps):
        action = int(actions.integers(0, 5))
        t0 = perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        step_s += perf_counter() - t0
        vehicles += len(env.road.vehicles)
        if terminated or truncated:
            seed += 1
            t0 = perf_counter()
            env.reset(seed=seed)
            reset_s += perf_counter() - t0
    t0 = perf_counter()
    for _ in range(OBSERVE_REPEATS):
        env.observation_type.observe()
    observe_s = (perf_counter() - t0) / OBSERVE_REPEATS
    resets = seed - first_seed
    return {
        "steps_per_s": steps / step_s,
        "ms_per_step": 1000 * step_s / steps,
        "resets": resets,
        "ms_per_reset": 1000 * reset_s / max(1, resets),
        "observe_ms": 1000 * observe_s,
        "mean_vehicles": vehicles / steps,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=200, help="decision steps per run (default 200)")
    ap.add_argument("--runs", type=int, default=3, help="runs per observation (default 3)")
    ap.add_argument("--out", default="speed.json", help="JSON output file (default ./speed.json)")
    args = ap.parse_args()
    if args.steps < 1 or args.runs < 1:
        ap.error("--steps and --runs must be at least 1")

    result = {"steps_per_run": args.steps, "runs": args.runs, "loadavg_start": list(os.getloadavg()), "obs": {}}
    for obs in OBS_KINDS:
        runs = [timed_run(obs, args.steps, r) for r in range(args.runs)]
        med = lambda key: statistics.median(r[key] for r in runs)  # noqa: E731
        result["obs"][obs] = {
            "median_steps_per_s": med("steps_per_s"),
            "median_ms_per_step": med("ms_per_step"),
            "median_observe_ms": med("observe_ms"),
            "median_ms_per_reset": med("ms_per_reset"),
            "runs": runs,
        }
        o = result["obs"][obs]
        print(f"{obs:<10} {o['median_steps_per_s']:7.1f} decision steps/s  ({o['median_ms_per_step']:.2f} ms/step, "
              f"observe {o['median_observe_ms']:.2f} ms, reset {o['median_ms_per_reset']:.1f} ms)  "
              f"runs: {[round(r['steps_per_s'], 1) for r in runs]}", flush=True)
    result["loadavg_end"] = list(os.getloadavg())
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
