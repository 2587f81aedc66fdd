"""The Stable-Baselines3 adapter (`uwdt.sb3.RoundaboutVecEnv`): equal to SB3's own
`make_vec_env` over single environments, step for step; SB3's algorithms learn on it.
Skipped where stable-baselines3 is not installed."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

import uwdt  # noqa: E402,F401 (registers the environment)
from uwdt.sb3 import RoundaboutVecEnv  # noqa: E402


def test_the_adapter_equals_make_vec_env_of_single_envs():
    n, seed = 4, 123
    ours = RoundaboutVecEnv(num_envs=n, seed=seed)
    theirs = make_vec_env("uwdt/Roundabout-v0", n_envs=n, seed=seed)
    a, b = ours.reset(), theirs.reset()
    assert np.array_equal(a, b)
    rng = np.random.default_rng(0)
    ended = 0
    for t in range(80):
        actions = rng.integers(0, 5, size=n)
        oa, ra, da, ia = ours.step(actions)
        ob, rb, db, ib = theirs.step(actions)
        assert np.array_equal(oa, ob), t
        assert np.allclose(ra, rb) and np.array_equal(da, db), t
        for i in range(n):
            assert ia[i]["crashed"] == ib[i]["crashed"] and ia[i]["speed"] == ib[i]["speed"]
            assert ia[i]["lane_index"] == ib[i]["lane_index"] and ia[i]["rewards"] == ib[i]["rewards"]
            if da[i]:
                ended += 1
                assert np.array_equal(ia[i]["terminal_observation"], ib[i]["terminal_observation"])
                assert ia[i]["TimeLimit.truncated"] == ib[i]["TimeLimit.truncated"]
                assert ours.reset_infos[i]["episode_seed"] == theirs.reset_infos[i]["episode_seed"]
    assert ended >= 4  # same-step autoresets happened and matched
    assert ours.get_attr("render_mode") == [None] * n
    assert ours.env_method("get_available_actions", indices=[1]) == [theirs.env_method("get_available_actions", indices=[1])[0]]
    assert ours.env_is_wrapped(gym.Wrapper) == [False] * n
    ours.close()
    theirs.close()


def test_sb3_learns_on_it_and_seeds_it_as_its_own():
    from stable_baselines3 import DQN

    env = RoundaboutVecEnv(num_envs=4, observation="kinematics")
    env.seed(7)
    first = env.reset()
    env.seed(7)
    assert np.array_equal(env.reset(), first)
    model = DQN("MlpPolicy", env, learning_starts=32, buffer_size=500, train_freq=4, seed=0, verbose=0)
    model.learn(total_timesteps=200)
    action, _ = model.predict(first, deterministic=True)
    assert action.shape == (4,)
    with pytest.raises(ValueError, match="differs between environments"):
        env.set_options([{"density": "low"}, {"density": "high"}, {}, {}])
        env.reset()


def test_rendering_and_per_env_states_through_sb3s_interface():
    env = RoundaboutVecEnv(num_envs=2, seed=1, render_mode="rgb_array", observation="none")
    env.reset()
    state = env.env_method("state")[0]
    env.set_options({"state": state})
    env.reset()
    assert env.env_method("state")[1]["vehicles"] == state["vehicles"]
    images = env.get_images()
    assert len(images) == 2 and np.array_equal(images[0], images[1])
    env.set_attr("render_scale", 1.0, indices=[0])
    assert env.get_attr("render_scale") == [1.0, 4.0]
