"""Shared fixtures: the repository's golden traces, and small datasets and runs made with
the `uwdt` binary (built by `cargo test` / `cargo build`; `UWDT_BIN` overrides)."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

# headless: a human-mode window (gymnasium's checker opens one where pygame is installed)
# goes to SDL's dummy driver; the offscreen one it picks by itself without a display made
# a later `import triton` (torch's, for SB3) crash in one process
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "fixtures" / "golden"


def uwdt_bin() -> Path:
    if "UWDT_BIN" in os.environ:
        return Path(os.environ["UWDT_BIN"])
    # where cargo builds: CARGO_TARGET_DIR (relative to the workspace) or target/
    target = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
    for profile in ("debug", "release"):
        p = target / profile / "uwdt"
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


@pytest.fixture(scope="session")
def baseline_config(tmp_path_factory) -> Path:
    """A small CQL / SAC configuration (the paper's grid, fewer channels, few updates)."""
    cfg = tmp_path_factory.mktemp("baseline") / "small.toml"
    cfg.write_text(
        "[net]\nconv_channels = [8, 8, 16]\nembedding = 16\nhidden = 32\n"
        "[cql]\nupdates = 12\nbatch_size = 8\ncheckpoint_every = 4\ntarget_update_interval = 5\n"
        "[sac]\nenv_steps = 120\nenvs = 4\nlearning_starts = 40\nbatch_size = 8\nlog_every = 5\n"
    )
    return cfg


@pytest.fixture(scope="session")
def cql_run(tmp_path_factory, dataset_dir, baseline_config) -> Path:
    run = tmp_path_factory.mktemp("cql") / "cql"
    run_uwdt("train", "cql", "--data", str(dataset_dir), "--out", str(run), "--config", str(baseline_config))
    return run


@pytest.fixture(scope="session")
def sac_run(tmp_path_factory, baseline_config) -> Path:
    run = tmp_path_factory.mktemp("sac") / "sac"
    run_uwdt("train", "sac", "--out", str(run), "--config", str(baseline_config))
    return run
