"""The vector environment: gymnasium's make_vec, equal to N single environments, the same
batch whatever the thread count, next-step autoreset."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import uwdt

N = 6


def actions_at(t):
    return np.array([(t + i) % 5 for i in range(N)], dtype=np.int64)


def run_vector(threads, steps=40):
    v = uwdt.RoundaboutVectorEnv(num_envs=N, threads=threads)
    obs, _ = v.reset(seed=100)
    out = [obs]
    for t in range(steps):
        o, r, te, tr, info = v.step(actions_at(t))
        out.append((o, r, te, tr, info["_reset"]))
    return out


def test_make_vec_gives_the_rust_batch():
    v = gym.make_vec("uwdt/Roundabout-v0", num_envs=4)
    assert isinstance(v.unwrapped, uwdt.RoundaboutVectorEnv)
    assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = v.reset(seed=0)
    assert obs.shape == (4, 4, 50, 41) and obs.dtype == np.float32
    assert v.single_observation_space.shape == (4, 50, 41)
    assert v.action_space == gym.spaces.MultiDiscrete([5] * 4)
    assert info["_speed"].all()


def test_the_batch_is_n_single_envs_with_next_step_autoreset():
    batch = run_vector(threads=2)
    for i in range(N):
        env = uwdt.RoundaboutEnv()
        obs, _ = env.reset(seed=100 + i)
        np.testing.assert_array_equal(batch[0][i], obs)
        done = False
        resets = 0
        for t in range(40):
            o, r, te, tr, was_reset = batch[t + 1]
            if done:
                # the step after the end resets: action ignored, reward 0, flags clear
                obs, _ = env.reset()
                assert was_reset[i] and r[i] == 0 and not te[i] and not tr[i]
                done = False
                resets += 1
            else:
                obs, reward, term, trunc, _ = env.step(int(actions_at(t)[i]))
                assert not was_reset[i]
                assert (r[i], te[i], tr[i]) == (reward, term, trunc)
                done = term or trunc
            np.testing.assert_array_equal(o[i], obs, err_msg=f"env {i} step {t}")
        assert resets >= 1, "40 steps hold at least one episode end"


def test_same_seed_same_batch_whatever_the_threads():
    a, b = run_vector(threads=1), run_vector(threads=3)
    np.testing.assert_array_equal(a[0], b[0])
    for x, y in zip(a[1:], b[1:]):
        for u, w in zip(x, y):
            np.testing.assert_array_equal(u, w)


def test_unseeded_environments_differ_and_seed_lists_work():
    v = uwdt.RoundaboutVectorEnv(num_envs=3)
    _, info = v.reset()
    assert len(set(info["episode_seed"].tolist())) == 3
    # unseeded, the run seed comes from the OS's entropy: another vector env differs
    w = uwdt.RoundaboutVectorEnv(num_envs=3)
    _, other = w.reset()
    assert v.run_seed is not None and w.run_seed != v.run_seed
    assert other["episode_seed"].tolist() != info["episode_seed"].tolist()
    s = v.run_seed
    _, again = v.reset(seed=[s, s + 1, s + 2])
    assert info["episode_seed"].tolist() == again["episode_seed"].tolist()
    # None in a list: that environment's stream goes on (its second episode)
    _, mixed = v.reset(seed=[s, None, s + 2])
    assert mixed["episode_seed"][0] == info["episode_seed"][0]
    assert mixed["episode_seed"][1] != info["episode_seed"][1]


def _seeded(seed):
    return gym.make("uwdt/Roundabout-v0", observation="none")


def _uwdt_env(observation="kinematics"):
    return lambda: gym.make("uwdt/Roundabout-v0", observation=observation)


def test_gymnasium_sync_and_async_vector_envs_reset_and_step():
    """gymnasium's own vector classes (the CleanRL pattern) over uwdt envs: their info
    arrays take `episode_seed`'s type, uint64, so seeds past 2**63 - 1 fit."""
    seeds = list(range(8))
    for cls in (gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv):
        v = cls([_uwdt_env() for _ in seeds])
        try:
            _, info = v.reset(seed=seeds)
            ep = info["episode_seed"]
            assert ep.dtype == np.uint64
            assert (ep >= 2**63).any(), "these seeds include an episode seed past int64"
            singles = [uwdt.RoundaboutEnv(observation="kinematics").reset(seed=s)[1]["episode_seed"] for s in seeds]
            assert ep.tolist() == [int(x) for x in singles]
            for t in range(12):
                _, r, te, tr, info = v.step(np.full(len(seeds), 3, dtype=np.int64))
                assert r.shape == (len(seeds),)
        finally:
            v.close()


def test_unseeded_single_envs_start_apart():
    """Four envs never given a seed draw four run seeds, as gymnasium's do: a
    SyncVectorEnv of them is not four copies of one world."""
    v = gym.vector.SyncVectorEnv([_uwdt_env() for _ in range(4)])
    _, info = v.reset()
    assert len(set(info["episode_seed"].tolist())) == 4
    run_seeds = [e.unwrapped.run_seed for e in v.envs]
    assert len(set(run_seeds)) == 4
    # the drawn run seed replays the episode
    env = uwdt.RoundaboutEnv(observation="none")
    _, again = env.reset(seed=run_seeds[0])
    assert again["episode_seed"] == info["episode_seed"][0]
    v.close()


def test_numpy_integers_are_counts_too():
    v = uwdt.RoundaboutVectorEnv(num_envs=np.int64(3), threads=np.int32(2), observation="none")
    obs, _ = v.reset(seed=0)
    assert v.num_envs == 3 and obs.shape[0] == 3


def test_the_batch_info_has_the_single_envs_keys():
    """The keys a single env's info has, as gymnasium's SyncVectorEnv batches them."""
    v = uwdt.RoundaboutVectorEnv(num_envs=3, observation="none")
    _, info = v.reset(seed=40)
    _, single = uwdt.RoundaboutEnv(observation="none").reset(seed=41)
    assert info["n_circ"][1] == single["n_circ"] and info["n_interact"][1] == single["n_interact"]
    assert info["lane_index"].dtype == object and info["lane_index"][1] == tuple(single["lane_index"])
    for k, x in single["rewards"].items():
        assert info["rewards"][k][1] == x and info["rewards"]["_" + k].all()
    sync = gym.vector.SyncVectorEnv([lambda s=s: _seeded(s) for s in (40, 41, 42)])
    _, ref = sync.reset(seed=[40, 41, 42])
    for k in ("n_circ", "n_interact", "rewards", "lane_index", "episode_seed"):
        assert k in ref and k in info, k
    # the batch's effective configuration is its single envs'
    assert v.config == uwdt.RoundaboutEnv(observation="none").config


def test_per_environment_states_render_and_attribute_access():
    single = uwdt.RoundaboutEnv(observation="none")
    single.reset(seed=5)
    single.step(3)
    state = single.state()
    vec = gym.make_vec("uwdt/Roundabout-v0", num_envs=3, observation="none", render_mode="rgb_array")
    vec.reset(seed=9)
    sampled = vec.unwrapped.call("state")
    # environment 1 from the state, the others as a reset without it
    vec.reset(seed=[9, None, 11], options={"state": [None, state, None]})
    after = vec.unwrapped.call("state")
    assert after[1]["vehicles"] == state["vehicles"]
    assert after[0]["vehicles"] == sampled[0]["vehicles"]  # seed 9 again: the same episode
    assert after[0]["vehicles"] != after[2]["vehicles"]
    # one state for every environment
    vec.reset(options={"state": state})
    assert all(s["vehicles"] == state["vehicles"] for s in vec.unwrapped.call("state"))
    # the batch steps it as the single env does
    single2 = uwdt.RoundaboutEnv(observation="none")
    single2.reset(options={"state": state})
    _, r, *_ = vec.step(np.array([1, 1, 1]))
    _, r1, *_ = single2.step(1)
    assert np.allclose(r, r1)
    assert vec.unwrapped.call("get_available_actions") == tuple(single2.get_available_actions() for _ in range(3))
    frames = vec.render()
    assert len(frames) == 3 and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames)
    assert np.array_equal(frames[0], frames[2])
    single2.render_mode = "rgb_array"
    assert np.array_equal(frames[0], single2.render())
    vec.unwrapped.set_attr("render_scale", [1.0, 4.0, 4.0])
    small = vec.render()
    assert small[0].shape[0] < small[1].shape[0] and np.array_equal(small[1], frames[1])
    assert vec.unwrapped.get_attr("render_scale") == (1.0, 4.0, 4.0)
    assert vec.unwrapped.get_attr("config") == (vec.unwrapped.config,) * 3
    assert vec.unwrapped.call("action_space") == (gym.spaces.Discrete(5),) * 3
    assert len(vec.unwrapped.call("render")) == 3
    with pytest.warns(UserWarning, match="without render_mode"):
        assert uwdt.RoundaboutVectorEnv(num_envs=2).render() is None
    vec.close()
