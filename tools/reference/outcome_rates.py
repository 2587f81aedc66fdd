#!/usr/bin/env python3
"""
Outcome-rate reference for the UWDT roundabout scenario, measured on the Python
reference (highway-env 1.12.1 + tools/reference/scenario.py; --reference DIR takes scenario.py
from another folder).

    $HOME/.cache/hwenv/bin/python tools/reference/outcome_rates.py --seeds 1000

For every policy (--policies, default all four) and every seed K..K+N-1 (--seed-start K,
default 0; --seeds N, default 1000) it runs one episode of `make_env("none")`
(no observation is computed; the dynamics are identical to the grid env) from
`env.reset(seed=seed)` until `terminated or truncated` (at most 22 decision steps).

Policies (action ids: 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER):
  idle    action 1 at every step
  faster  action 3 at every step
  slower  action 4 at every step
  random  actions = numpy.random.default_rng(seed + 777).integers(0, 5, size=22),
          drawn once per episode before the first step (a fresh generator per episode);
          step t (1-based) applies actions[t-1].  Note: the "random" traces (record.py) use
          a different stream (default_rng(10000 + seed)), so they are not comparable
          one-to-one with this file's "random" episodes.

Per episode (reference_episodes.json; episodes[policy][i] has seed K + i):
  seed, n_circ, n_interact, n_interact_spawned   from env.scenario (== the info keys)
  crashed      info["crashed"] after the last step taken
  arrived      info["arrived"] after the last step taken (sticky flag of scenario.py)
  success      arrived and not crashed
  steps        number of decision steps taken (1..22)
  mean_speed   mean over the steps taken of info["speed"] (ego speed after each step)
  return       sum of the (normalized) rewards returned by env.step
  path_length  sum over decision steps of |ego position after the step - ego position
               before the step| (Euclidean chord per decision step of 7 frames; NOT
               speed * 0.5 s)

Per policy (reference_rates.json): episodes, collision_rate, exit_rate (= arrived,
crashed or not), success_rate, mean_speed (mean over episodes of the per-episode
mean speed) with mean_speed_std (population std, ddof=0, over episodes) and
mean_speed_sem, mean_return (+ std), mean_steps, mean_path_length (+ std),
binomial standard errors of the three rates (sqrt(p(1-p)/n)), and a by_n_interact
breakdown (keys "0".."4", keyed on the sampled n_interact).

Single process, sequential; progress on stderr.  --out / --episodes-out choose the two
output files (defaults: tests/fixtures/reference_rates.json, reference_episodes.json).  A
partial sample, e.g. more seeds of one policy, goes to other files:

    $HOME/.cache/hwenv/bin/python tools/reference/outcome_rates.py --policies random \\
        --seed-start 1000 --seeds 2000 --out /tmp/rates.json --episodes-out /tmp/episodes.json
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import shlex
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO_ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
DEFAULT_OUT_RATES = os.path.join(REPO_ROOT, "tests", "fixtures", "reference_rates.json")
DEFAULT_OUT_EPISODES = os.path.join(REPO_ROOT, "tests", "fixtures", "reference_episodes.json")

N_STEPS = 22
POLICIES = ["idle", "faster", "slower", "random"]
POLICY_DOC = {
    "idle": "action 1 (IDLE) at every step",
    "faster": "action 3 (FASTER) at every step",
    "slower": "action 4 (SLOWER) at every step",
    "random": "numpy.random.default_rng(seed + 777).integers(0, 5, size=22) drawn once per "
    "episode (fresh generator per episode); step t applies actions[t-1]",
}


def policy_actions(np, name: str, seed: int) -> list[int]:
    if name == "idle":
        return [1] * N_STEPS
    if name == "faster":
        return [3] * N_STEPS
    if name == "slower":
        return [4] * N_STEPS
    if name == "random":
        rng = np.random.default_rng(seed + 777)
        return [int(a) for a in rng.integers(0, 5, size=N_STEPS)]
    raise ValueError(name)


def run_episode(env, np, policy: str, seed: int) -> dict:
    env.reset(seed=seed)
    sc = dict(env.scenario)
    actions = policy_actions(np, policy, seed)
    speeds: list[float] = []
    ret = 0.0
    path = 0.0
    info = None
    for a in actions:
        before = np.array(env.vehicle.position, dtype=float)
        _, reward, term, trunc, info = env.step(a)
        after = np.array(env.vehicle.position, dtype=float)
        path += float(np.linalg.norm(after - before))
        speeds.append(float(info["speed"]))
        ret += float(reward)
        if term or trunc:
            break
    assert info is not None
    # the scenario counts are merged into info by the env's _info; sanity-check they agree
    assert info["n_circ"] == sc["n_circ"] and info["n_interact"] == sc["n_interact"]
    crashed = bool(info["crashed"])
    arrived = bool(info["arrived"])
    return {
        "seed": seed,
        "n_circ": int(sc["n_circ"]),
        "n_interact": int(sc["n_interact"]),
        "n_interact_spawned": int(sc["n_interact_spawned"]),
        "crashed": crashed,
        "arrived": arrived,
        "success": arrived and not crashed,
        "steps": len(speeds),
        "mean_speed": float(sum(speeds) / len(speeds)),
        "return": ret,
        "path_length": path,
    }


def _mean(xs):
    return float(sum(xs) / len(xs)) if xs else None


def _std(xs):  # population std (ddof=0)
    if not xs:
        return None
    m = sum(xs) / len(xs)
    return float(math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs)))


def _rate(flags):
    return float(sum(flags) / len(flags)) if flags else None


def _rate_se(flags):
    if not flags:
        return None
    p = sum(flags) / len(flags)
    return float(math.sqrt(p * (1 - p) / len(flags)))


def summarize(eps: list[dict]) -> dict:
    n = len(eps)
    crashed = [e["crashed"] for e in eps]
    arrived = [e["arrived"] for e in eps]
    success = [e["success"] for e in eps]
    speed = [e["mean_speed"] for e in eps]
    ret = [e["return"] for e in eps]
    steps = [e["steps"] for e in eps]
    path = [e["path_length"] for e in eps]
    out = {
        "episodes": n,
        "collision_rate": _rate(crashed),
        "collision_rate_se": _rate_se(crashed),
        "exit_rate": _rate(arrived),
        "exit_rate_se": _rate_se(arrived),
        "success_rate": _rate(success),
        "success_rate_se": _rate_se(success),
        "mean_speed": _mean(speed),
        "mean_speed_std": _std(speed),
        "mean_speed_sem": (_std(speed) / math.sqrt(n)) if n else None,
        "mean_return": _mean(ret),
        "return_std": _std(ret),
        "mean_steps": _mean(steps),
        "mean_path_length": _mean(path),
        "path_length_std": _std(path),
        "by_n_interact": {},
    }
    for k in range(5):
        sub = [e for e in eps if e["n_interact"] == k]
        out["by_n_interact"][str(k)] = {
            "episodes": len(sub),
            "collision_rate": _rate([e["crashed"] for e in sub]),
            "exit_rate": _rate([e["arrived"] for e in sub]),
            "success_rate": _rate([e["success"] for e in sub]),
            "mean_speed": _mean([e["mean_speed"] for e in sub]),
            "mean_steps": _mean([e["steps"] for e in sub]),
            "mean_return": _mean([e["return"] for e in sub]),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=1000,
                    help="number of seeds N: run seeds K..K+N-1 (default 1000)")
    ap.add_argument("--seed-start", type=int, default=0, metavar="K",
                    help="first seed K (default 0)")
    ap.add_argument("--reference", default=HERE,
                    help="folder holding scenario.py (default: this script's folder)")
    ap.add_argument("--policies", nargs="*", default=POLICIES, choices=POLICIES,
                    help="policies to run, in this order (default: all four)")
    ap.add_argument("--out", default=DEFAULT_OUT_RATES,
                    help="aggregate JSON (default tests/fixtures/reference_rates.json)")
    ap.add_argument("--episodes-out", default=DEFAULT_OUT_EPISODES,
                    help="per-episode JSON (default tests/fixtures/reference_episodes.json)")
    ap.add_argument("--overrides", default="{}", metavar="JSON",
                    help="config keys replacing the scenario's defaults, as a JSON object, e.g. the "
                         "calibrated scenario's (docs/scenario.md)")
    ap.add_argument("--progress-every", type=int, default=50)
    args = ap.parse_args()
    if args.seeds < 1 or args.seed_start < 0:
        ap.error("--seeds must be >= 1 and --seed-start >= 0")
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    overrides = json.loads(args.overrides)
    if not isinstance(overrides, dict):
        ap.error("--overrides must be a JSON object")

    ref = os.path.abspath(args.reference)
    sys.path.insert(0, ref)
    import numpy as np
    import gymnasium
    import highway_env
    from scenario import make_env

    command = " ".join(shlex.quote(x) for x in [os.path.basename(sys.executable)] + sys.argv)
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    t_all = time.perf_counter()
    rates: dict = {}
    episodes: dict = {}
    timing: dict = {}
    for policy in args.policies:
        env = make_env("none", **overrides)  # one env per policy, re-seeded by reset(seed)
        eps = []
        t0 = time.perf_counter()
        n_steps = 0
        for seed in seeds:
            e = run_episode(env, np, policy, seed)
            eps.append(e)
            n_steps += e["steps"]
            done = len(eps)
            if args.progress_every and (done % args.progress_every == 0 or done == args.seeds):
                dt = time.perf_counter() - t0
                print(f"[{policy:<6}] {done:>5}/{args.seeds} (seed {seed})  "
                      f"coll={_rate([x['crashed'] for x in eps]):.3f} "
                      f"exit={_rate([x['arrived'] for x in eps]):.3f}  {n_steps / dt:6.1f} steps/s  {dt:6.1f} s",
                      file=sys.stderr, flush=True)
        dt = time.perf_counter() - t0
        timing[policy] = {"wall_s": dt, "decision_steps": n_steps, "steps_per_s": n_steps / dt}
        rates[policy] = summarize(eps)
        episodes[policy] = [
            {k: e[k] for k in ["seed", "n_circ", "n_interact", "crashed", "arrived", "steps",
                               "mean_speed", "return", "path_length"]}
            for e in eps
        ]
    wall = time.perf_counter() - t_all

    meta = {
        "highway_env_version": highway_env.__version__,
        "numpy_version": np.__version__,
        "gymnasium_version": gymnasium.__version__,
        "python_version": platform.python_version(),
        "reference_dir": ref,
        "env": 'scenario.make_env("none", **overrides) (UwdtRoundaboutEnv, no observation)',
        "overrides": overrides,
        "seeds": f"{seeds[0]}..{seeds[-1]}",
        "seed_start": args.seed_start,
        "n_seeds": args.seeds,
        "policies": {p: POLICY_DOC[p] for p in args.policies},
        "max_decision_steps": N_STEPS,
        "definitions": {
            "collision_rate": 'fraction of episodes with info["crashed"] after the last step',
            "exit_rate": 'fraction with info["arrived"] (sticky) after the last step, crashed or not',
            "success_rate": "fraction with arrived and not crashed",
            "mean_speed": 'mean over episodes of the per-episode mean of info["speed"] after each step taken',
            "mean_speed_std": "population std (ddof=0) over episodes of the per-episode mean speed",
            "*_se / mean_speed_sem": "binomial standard error sqrt(p(1-p)/n) / std/sqrt(n)",
            "mean_return": "mean over episodes of the sum of normalized rewards",
            "mean_steps": "mean number of decision steps taken",
            "path_length": "sum over decision steps of |ego position after - before| (chord per step)",
            "by_n_interact": "same, restricted to episodes whose sampled n_interact == key",
        },
        "command": command,
        "cwd": os.getcwd(),
        "started_utc": started,
        "wall_time_s": wall,
        "timing": timing,
        "host": platform.node(),
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"meta": meta, **rates}, f, indent=1)
        f.write("\n")
    with open(args.episodes_out, "w") as f:
        json.dump({"meta": {k: meta[k] for k in ["highway_env_version", "numpy_version", "seeds", "seed_start", "overrides",
                                                  "policies", "command", "started_utc"]},
                   "fields": ["seed", "n_circ", "n_interact", "crashed", "arrived", "steps", "mean_speed",
                              "return", "path_length"],
                   "episodes": episodes}, f, separators=(",", ":"))
        f.write("\n")
    print(f"{'policy':<8} {'coll':>6} {'exit':>6} {'succ':>6} {'speed':>7} {'steps':>6} {'return':>7}", file=sys.stderr)
    for p in args.policies:
        r = rates[p]
        print(f"{p:<8} {r['collision_rate']:6.3f} {r['exit_rate']:6.3f} {r['success_rate']:6.3f} "
              f"{r['mean_speed']:7.3f} {r['mean_steps']:6.2f} {r['mean_return']:7.3f}", file=sys.stderr)
    print(f"wall {wall:.1f} s -> {args.out}, {args.episodes_out}", file=sys.stderr)


if __name__ == "__main__":
    main()
