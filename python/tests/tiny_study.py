"""The quick multi-seed study shrunk to seconds (two training seeds, two UWDT cells), shared
by `test_cluster.py` and `bench/cluster.sh`:

    python python/tests/tiny_study.py SEEDS.toml [EPOCHS]   # `uwdt seeds --print-config` on stdin
"""
from __future__ import annotations

import re
import sys

SETTINGS = (
    ("dataset_episodes", "8"), ("entropy_episodes", "3"), ("eval_episodes", "6"),
    ("train_seeds", "[0, 1]"), ("ratios", "[2.0]"), ("ceilings", "[1.5, 3.0]"),
    ("budget", "4"), ("conv_channels", "[8, 8, 16]"), ("d_model", "16"), ("context", "8"),
    ("layers", "2"), ("batch_size", "4"), ("validation_fraction", "0.2"),
)


def shrink(text: str, epochs: int = 1) -> str:
    """`uwdt seeds --print-config`'s text with the tiny settings; a key that is missing is an
    error (the preset changed under the test)."""
    for key, value in (*SETTINGS, ("epochs", str(epochs))):
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
        if n < 1:
            raise KeyError(f"`{key}` is not in the study's configuration")
    # the recovery set's episodes (the first "episodes =" after its table header)
    return re.sub(r"(\[\[dataset_recovery\]\]\nepisodes = )\d+", r"\g<1>4", text)


if __name__ == "__main__":
    with open(sys.argv[1], "w") as f:
        f.write(shrink(sys.stdin.read(), int(sys.argv[2]) if len(sys.argv) > 2 else 1))
