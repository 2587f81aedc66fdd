"""Where a policy crashes: reads the JSON lines `uwdt eval --episodes-out F` writes and
prints, per file, the collision rate by density, the collisions by kind, how often the
policy turns LANE_LEFT, at which decision a crashed episode's first LANE_LEFT came, and
the commonest action sequences of the crashed episodes (L, I, R, F, S = LANE_LEFT, IDLE,
LANE_RIGHT, FASTER, SLOWER). Standard library only.

    python3 tools/crash_anatomy.py EPISODES.jsonl [MORE.jsonl ...]
"""
import collections
import json
import sys

LETTERS = "LIRFS"


def anatomy(path):
    with open(path, encoding="utf-8") as f:
        eps = [json.loads(line) for line in f if line.strip()]
    n = len(eps)
    crashed = [e for e in eps if e["crashed"]]
    by_density = collections.defaultdict(lambda: [0, 0])
    for e in eps:
        by_density[e["density"]][0] += e["crashed"]
        by_density[e["density"]][1] += 1
    kinds = collections.Counter((e.get("ego_collision") or {}).get("kind", "none") for e in crashed)
    first_left = collections.Counter()
    for e in crashed:
        actions = [s["action"] for s in e["steps"]]
        if 0 in actions:
            first_left[actions.index(0)] += 1
    lefts = sum(s["action"] == 0 for e in eps for s in e["steps"]) / max(n, 1)
    sequences = collections.Counter("".join(LETTERS[s["action"]] for s in e["steps"]) for e in crashed)
    print(f"{path}: {n} episodes, {len(crashed)} collisions ({100 * len(crashed) / max(n, 1):.2f} %), "
          f"{sum(e['arrived'] for e in eps)} exits")
    print("  collisions by density:", ", ".join(
        f"{d} {100 * a / b:.1f} % of {b}" for d, (a, b) in sorted(by_density.items())))
    print("  by kind:", dict(kinds))
    print(f"  LANE_LEFT per episode: {lefts:.3f}; crashed episodes by their first LANE_LEFT's decision:",
          dict(sorted(first_left.items())))
    print("  commonest crashed sequences:", sequences.most_common(5))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for p in sys.argv[1:]:
        anatomy(p)
