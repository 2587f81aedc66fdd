"""Datasets as numpy arrays (equal to the npz export) and trained policies played from
Python (equal to `uwdt eval`)."""
from __future__ import annotations

import json

import numpy as np
import pytest

import uwdt
from conftest import run_uwdt


def test_load_dataset_equals_the_npz_export(dataset_dir, tmp_path):
    npz = tmp_path / "expert.npz"
    run_uwdt("dataset", "export", str(dataset_dir), "--out", str(npz))
    z = np.load(npz)
    ds = uwdt.load_dataset(dataset_dir)
    assert len(ds) == 8 and ds.meta["format"] == "uwdt-expert-dataset"
    # every field of the export but the grids, and nothing else
    assert set(ds.arrays) == set(z.files) - {"observations", "final_observations"}
    for k, v in ds.arrays.items():
        np.testing.assert_array_equal(v, z[k], err_msg=k)
        assert v.dtype == z[k].dtype, k
    starts, lengths = z["episode_starts"], z["episode_lengths"]
    for i in range(len(ds)):
        obs = ds.observations(i)
        s, n = starts[i], lengths[i]
        np.testing.assert_array_equal(obs[:-1], z["observations"][s : s + n])
        np.testing.assert_array_equal(obs[-1], z["final_observations"][i])
    ep = ds.episode(3)
    assert ep["observations"].shape[0] == len(ep["actions"]) + 1
    assert sum(1 for _ in ds) == 8
    # ds[i] as a list's: episode(i), negative from the end
    for i, j in ((3, 3), (-1, 7), (-8, 0)):
        np.testing.assert_array_equal(ds[i]["actions"], ds.episode(j)["actions"])
        assert ds[i]["seed"] == ds.episode(j)["seed"]
    with pytest.raises(ValueError, match="episode"):
        ds[8]
    with pytest.raises(ValueError, match="episode"):
        ds[-9]


def test_bad_datasets_are_named(tmp_path, dataset_dir):
    with pytest.raises((ValueError, OSError)) as e:
        uwdt.load_dataset(tmp_path / "nothing")
    assert "nothing" in str(e.value)
    ds = uwdt.load_dataset(dataset_dir)
    with pytest.raises(ValueError, match="episode"):
        ds.observations(99)
    with pytest.raises(ValueError, match="episode"):
        ds.episode(-1)


def play_python(policy, seed, episodes):
    env = uwdt.RoundaboutEnv()
    out = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed) if k == 0 else env.reset()
        policy.reset(info["episode_seed"])
        a = policy.act(obs)
        actions = []
        while True:
            actions.append(a)
            obs, r, te, tr, info = env.step(a)
            if te or tr:
                break
            a = policy.act(obs, r)
        out.append(actions)
    return out


def eval_actions(policy, seed, episodes, tmp_path):
    out = tmp_path / "eval.jsonl"
    run_uwdt("eval", "--policy", policy, "--episodes", str(episodes), "--seed", str(seed), "--episodes-out", str(out))
    return [[s["action"] for s in json.loads(line)["steps"]] for line in out.read_text().splitlines()]


def test_a_trained_dt_plays_as_uwdt_eval_plays_it(dt_run, tmp_path):
    p = uwdt.load_policy(dt_run)
    assert p.algorithm == "dt"
    assert play_python(p, 9, 4) == eval_actions(str(dt_run), 9, 4, tmp_path)
    assert p.probabilities is not None and abs(sum(p.probabilities) - 1) < 1e-9
    assert p.entropy is not None and p.entropy >= 0


def test_cql_and_sac_runs_play_as_uwdt_eval_plays_them(cql_run, sac_run, tmp_path):
    cql = uwdt.load_policy(cql_run)
    assert cql.algorithm == "cql"
    assert play_python(cql, 4, 3) == eval_actions(str(cql_run), 4, 3, tmp_path)
    assert cql.probabilities is None  # greedy in Q: no distribution
    sac = uwdt.load_policy(sac_run)
    assert sac.algorithm == "sac"
    assert play_python(sac, 4, 3) == eval_actions(str(sac_run), 4, 3, tmp_path)
    assert sac.probabilities is not None and abs(sum(sac.probabilities) - 1) < 1e-9
    # sampling SAC: the same seeds draw the same actions as `uwdt eval --sample`
    sampled = uwdt.load_policy(sac_run, sample=True)
    out = tmp_path / "sampled.jsonl"
    run_uwdt("eval", "--policy", str(sac_run), "--sample", "--episodes", "3", "--seed", "4", "--episodes-out", str(out))
    want = [[s["action"] for s in json.loads(line)["steps"]] for line in out.read_text().splitlines()]
    assert play_python(sampled, 4, 3) == want


def test_scripted_policies(tmp_path):
    p = uwdt.load_policy("faster")
    assert play_python(p, 2, 2) == eval_actions("faster", 2, 2, tmp_path)
    assert p.probabilities is None


def test_policy_bad_input(dt_run):
    p = uwdt.load_policy(dt_run)
    p.reset(0)
    obs, _ = uwdt.RoundaboutEnv().reset(seed=0)
    with pytest.raises(ValueError, match="reward"):
        p.act(obs, 1.0)
    p.act(obs)
    with pytest.raises(ValueError, match="reward"):
        p.act(obs)
    with pytest.raises(ValueError, match="observation"):
        p.act(np.zeros((4, 50, 40), dtype=np.float32), 1.0)
    with pytest.raises(ValueError, match="observation"):
        p.act(np.full((4, 50, 41), np.nan, dtype=np.float32), 1.0)
    with pytest.raises(ValueError, match="run"):
        uwdt.load_policy("/nonexistent/run")
    with pytest.raises(ValueError, match="target_return"):
        uwdt.load_policy(dt_run, target_return=float("inf"))
    with pytest.raises(ValueError, match="sample"):
        uwdt.load_policy("faster", sample=True)


def test_to_minari_writes_a_dataset_minari_loads(dataset_dir, tmp_path, monkeypatch):
    """Needs `minari[hdf5]` (not installed by CI: skipped there)."""
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    uwdt.to_minari(dataset_dir, "uwdt/test/expert-v0")
    ds = minari.load_dataset("uwdt/test/expert-v0")
    src = uwdt.load_dataset(dataset_dir)
    assert ds.total_episodes == len(src)
    steps = 0
    for k, ep in enumerate(ds.iterate_episodes()):
        n = len(ep.actions)
        assert ep.observations.shape == (n + 1, 4, 50, 41)
        np.testing.assert_array_equal(ep.observations, src.observations(k))
        np.testing.assert_array_equal(ep.actions, src.episode(k)["actions"])
        assert ep.terminations[-1] or ep.truncations[-1]
        assert ep.infos["mcts_visits"].shape == (n + 1, 5)
        steps += n
    assert steps == ds.total_steps == len(src.arrays["actions"])
    # the environment comes back: uwdt's, in the dataset's own scenario, and it replays the
    # first episode's actions to the same ending
    env = ds.recover_environment()
    assert env.spec.id == "uwdt/Roundabout-v0"
    assert env.unwrapped.config["ego_speed"] == src.meta["spec"]["scenario"]["ego_speed"]
    first = src.episode(0)
    episode = next(ds.iterate_episodes())
    assert int(episode.infos["episode_seed"][0]) == first["seed"]
    obs, _ = env.reset(options={"episode_seed": int(episode.infos["episode_seed"][0])})
    np.testing.assert_array_equal(obs, src.observations(0)[0])
    for a in first["executed_actions"]:
        obs, r, terminated, truncated, _ = env.step(int(a))
    np.testing.assert_array_equal(obs, src.observations(0)[-1])
    assert (terminated, truncated) == (bool(first["terminations"][-1]), bool(first["truncations"][-1]))


def play_batch(run, n, seed, steps, **kw):
    """A PolicyBatch over the Rust vector env with next-step autoreset: every env's actions
    per episode."""
    envs = uwdt.RoundaboutVectorEnv(num_envs=n)
    policy = uwdt.load_policy(run, num_envs=n, **kw)
    obs, info = envs.reset(seed=seed)
    policy.reset(seed)
    episodes = [[[]] for _ in range(n)]
    actions = policy.act(obs)
    for _ in range(steps):
        obs, rewards, te, tr, info = envs.step(actions)
        for i in range(n):
            if not info["_reset"][i]:
                episodes[i][-1].append(int(actions[i]))
            if te[i] or tr[i]:
                episodes[i].append([])
        actions = policy.act(obs, rewards, starts=info["_reset"])
    return [[e for e in env if e] for env in episodes]


def test_a_policy_batch_plays_as_n_single_policies(dt_run, sac_run):
    for run, kw in ((dt_run, {}), (sac_run, {"sample": True})):
        batch = play_batch(run, 3, 30, 40, **kw)
        for i in range(3):
            single = play_python(uwdt.load_policy(run, **kw), 30 + i, len(batch[i]))
            # the batch's last episode of each env may be cut off by the step budget
            assert batch[i][:-1] == single[:-1], (run, i)
            assert single[-1][: len(batch[i][-1])] == batch[i][-1]
        assert sum(len(e) for e in batch) >= 4  # episodes ended and autoreset inside the run


def test_policy_batch_bad_input(dt_run):
    p = uwdt.load_policy(dt_run, num_envs=2)
    assert p.num_envs == 2 and p.algorithm == "dt"
    obs, _ = uwdt.RoundaboutVectorEnv(num_envs=2).reset(seed=0)
    with pytest.raises(ValueError, match="expected 2 rows"):
        p.act(obs[:1])
    with pytest.raises(ValueError, match="observations: rows of shape"):
        p.act(np.zeros((2, 4, 50, 40), dtype=np.float32))
    p.act(obs)
    with pytest.raises(ValueError, match="rewards: required: environment 0"):
        p.act(obs)
    with pytest.raises(ValueError, match="rewards: 3 values"):
        p.act(obs, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="starts: .* expected booleans"):
        p.act(obs, [0.0, 0.0], starts=[0, 1])
    with pytest.raises(ValueError, match=r"rewards\[1\]: NaN, expected a finite"):
        p.act(obs, [0.0, float("nan")])
    with pytest.raises(ValueError, match="num_envs"):
        uwdt.load_policy(dt_run, num_envs=0)
    with pytest.raises(ValueError, match="seed"):
        p.reset(2**64 - 1)
    # a refused call moved no player: the batch goes on as if it had not been made
    fresh = uwdt.load_policy(dt_run, num_envs=2)
    fresh.act(obs)
    assert np.array_equal(p.act(obs, [0.5, 0.5]), fresh.act(obs, [0.5, 0.5]))
