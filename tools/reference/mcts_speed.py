"""Decision latency of a UCT planner written the way Python planners over highway-env are
(rl-agents style: `copy.deepcopy(env)` per simulation, stepping the copy without an
observation), with the same algorithm and settings as uwdt's expert: budget simulations per
decision, horizon in decisions, discount gamma, UCB1 on values normalised to [0, 1],
uniform random roll-outs, root action = most visited (uwdt's `--legacy-expert`).

    python tools/reference/mcts_speed.py --budget 50 --decisions 10

The env is `make_env("none")` of the scenario in scenario.py beside this script (--reference DIR
takes scenario.py from another folder instead).

Prints JSON: per-decision latencies (s) and their median.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


class Node:
    __slots__ = ("visits", "child", "n", "w", "terminal")

    def __init__(self, terminal=False):
        self.visits = 0
        self.child = [None] * 5
        self.n = [0] * 5
        self.w = [0.0] * 5
        self.terminal = terminal


def plan(env, budget, horizon, gamma, c, rng):
    root = Node()
    scale = (1 - gamma**horizon) / (1 - gamma)
    for _ in range(budget):
        sim = copy.deepcopy(env)
        node, depth, path, leaf = root, 0, [], 0.0
        while depth < horizon and not node.terminal:
            untried = [a for a in range(5) if node.n[a] == 0]
            if untried:
                a = untried[rng.integers(len(untried))]
            else:
                ln = math.log(node.visits)
                a = max(range(5), key=lambda b: node.w[b] / node.n[b] / scale + c * math.sqrt(ln / node.n[b]))
            _, r, term, trunc, _ = sim.step(a)
            path.append((node, a, r))
            depth += 1
            if node.child[a] is None:
                node.child[a] = Node(term or trunc)
                if not (term or trunc):
                    disc = 1.0
                    for _ in range(horizon - depth):
                        _, rr, t2, tr2, _ = sim.step(int(rng.integers(5)))
                        leaf += disc * rr
                        disc *= gamma
                        if t2 or tr2:
                            break
                break
            node = node.child[a]
        g = leaf
        for n, a, r in reversed(path):
            g = r + gamma * g
            n.visits += 1
            n.n[a] += 1
            n.w[a] += g
    return max(range(5), key=lambda a: (root.n[a], root.w[a] / max(root.n[a], 1)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=int, default=50)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--gamma", type=float, default=0.9)
    ap.add_argument("--exploration", type=float, default=0.7)
    ap.add_argument("--decisions", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reference", default=HERE,
                    help="folder holding scenario.py (default: this script's folder, %(default)s)")
    args = ap.parse_args()
    sys.path.insert(0, os.path.abspath(args.reference))
    from scenario import make_env

    env = make_env("none")
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    lat = []
    seed = args.seed
    while len(lat) < args.decisions:
        t0 = time.perf_counter()
        a = plan(env, args.budget, args.horizon, args.gamma, args.exploration, rng)
        lat.append(time.perf_counter() - t0)
        print(f"decision {len(lat)}: {lat[-1]:.2f} s", file=sys.stderr, flush=True)
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            seed += 1
            env.reset(seed=seed)
    print(json.dumps({"budget": args.budget, "horizon": args.horizon, "decisions": len(lat),
                      "median_s": statistics.median(lat), "latencies_s": lat}))


if __name__ == "__main__":
    main()
