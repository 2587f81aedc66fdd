"""Shared fixtures: the repository's golden traces, and small datasets and runs made with
the `uwdt` binary (built by `cargo test` / `cargo build`; `UWDT_BIN` overrides)."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "fixtures" / "golden"


def uwdt_bin() -> Path:
    if "UWDT_BIN" in os.environ:
        return Path(os.environ["UWDT_BIN"])
    for profile in ("debug", "release"):
        p = ROOT / "target" / profile / "uwdt"
        if p.exists():
            return p
    if os.environ.get("CI"):
        pytest.fail("CI must build the uwdt binary before the Python tests (cargo build)")
    pytest.skip("no uwdt binary: run `cargo build` first (or set UWDT_BIN)")


def run_uwdt(*args: str) -> subprocess.CompletedProcess:
    p = subprocess.run([str(uwdt_bin()), *args], capture_output=True, text=True)
    assert p.returncode == 0, f"uwdt {' '.join(args)} failed:\n{p.stderr}"
    return p


@pytest.fixture(scope="session")
def golden_traces():
    return json.loads((GOLDEN / "index.json").read_text())["traces"]


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("data") / "expert"
    run_uwdt("generate", "--episodes", "8", "--seed", "3", "--budget", "4", "--shard-size", "4", "--out", str(d))
    return d


@pytest.fixture(scope="session")
def dt_run(tmp_path_factory, dataset_dir) -> Path:
    """A small DT (the paper's grid, fewer channels and layers), two epochs."""
    base = tmp_path_factory.mktemp("run")
    cfg = base / "small.toml"
    cfg.write_text(
        "[model]\nconv_channels = [8, 8, 16]\nd_model = 16\ncontext = 8\nlayers = 2\n"
        "[train]\nbatch_size = 4\nlearning_rate = 1e-3\nvalidation_fraction = 0.2\n"
    )
    run = base / "dt"
    run_uwdt("train", "dt", "--data", str(dataset_dir), "--out", str(run), "--config", str(cfg), "--epochs", "2")
    return run
