"""Bad input raises ValueError naming the field — never a Rust panic; two threads on one
environment get a RuntimeError, never a race."""
from __future__ import annotations

import threading

import numpy as np
import pytest

import uwdt


def raises(field, fn, *args, **kwargs):
    with pytest.raises(ValueError) as e:
        fn(*args, **kwargs)
    assert field in str(e.value), str(e.value)
    return str(e.value)


def test_actions():
    env = uwdt.RoundaboutEnv()
    raises("reset()", env.step, 1)
    env.reset(seed=0)
    raises("action", env.step, 5)
    raises("action", env.step, -1)
    raises("action", env.step, 1.5)
    raises("action", env.step, "1")
    raises("action", env.step, True)
    raises("action", env.step, np.array([1, 2]))
    env.step(np.int64(1))
    env.step(np.array(3))
    v = uwdt.RoundaboutVectorEnv(num_envs=2)
    v.reset(seed=0)
    raises("actions", v.step, [1])
    raises("actions", v.step, [1.0, 2.0])
    raises("actions[1]", v.step, [1, 7])


def test_episode_end():
    env = uwdt.RoundaboutEnv(config={"env": {"duration": 1.0}})
    env.reset(seed=0)
    while True:
        *_, te, tr, _ = env.step(1)
        if te or tr:
            break
    raises("reset()", env.step, 1)


def test_options_seeds_and_construction():
    env = uwdt.RoundaboutEnv()
    raises("options: unknown key 'densty'", env.reset, options={"densty": "low"})
    raises('options["density"]', env.reset, options={"density": "extreme"})
    raises('options["n_interact"]', env.reset, options={"n_interact": -1})
    raises('options["n_interact"]', env.reset, options={"n_interact": 1000})
    other = uwdt.RoundaboutEnv()
    other.reset(seed=0)
    state = other.state()
    raises("fixes the traffic", env.reset, options={"state": state, "density": "low"})
    raises("seed", env.reset, seed=1, options={"state": state})
    raises('options["n_interact"]', env.reset, options={"n_interact": 2**70})
    raises("render_scale", uwdt.RoundaboutEnv, render_scale=100)
    raises("seed", env.reset, seed=-1)
    raises("seed", env.reset, seed=1.5)
    raises("observation", uwdt.RoundaboutEnv, observation="pixels")
    raises("render_mode", uwdt.RoundaboutEnv, render_mode="window")
    raises("render_mode", uwdt.RoundaboutVectorEnv, num_envs=2, render_mode="human")
    raises("ego_speedd", uwdt.RoundaboutEnv, config={"ego_speedd": 3})
    raises("config", uwdt.RoundaboutEnv, config=42)
    raises("num_envs", uwdt.RoundaboutVectorEnv, num_envs=0)
    raises("duration", uwdt.RoundaboutEnv, config={"env": {"duration": 1e300}})
    vec = uwdt.RoundaboutVectorEnv(num_envs=2)
    raises('options["state"]: 3 states for 2', vec.reset, options={"state": [state] * 3})
    raises('options["state"][1]: int', vec.reset, options={"state": [state, 7]})
    raises('environment 1: options["state"]', vec.reset, options={"state": [None, {"vehicles": 3}]})
    raises("seed: environment 0 starts from", vec.reset, seed=4, options={"state": [state, None]})
    raises("seed: environment 1 starts from", vec.reset, seed=[None, 4], options={"state": [None, state]})
    raises("environment 0: options: \"state\" fixes the traffic", vec.reset, options={"state": state, "density": "low"})
    raises("options: list", vec.reset, options=[1])
    # gymnasium's vector classes raise AttributeError for a name their environments lack
    with pytest.raises(AttributeError, match="'speed': the Rust batch"):
        vec.get_attr("speed")
    with pytest.raises(AttributeError, match="set_attr\\('config'\\)"):
        vec.set_attr("config", {})
    raises("set_attr: 3 values", vec.set_attr, "render_scale", [1.0, 2.0, 3.0])
    raises("render_scale", vec.set_attr, "render_scale", 100.0)
    raises("call('state'): takes no arguments", vec.call, "state", 1)
    raises("state: environment 0 was never reset", uwdt.RoundaboutVectorEnv(num_envs=1).call, "state")


def test_malformed_states_name_the_field():
    env = uwdt.RoundaboutEnv()
    env.reset(seed=0)
    good = env.state()
    raises('options["state"]', env.reset, options={"state": "not json"})
    raises('options["state"]', env.reset, options={"state": {"vehicles": 3}})
    s = dict(good, vehicles=[])
    raises("vehicles", env.reset, options={"state": s})
    v = [dict(x) for x in good["vehicles"]]
    v[0]["speed"] = "fast"
    raises("speed", env.reset, options={"state": dict(good, vehicles=v)})
    v = [dict(x) for x in good["vehicles"]]
    v[0]["lane_index"] = ["nowhere", "ses", 0]
    raises("lane_index", env.reset, options={"state": dict(good, vehicles=v)})


def test_bad_toml_names_the_file_and_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("ego_speed = 'fast'\n")
    msg = raises("bad.toml", uwdt.RoundaboutEnv, config=p)
    assert "ego_speed" in msg, msg
    with pytest.raises(FileNotFoundError):
        uwdt.RoundaboutEnv(config=tmp_path / "missing.toml")


def test_two_threads_on_one_environment_are_refused():
    """Stepping releases the GIL; a second thread on the same environment is told so
    (RuntimeError) instead of racing. A big batch makes each step last milliseconds."""
    v = uwdt.RoundaboutVectorEnv(num_envs=512, threads=1)
    v.reset(seed=0)
    errors, stop = [], threading.Event()

    def hammer():
        a = np.ones(512, dtype=np.int64)
        while not stop.is_set():
            try:
                v.step(a)
            except RuntimeError as e:
                errors.append(str(e))
                stop.set()

    ts = [threading.Thread(target=hammer) for _ in range(2)]
    for t in ts:
        t.start()
    stop.wait(timeout=60)
    stop.set()
    for t in ts:
        t.join()
    assert errors and "another thread" in errors[0], errors
    # and the environment still works afterwards
    v.step(np.ones(512, dtype=np.int64))
