#!/usr/bin/env python3
"""Decision steps per second from Python: uwdt's gymnasium environments against highway-env
1.12.1 on the paper's scenario (tools/reference/scenario.py), side by side in one run,
random actions, the paper's occupancy-grid observation.

    pip install "highway-env==1.12.1"                  # the reference, in the same venv
    VIRTUAL_ENV=$VENV maturin develop --release        # uwdt, optimised
    python bench/python_env.py [--steps 2000] [--vector-steps 2000] [--envs 16] [--out bench.json]

Measured, each the median of --runs runs (a run: reset with seed 50000 + 1000 r, then the
steps with actions from numpy.random.default_rng(r); an episode that ends is reset, and the
resets are inside the timed loop):
  highway-env       one `make_env("grid")` (highway-env's own env, the paper's traffic)
  highway-env-vec   gymnasium.vector.SyncVectorEnv of --envs of them (env steps/s)
  uwdt              uwdt.RoundaboutEnv, called directly
  uwdt-make         gymnasium.make("uwdt/Roundabout-v0") (with gymnasium's checker wrappers)
  uwdt-vec          uwdt.RoundaboutVectorEnv(--envs, threads = all cores) (env steps/s)
and the ratios to highway-env. highway-env is slow (~30 steps/s): --hw-steps bounds its runs.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from time import perf_counter

import gymnasium as gym
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools", "reference"))


def single(make, steps: int, run: int) -> float:
    env = make()
    rng = np.random.default_rng(run)
    seed = 50_000 + 1000 * run
    env.reset(seed=seed)
    t0 = perf_counter()
    for _ in range(steps):
        _, _, te, tr, _ = env.step(int(rng.integers(0, 5)))
        if te or tr:
            seed += 1
            env.reset(seed=seed)
    return steps / (perf_counter() - t0)


def vector(make, n: int, batch_steps: int, run: int) -> float:
    env = make(n)
    rng = np.random.default_rng(run)
    env.reset(seed=50_000 + 1000 * run)
    t0 = perf_counter()
    for _ in range(batch_steps):
        env.step(rng.integers(0, 5, size=n))
    return n * batch_steps / (perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000, help="decision steps per uwdt single-env run")
    ap.add_argument("--vector-steps", type=int, default=2000, help="batch steps per uwdt vector run")
    ap.add_argument("--hw-steps", type=int, default=150, help="decision steps per highway-env run")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", help="write the figures as JSON")
    args = ap.parse_args()

    import uwdt
    from scenario import make_env

    cores = os.cpu_count() or 1
    rates = {}

    def record(name, f):
        xs = [f(r) for r in range(args.runs)]
        rates[name] = {"median_steps_per_s": statistics.median(xs), "runs": xs}
        print(f"{name:<16} {statistics.median(xs):>12.1f} steps/s   runs {', '.join(f'{x:.1f}' for x in xs)}", flush=True)

    record("highway-env", lambda r: single(lambda: make_env("grid"), args.hw_steps, r))
    hw_batches = max(1, args.hw_steps // args.envs)
    record(
        "highway-env-vec",
        lambda r: vector(
            lambda n: gym.vector.SyncVectorEnv([lambda: make_env("grid") for _ in range(n)]),
            args.envs, hw_batches, r,
        ),
    )
    record("uwdt", lambda r: single(lambda: uwdt.RoundaboutEnv(), args.steps, r))
    record("uwdt-make", lambda r: single(lambda: gym.make("uwdt/Roundabout-v0"), args.steps, r))
    record(
        "uwdt-vec",
        lambda r: vector(lambda n: uwdt.RoundaboutVectorEnv(num_envs=n), args.envs, args.vector_steps, r),
    )
    hw = rates["highway-env"]["median_steps_per_s"]
    hwv = rates["highway-env-vec"]["median_steps_per_s"]
    ratios = {
        "uwdt / highway-env": rates["uwdt"]["median_steps_per_s"] / hw,
        "uwdt-make / highway-env": rates["uwdt-make"]["median_steps_per_s"] / hw,
        "uwdt-vec / highway-env-vec": rates["uwdt-vec"]["median_steps_per_s"] / hwv,
    }
    for k, v in ratios.items():
        print(f"{k:<28} {v:>10.0f}x")
    out = {
        "cores": cores,
        "envs": args.envs,
        "observation": "grid",
        "uwdt_version": uwdt.__version__,
        "loadavg": os.getloadavg(),
        "rates": rates,
        "ratios": ratios,
    }
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
