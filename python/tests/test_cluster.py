"""`python -m uwdt.cluster` on a real two-node Ray cluster on this machine (`ray start
--head` and a second `ray start --address ...`, one CPU each): a tiny multi-seed study's
`summary.json` equals `uwdt seeds` on one machine, byte for byte, with and without a worker
killed in the middle of a training. Skipped where Ray is not installed."""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import run_uwdt
from tiny_study import shrink

pytest.importorskip("ray")
RAY = shutil.which("ray", path=os.path.dirname(sys.executable)) or shutil.which("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Two Ray nodes on this machine, one CPU each, with their own token and temp folder."""
    if RAY is None:
        pytest.skip("the `ray` command is not installed beside this Python")
    base = tmp_path_factory.mktemp("ray")
    token = base / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = dict(os.environ, RAY_AUTH_TOKEN_PATH=str(token))
    port = free_port()
    address = f"127.0.0.1:{port}"
    temp = base / "tmp"  # short: Ray's socket paths must fit in 107 bytes
    head = subprocess.run(
        [RAY, "start", "--head", "--port", str(port), "--num-cpus", "1", "--include-dashboard", "false",
         "--temp-dir", str(temp), "--disable-usage-stats"],
        env=env, capture_output=True, text=True,
    )
    assert head.returncode == 0, head.stderr
    try:
        second = subprocess.run(
            [RAY, "start", "--address", address, "--num-cpus", "1", "--disable-usage-stats"],
            env=env, capture_output=True, text=True,
        )
        assert second.returncode == 0, second.stderr
        yield address, env
    finally:
        subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True)


def tiny_seeds(path: Path, epochs: int = 1) -> Path:
    """The quick multi-seed study shrunk to seconds: two training seeds, two UWDT cells."""
    path.write_text(shrink(run_uwdt("seeds", "--print-config").stdout, epochs))
    return path


def cluster_run(address, env, config, out, **popen):
    return subprocess.Popen(
        [sys.executable, "-m", "uwdt.cluster", "seeds", "--config", str(config), "--out", str(out),
         "--address", address],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen,
    )


def test_a_seeds_study_on_two_nodes_is_the_one_machine_study(cluster, tmp_path):
    address, env = cluster
    config = tiny_seeds(tmp_path / "seeds.toml")
    run_uwdt("seeds", "--config", str(config), "--out", str(tmp_path / "one"))
    p = cluster_run(address, env, config, tmp_path / "two")
    log, _ = p.communicate(timeout=600)
    assert p.returncode == 0, log
    assert (tmp_path / "two" / "summary.json").read_bytes() == (tmp_path / "one" / "summary.json").read_bytes()
    nodes = json.loads(next(l for l in log.splitlines() if l.startswith('{"stages"')))["stages"]
    assert len(nodes) == 16 and len(set(nodes.values())) == 2, nodes  # both nodes worked
    # a finished folder: nothing submitted again, the same report
    again = cluster_run(address, env, config, tmp_path / "two")
    log, _ = again.communicate(timeout=300)
    assert again.returncode == 0 and "0 of 16 stages submitted" in log, log


def test_a_worker_killed_mid_training_is_retried_to_the_same_bytes(cluster, tmp_path):
    address, env = cluster
    # enough epochs that the teacher is still training when it is killed
    config = tiny_seeds(tmp_path / "seeds.toml", epochs=40)
    run_uwdt("seeds", "--config", str(config), "--out", str(tmp_path / "one"))
    p = cluster_run(address, env, config, tmp_path / "two")
    progress = tmp_path / "two" / "seed-0" / "teacher" / "checkpoint" / "progress.json"
    deadline = time.time() + 300
    while not progress.exists():
        assert p.poll() is None and time.time() < deadline, "the teacher never started training"
        time.sleep(0.05)
    # Ray names a worker's process after its task: kill the one training seed 0's teacher
    killed = subprocess.run(["pkill", "-9", "-f", "ray::seed-0/teacher"], capture_output=True)
    assert killed.returncode == 0, "no worker was running the teacher"
    log, _ = p.communicate(timeout=600)
    assert p.returncode == 0, log
    assert "[seed-0/teacher] resuming" in log, log  # the retry went on from the checkpoint
    assert (tmp_path / "two" / "summary.json").read_bytes() == (tmp_path / "one" / "summary.json").read_bytes()
    for d in (tmp_path / "one", tmp_path / "two"):
        assert (d / "seed-0" / "teacher" / "model.safetensors").exists()
    assert (tmp_path / "two" / "seed-0" / "teacher" / "model.safetensors").read_bytes() == (
        tmp_path / "one" / "seed-0" / "teacher" / "model.safetensors"
    ).read_bytes()


def test_an_out_folder_some_node_cannot_see_is_refused_before_anything_runs(cluster, tmp_path, monkeypatch):
    import ray

    from uwdt import cluster as uc

    address, env = cluster
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", env["RAY_AUTH_TOKEN_PATH"])
    ray.init(address=address)
    try:
        # every node answers for itself: a path that exists everywhere, and one nowhere
        assert uc.blind_nodes(str(tmp_path)) == []
        assert len(uc.blind_nodes(str(tmp_path / "nowhere"))) == 2
        uc.check_shared(str(tmp_path / "shared"))  # this machine's folder: every node sees it
        assert not [f for f in os.listdir(tmp_path / "shared") if f.startswith(".uwdt-cluster-probe")]
        # a node that cannot see it stops the command before anything is submitted
        monkeypatch.setattr(uc, "blind_nodes", lambda path: ["10.0.0.7"])
        with pytest.raises(SystemExit, match="not visible on the node\\(s\\) 10.0.0.7"):
            uc.check_shared(str(tmp_path / "shared"))
    finally:
        ray.shutdown()


def test_the_calibration_sweep_on_two_nodes_is_the_one_machine_sweep(cluster, tmp_path):
    address, env = cluster
    windows = ", ".join(f"[{8 + 3 * i}.0, {64 + 3 * i}.0]" for i in range(14))
    grid = tmp_path / "grid.toml"
    grid.write_text(
        f'base = "tight"\nwindows = [{windows}]\nlanes = [[0, 1], [0]]\nspeed_rewards = ["speed_index"]\n'
        'arrivals = ["exit_straight"]\nepisodes = 12\nseed = 1\nrefine_top = 2\nrefine_episodes = 16\nrefine_seed = 2\n'
    )
    one = run_uwdt("scenario", "calibrate", "--config", str(grid), "--json", str(tmp_path / "one.json"))
    p = subprocess.run(
        [sys.executable, "-m", "uwdt.cluster", "calibrate", "--config", str(grid), "--out", str(tmp_path / "two"),
         "--address", address],
        env=env, capture_output=True, text=True, timeout=600,
    )
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "two" / "calibration.json").read_bytes() == (tmp_path / "one.json").read_bytes()
    assert one.stdout in p.stdout  # the same ranking printed by the driver
