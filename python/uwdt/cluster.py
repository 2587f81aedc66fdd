"""A uwdt study on a Ray cluster: every stage a Ray task, in dependency order.

    python -m uwdt.cluster seeds    --config FILE --out DIR [--address ADDR] [--train-cpus N]
    python -m uwdt.cluster pipeline --config FILE --out DIR [--address ADDR]
    python -m uwdt.cluster calibrate --out DIR [--config GRID.toml] [--address ADDR]

(`--preset` / `--scenario` instead of `--config`, as the `uwdt` commands take them.)

The calibration sweep runs the same way (`uwdt scenario calibrate --out DIR`, its
candidates twelve to a stage, then the refined best; the driver prints its ranking and
writes `calibration.json`).

The study itself plans its stages (`uwdt seeds --plan`: each stage's name, hash, whether it
is done and the stages it reads) and makes one alone (`uwdt seeds --stage NAME`), so this
module only hands them to Ray: one task per stage not yet done, asking for its CPUs, given
the tasks of the stages it reads as arguments (Ray starts it when they are done), each
running the `uwdt` program in its worker (`uwdt._uwdt.cli_main`, the package's own
command). When every stage is done, `uwdt seeds --config FILE --out DIR` on the driver
skips them all and writes the report and `summary.json` — the same bytes as one machine's
run (results never depend on the host or the thread count). `uwdt seeds ... --out DIR`
resumes or reports such a folder, and this module resumes one too (done stages are not
submitted again).

Data between nodes: `--out` must be one folder that every node sees at the same path (a
shared filesystem: NFS, Lustre, a Kubernetes volume). Checked before anything is
submitted: each node must read a file the driver wrote there, or the command stops naming
the nodes that cannot. Faults: a worker killed mid-stage leaves the stage unfinished (a
stage's mark is written last, its files atomically); Ray runs the task again, and the
stage resumes (trainings from their last checkpoint) or starts afresh, to the same bytes.
A stage that fails on its own (bad input) is not retried: its error is raised here.

`docs/cluster.md`: Ray on one workstation, on Slurm, on Kubernetes (KubeRay).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import uuid
from typing import Dict, List, Optional, Sequence

from ._cli import run as run_uwdt

try:
    import ray
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError('uwdt.cluster needs Ray: pip install ".[ray]" (or pip install "ray[default]")') from e


class StageFailed(RuntimeError):
    """A stage's `uwdt` exited with an error of its own (not retried)."""


# the `uwdt` program in this process, as the package's command runs it
uwdt = run_uwdt


def _captured(argv: Sequence[str]) -> str:
    """`uwdt argv`'s standard output (the plan's JSON), run in a child process so that the
    driver's own output stays its own."""
    import subprocess

    p = subprocess.run([sys.executable, "-m", "uwdt", *argv], capture_output=True, text=True)
    if p.returncode != 0:
        raise StageFailed(f"uwdt {' '.join(argv)} failed (exit {p.returncode}):\n{p.stderr.strip()}")
    return p.stdout


def plan(study: Sequence[str]) -> List[dict]:
    """The study's stages in order (`uwdt <study...> --plan`)."""
    return json.loads(_captured([*study, "--plan"]))


@ray.remote(max_retries=3)
def _stage(study: Sequence[str], name: str, threads: int, *_needs) -> str:
    # *_needs: the tasks of the stages it reads, done before Ray starts this one
    code = uwdt([*study, "--stage", name, "--threads", str(threads)])
    if code != 0:
        raise StageFailed(f"stage {name}: uwdt exited with {code} (its error is above, in the worker's log)")
    # where it ran (the last attempt's node)
    return ray.get_runtime_context().get_node_id()


@ray.remote(num_cpus=0)
def _sees(path: str) -> Optional[str]:
    return None if os.path.exists(path) else ray.util.get_node_ip_address()


def blind_nodes(path: str) -> List[str]:
    """The alive nodes (their addresses) on which `path` does not exist."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
    seen = ray.get([
        _sees.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote(path)
        for n in nodes
    ])
    return [b for b in seen if b is not None]


def check_shared(folder: str) -> None:
    """Every alive node must see `folder` (the study's `--out`) at the same path: a file
    the driver writes there must be there for each of them."""
    os.makedirs(folder, exist_ok=True)
    probe = os.path.join(folder, f".uwdt-cluster-probe-{uuid.uuid4().hex}")
    with open(probe, "w") as f:
        f.write("uwdt.cluster\n")
    try:
        blind = blind_nodes(probe)
    finally:
        os.remove(probe)
    if blind:
        raise SystemExit(
            f"uwdt.cluster: --out {folder} is not visible on the node(s) {', '.join(blind)}: the "
            "stages read and write one folder, so it must be on a filesystem every node mounts "
            "at the same path (NFS, Lustre, a Kubernetes volume); see docs/cluster.md"
        )


def cpus_of(name: str, train_cpus: int) -> int:
    """What a stage asks Ray for: a training or a dataset all of `train_cpus` (its threads
    are its speed), an evaluation or an entropy measurement one."""
    last = name.rsplit("/", 1)[-1]
    if name.startswith(("eval/", "cross-")) or last == "entropy":
        return 1
    return train_cpus


def run(study: Sequence[str], out: str, train_cpus: int = 1) -> Dict[str, str]:
    """Submits every stage of `study` (a `uwdt` command and its arguments, `--out` among
    them) not yet done, waits for all, and writes the report on the driver. Returns the
    node each submitted stage ran on."""
    check_shared(out)
    stages = plan(study)
    refs: Dict[str, "ray.ObjectRef"] = {}
    for st in stages:
        if st["done"]:
            continue
        needs = [refs[n] for n in st["needs"] if n in refs]
        cpus = cpus_of(st["name"], train_cpus)
        refs[st["name"]] = _stage.options(num_cpus=cpus, name=st["name"], retry_exceptions=False).remote(
            list(study), st["name"], cpus, *needs
        )
    print(f"uwdt.cluster: {len(refs)} of {len(stages)} stages submitted ({len(stages) - len(refs)} done before)", file=sys.stderr)
    done = dict(zip(refs, ray.get(list(refs.values()))))
    # every stage is done: the plain command skips them all and writes the report
    code = uwdt(list(study))
    if code != 0:
        raise StageFailed(f"uwdt {' '.join(study)}: exited with {code} writing the report")
    return done


def main(argv: Optional[Sequence[str]] = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m uwdt.cluster", description=__doc__.split("\n\n")[0])
    ap.add_argument("study", choices=["seeds", "pipeline", "calibrate"])
    ap.add_argument("--out", required=True, help="the study's folder, on a filesystem every node sees")
    ap.add_argument("--config", help="the study's configuration file (as the uwdt command takes it)")
    ap.add_argument("--preset", help="instead of --config: the preset (quick | paper)")
    ap.add_argument("--scenario", help="with --preset: calibrated | tight")
    ap.add_argument("--address", help="the Ray cluster (host:port; default: RAY_ADDRESS, or a local one)")
    ap.add_argument("--train-cpus", type=int, default=1, help="CPUs (and threads) of each training and dataset stage")
    a = ap.parse_args(argv)
    if a.train_cpus < 1:
        ap.error("--train-cpus must be at least 1")
    if a.config and (a.preset or a.scenario):
        ap.error("give --config or --preset/--scenario, not both")
    if a.study == "calibrate":
        if a.preset or a.scenario:
            ap.error("calibrate takes --config (its grid), not --preset or --scenario")
        study = ["scenario", "calibrate", "--out", a.out]
    else:
        study = [a.study, "--out", a.out]
    for flag, value in (("--config", a.config), ("--preset", a.preset), ("--scenario", a.scenario)):
        if value:
            study += [flag, value]
    ray.init(address=a.address, log_to_driver=True)
    nodes = run(study, a.out, a.train_cpus)
    print(json.dumps({"stages": nodes}), file=sys.stderr)


if __name__ == "__main__":
    main()
