"""The single environment: gymnasium's checker, highway-env's spaces, seeds and the
golden traces recorded from highway-env 1.12.1."""
from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uwdt
from conftest import GOLDEN, run_uwdt


def test_gymnasium_checker_passes():
    check_env(uwdt.RoundaboutEnv(render_mode="rgb_array"), skip_render_check=False)
    env = gym.make("uwdt/Roundabout-v0")
    assert isinstance(env.unwrapped, uwdt.RoundaboutEnv)
    check_env(env.unwrapped)


def test_spaces_are_highway_envs():
    env = uwdt.RoundaboutEnv()
    assert env.action_space == gym.spaces.Discrete(5)
    assert env.observation_space.shape == (4, 50, 41)
    assert env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 50, 41) and obs.dtype == np.float32
    assert obs.min() >= -1 and obs.max() <= 1
    # the ego sits in cell (25, 20) of the presence layer
    assert obs[0, 25, 20] == 1
    for k in ("speed", "crashed", "arrived", "on_exit_lane", "lane_index", "distance", "rewards", "episode_seed"):
        assert k in info, k
    kin = uwdt.RoundaboutEnv(observation="kinematics")
    o, _ = kin.reset(seed=0)
    assert o.shape == (5, 5) and kin.observation_space.shape == (5, 5)
    none = uwdt.RoundaboutEnv(observation="none")
    o, _ = none.reset(seed=0)
    assert o.shape == (0,)
    _, r, te, tr, info = none.step(3)
    assert {"action", "raw_reward"} <= set(info)


def play(env, seed, actions):
    out = [env.reset(seed=seed)[0]]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append((obs, r, te, tr, info["speed"]))
        if te or tr:
            break
    return out


def test_same_seed_same_episode_and_the_stream_is_uwdt_evals(tmp_path):
    acts = [3, 3, 1, 4, 0, 2, 3, 3]
    a = play(uwdt.RoundaboutEnv(), 11, acts)
    b = play(uwdt.RoundaboutEnv(), 11, acts)
    assert np.array_equal(a[0], b[0])
    for x, y in zip(a[1:], b[1:]):
        assert np.array_equal(x[0], y[0]) and x[1:] == y[1:]
    # reset(seed=S) and the resets after it play `uwdt eval --seed S`'s episodes
    out = tmp_path / "episodes.jsonl"
    run_uwdt("eval", "--policy", "faster", "--episodes", "3", "--seed", "5", "--episodes-out", str(out))
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 3
    env = uwdt.RoundaboutEnv()
    for k, row in enumerate(rows):
        _, info = env.reset(seed=5) if k == 0 else env.reset()
        assert info["episode_seed"] == row["seed"]
        assert info["n_interact"] == row["n_interact"]
        for st in row["steps"]:
            _, r, te, tr, info = env.step(3)
            assert (r, info["speed"], info["crashed"]) == (st["reward"], st["speed"], st["crashed"])


@pytest.mark.parametrize("i", range(28))
def test_golden_traces_from_highway_env(golden_traces, i):
    """Start from a recorded initial state, play its actions, compare every reward, flag
    and speed exactly and every stored grid: presence and velocities exactly, on_road up to
    the few cells whose waypoint lies on a cell edge (the Rust parity test, which re-bins
    such points, shows each is an edge tie)."""
    t = golden_traces[i]
    trace = json.loads((GOLDEN / t["file"]).read_text())
    grids = np.load(GOLDEN / t["grid_file"])
    env = uwdt.RoundaboutEnv()
    obs, info = env.reset(options={"state": trace["initial_state"]})
    assert info["speed"] == trace["initial_info"]["speed"]
    seen = {0: obs}
    for k, (a, st) in enumerate(zip(trace["applied_actions"], trace["steps"])):
        obs, r, te, tr, info = env.step(a)
        seen[k + 1] = obs
        assert (r, te, tr) == (st["reward"], st["terminated"], st["truncated"]), f"step {k + 1}"
        assert info["speed"] == st["info"]["speed"] and info["crashed"] == st["info"]["crashed"]
        assert list(info["lane_index"]) == st["info"]["lane_index"]
    for j, s in enumerate(t["grid_steps"]):
        np.testing.assert_array_equal(seen[s][:3], grids[j][:3], err_msg=f"{t['name']} step {s}")
        assert (seen[s][3] != grids[j][3]).sum() <= 4, f"{t['name']} step {s}: on_road"


def test_a_state_round_trips():
    env = uwdt.RoundaboutEnv()
    env.reset(seed=3)
    for _ in range(3):
        env.step(3)
    state = env.state()
    ref = [env.step(a)[0] for a in (1, 4, 3)]
    again = uwdt.RoundaboutEnv()
    again.reset(options={"state": state})
    for a, o in zip((1, 4, 3), ref):
        np.testing.assert_array_equal(again.step(a)[0], o)


def test_scenarios_by_name_as_the_cli_names_them(tmp_path):
    """`scenario=` is `uwdt eval --scenario`: the same episodes; "calibrated" is the
    default; a dict is read over the named scenario; an unknown name is a ValueError."""
    for name in ("calibrated", "tight"):
        out = tmp_path / f"{name}.jsonl"
        run_uwdt("eval", "--policy", "faster", "--episodes", "4", "--seed", "8",
                 "--scenario", name, "--episodes-out", str(out))
        rows = [json.loads(line) for line in out.read_text().splitlines()]
        envs = [uwdt.RoundaboutEnv(scenario=name)]
        if name == "calibrated":
            envs.append(uwdt.RoundaboutEnv())
        for env in envs:
            for k, row in enumerate(rows):
                env.reset(seed=8) if k == 0 else env.reset()
                got = [env.step(3)[1] for _ in row["steps"]]
                assert got == [st["reward"] for st in row["steps"]], name
    env = gym.make("uwdt/Roundabout-v0", scenario="tight", config={"force_n_interact": 4})
    _, info = env.reset(seed=1)
    assert info["n_interact"] == 4
    with pytest.raises(ValueError, match="calibrated"):
        uwdt.RoundaboutEnv(scenario="loose")
    with pytest.raises(ValueError, match="name"):
        uwdt.RoundaboutEnv(scenario="tight", config={"name": "calibrated"})


def test_density_and_n_interact_options():
    env = uwdt.RoundaboutEnv()
    for _ in range(5):
        assert env.reset(options={"density": "high"})[1]["n_interact"] == 4
    assert env.reset(options={"n_interact": 2})[1]["n_interact"] == 2


def test_config_as_dict_and_toml(tmp_path):
    env = uwdt.RoundaboutEnv(config={"force_n_circ": 0, "force_n_interact": 0, "exit_longitudinals": []})
    _, info = env.reset(seed=0)
    assert info["n_circ"] == 0 and info["n_interact"] == 0
    p = tmp_path / "s.toml"
    p.write_text('name = "calibrated"\nego_speed = 16.0\n[env]\nduration = 5.0\n')
    env = uwdt.RoundaboutEnv(config=p)
    _, info = env.reset(seed=0)
    assert info["speed"] == 16.0
    n = 0
    while True:
        *_, te, tr, _ = env.step(1)
        n += 1
        if te or tr:
            break
    assert n <= 10


def test_render_returns_rgb_frames():
    env = uwdt.RoundaboutEnv(render_mode="rgb_array", render_scale=2.0)
    env.reset(seed=0)
    a = env.render()
    env.step(3)
    b = env.render()
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3
    assert a.shape == b.shape and not np.array_equal(a, b)
    assert uwdt.RoundaboutEnv().render() is None


def test_highway_env_config_keys_at_the_top_level():
    """highway-env's habit: `config={"duration": 5}` truncates after 10 decisions (2 per
    second), and `env.unwrapped.config` shows the effective configuration."""
    env = gym.make("uwdt/Roundabout-v0", config={"duration": 5}, observation="kinematics")
    assert env.unwrapped.config["duration"] == 5
    assert env.unwrapped.config["policy_frequency"] == 2
    lengths = []
    for seed in range(6):
        env.reset(seed=seed)
        n, done, trunc = 0, False, False
        while not done:
            _, _, te, trunc, _ = env.step(4)  # SLOWER: rarely crashes, never exits early
            n += 1
            done = te or trunc
        lengths.append((n, trunc))
    assert all(n <= 10 for n, _ in lengths)
    assert any(n == 10 and t for n, t in lengths), lengths


def test_the_effective_config_round_trips_and_highway_types_are_read():
    env = uwdt.RoundaboutEnv(scenario="tight", config={"observation": {"type": "Kinematics"}})
    c = env.config
    assert c["observation"] == {"type": "Kinematics"} and c["action"] == {"type": "DiscreteMetaAction"}
    assert env.observation_space.shape == (5, 5)
    again = uwdt.RoundaboutEnv(config=c)
    assert again.config == c
    a, b = env.reset(seed=9), again.reset(seed=9)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1]["episode_seed"] == b[1]["episode_seed"]


@pytest.mark.parametrize(
    "config, names",
    [
        ({"screen_width": 600}, "screen_width"),
        ({"vehicles_count": 10}, "vehicles_count"),
        ({"observation": {"type": "TimeToCollision"}}, "observation"),
        ({"observation": {"type": "OccupancyGrid", "grid_size": [[-5, 5], [-5, 5]]}}, "observation"),
        ({"action": {"type": "ContinuousAction"}}, "action"),
        ({"duration": 5, "env": {"duration": 6}}, "duration"),
    ],
)
def test_highway_env_keys_without_a_meaning_here_are_refused_by_name(config, names):
    with pytest.raises(ValueError, match=names):
        uwdt.RoundaboutEnv(config=config)


def test_observation_argument_and_config_must_agree():
    with pytest.raises(ValueError, match="observation"):
        uwdt.RoundaboutEnv(observation="grid", config={"observation": {"type": "Kinematics"}})


def test_the_top_level_env_keys_are_the_scenarios_env_fields():
    from uwdt import _args

    env = uwdt.RoundaboutEnv(observation="none")
    assert set(json.loads(env._sim.config_json)["env"]) == set(_args.ENV_KEYS)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copy_steps_as_the_original(how):
    """rl-agents' planners deep-copy the env; subprocess vector envs pickle it: the copy
    goes on from the same state, episode after episode, as the original does."""
    import copy
    import pickle

    env = gym.make("uwdt/Roundabout-v0", scenario="tight")
    env.reset(seed=12)
    for a in (3, 3, 1):
        env.step(a)
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    assert twin.unwrapped.config == env.unwrapped.config
    for t in range(40):  # past the episode's end: the next episodes of the stream agree too
        a = (3, 1, 4, 0, 2)[t % 5]
        x, y = env.step(a), twin.step(a)
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4]
        assert {k: v for k, v in x[4].items() if k != "lane_index"} == {
            k: v for k, v in y[4].items() if k != "lane_index"
        } and tuple(x[4]["lane_index"]) == tuple(y[4]["lane_index"])
        if x[2] or x[3]:
            a0, b0 = env.reset(), twin.reset()
            np.testing.assert_array_equal(a0[0], b0[0])
            assert a0[1]["episode_seed"] == b0[1]["episode_seed"]
    # a copy before the first reset is fine too
    fresh = copy.deepcopy(uwdt.RoundaboutEnv(observation="none"))
    assert fresh.reset(seed=1)[1]["episode_seed"] == uwdt.RoundaboutEnv(observation="none").reset(seed=1)[1]["episode_seed"]


def test_the_action_type_names_the_actions_as_highway_env():
    env = gym.make("uwdt/Roundabout-v0", observation="none")
    at = env.unwrapped.action_type
    assert at.actions == {0: "LANE_LEFT", 1: "IDLE", 2: "LANE_RIGHT", 3: "FASTER", 4: "SLOWER"}
    assert at.actions_indexes["IDLE"] == 1 and at.space() == env.action_space
    assert tuple(at.actions.values()) == uwdt.ACTIONS


def test_configure_takes_effect_at_the_next_reset_and_keeps_the_stream():
    """highway-env's `env.configure({...}); env.reset()`: the next episode has the new
    settings and is the one the stream would have played next."""
    env = uwdt.RoundaboutEnv(observation="none")
    ref = uwdt.RoundaboutEnv(observation="none")
    env.reset(seed=5)
    ref.reset(seed=5)
    env.configure({"duration": 5, "observation": {"type": "Kinematics"}})
    assert env.config["duration"] == 11  # not before the reset
    obs, info = env.reset()
    _, want = ref.reset()
    assert env.config["duration"] == 5 and obs.shape == (5, 5) == env.observation_space.shape
    assert info["episode_seed"] == want["episode_seed"]
    n, done = 0, False
    while not done:
        _, _, te, tr, _ = env.step(4)
        n += 1
        done = te or tr
    assert n <= 10
    with pytest.raises(ValueError, match="screen_width"):
        env.configure({"screen_width": 600})
    with pytest.raises(ValueError):
        env.configure({"env": {"duration": -1}})


def test_available_actions_are_highway_envs_along_the_fixture_traces():
    from conftest import ROOT

    fixture = json.loads((ROOT / "tests" / "fixtures" / "available_actions.json").read_text())["traces"]
    env = gym.make("uwdt/Roundabout-v0", observation="none")
    points = 0
    for name in sorted(fixture)[::7]:  # every seventh trace: the Rust test takes all 80
        trace = json.loads((ROOT / "tests" / "fixtures" / "traces" / f"{name}.json").read_text())
        env.reset(options={"state": trace["initial_state"]})
        for k, theirs in enumerate(fixture[name]):
            if k > 0:
                env.step(trace["applied_actions"][k - 1])
            assert env.unwrapped.get_available_actions() == theirs, (name, k)
            assert env.unwrapped.action_type.get_available_actions() == theirs
            points += 1
    assert points > 100
    with pytest.raises(ValueError, match="reset"):
        uwdt.RoundaboutEnv().get_available_actions()


def test_human_render_mode_needs_pygame_and_says_so(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pygame", None)  # as if not installed
    with pytest.raises(ValueError, match="pip install pygame"):
        uwdt.RoundaboutEnv(render_mode="human")
    # (gymnasium.make, seeing no "human" among the modes of an install without pygame,
    # wraps the rgb_array mode in its own HumanRendering, which asks for pygame itself)


def test_human_render_mode_shows_every_step_in_a_window(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # no display needed
    env = gym.make("uwdt/Roundabout-v0", render_mode="human", render_scale=1.0, observation="none")
    env.reset(seed=0)
    window = env.unwrapped._window
    assert window._screen is not None  # reset showed the first frame
    env.step(3)
    assert env.render() is None  # gymnasium's human mode returns nothing
    import pygame

    shown = pygame.surfarray.array3d(window._screen).swapaxes(0, 1)
    assert np.array_equal(shown, env.unwrapped._sim.render(scale=1.0))
    env.close()
    assert window._screen is None


def test_an_episode_seed_replays_that_episode_and_leaves_the_stream():
    env = uwdt.RoundaboutEnv(observation="none")
    env.reset(seed=40)
    _, second = env.reset()
    third_state = (env.reset(), env.state())[1]
    again = uwdt.RoundaboutEnv(observation="none")
    again.reset(seed=40)
    again.reset()
    _, info = again.reset(options={"episode_seed": second["episode_seed"]})  # numpy's uint64 too
    assert info["episode_seed"] == second["episode_seed"]
    assert again.state()["vehicles"] != third_state["vehicles"]
    again.reset()  # the stream goes on where it was: its third episode
    assert again.state()["vehicles"] == third_state["vehicles"]
    with pytest.raises(ValueError, match="not both"):
        again.reset(seed=1, options={"episode_seed": 5})
    with pytest.raises(ValueError, match="give one"):
        again.reset(options={"episode_seed": 5, "state": third_state})
    with pytest.raises(ValueError, match='options\\["episode_seed"\\]'):
        again.reset(options={"episode_seed": -1})
