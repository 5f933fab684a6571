"""The PettingZoo environment: its API, starts, determinism and errors."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import territory_env as te


@pytest.mark.parametrize(
    "scenario,settings",
    [
        ("paper-two-guards", {}),
        ("paper-two-guards", {"observation": "state"}),
        ("paper-two-guards", {"set": {"facl.frame": "territory"}, "start": "arena"}),
        ("paper-two-guards", {"rewards": "payoff", "set": {"facl.guard_inputs": "distance"}}),
        # Two invaders: each leaves `agents` on its own when it ends.
        ("four-guards-two-invaders", {}),
    ],
)
def test_passes_pettingzoo_s_parallel_api_test(scenario, settings):
    parallel_api_test(te.parallel_env(scenario, **settings), num_cycles=5000)


def test_the_same_seed_gives_the_same_game_and_pettingzoo_s_seed_test_passes():
    parallel_seed_test(lambda: te.parallel_env(start="arena"), num_cycles=200)

    def play(seed):
        env = te.parallel_env()
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        trace = [env.start]
        while env.agents:
            obs, rew, *_ = env.step({a: rng.uniform(-np.pi, np.pi, 1) for a in env.agents})
            trace.append((sorted(obs.items(), key=str), sorted(rew.items())))
        return trace

    a, b, c = play(5), play(5), play(6)
    assert repr(a) == repr(b)
    assert a[0] != c[0], "another seed draws another start"


def test_agents_are_named_by_role_and_slot_and_observe_the_paper_s_inputs():
    env = te.parallel_env()
    assert env.possible_agents == ["guard_0", "guard_1", "invader_2"]
    obs, _ = env.reset(options={"start": "scenario"})
    # Eqs. 4-6 at the test start: guard 1 at (5, 5), guard 2 at (25, 25), the invader at
    # (5, 25), the territory's centre at (22, 8).
    assert env.scenario["territory"]["center"] == [22, 8]
    np.testing.assert_allclose(obs["guard_0"], [np.arctan2(3, 17), 0, 20])
    np.testing.assert_allclose(obs["guard_1"], [np.arctan2(-17, -3), -20, 0])
    np.testing.assert_allclose(obs["invader_2"], [np.arctan2(-17, 17), 0, -20, 20, 0])
    assert env.observation_space("invader_2").shape == (5,)
    assert env.action_space("guard_0").shape == (1,)


def test_starts_come_from_the_regions_the_test_start_or_the_arena():
    env = te.parallel_env()
    spec = env.scenario
    env.reset(seed=1, options={"start": "scenario"})
    assert env.start == [(p["start"]["x"], p["start"]["y"], p["start"]["heading"]) for p in spec["players"]]
    for seed in range(20):
        env.reset(seed=seed, options={"start": "regions"})
        for (x, y, _), p in zip(env.start, spec["players"], strict=True):
            r = p["training_region"]
            assert r["x"][0] <= x <= r["x"][1] and r["y"][0] <= y <= r["y"][1], (x, y, r)
    # Across the arena the invader starts far out: at least halfway from the territory's edge
    # to the farthest corner (train::eval::arena_starts).
    (cx, cy), r = spec["territory"]["center"], spec["territory"]["radius"]
    a = spec["arena"]
    far = max(np.hypot(x - cx, y - cy) for x in (a["x_min"], a["x_max"]) for y in (a["y_min"], a["y_max"]))
    for seed in range(20):
        env.reset(seed=seed, options={"start": "arena"})
        x, y, _ = env.start[2]
        assert np.hypot(x - cx, y - cy) >= r + (far - r) / 2 - 1e-9


def test_bad_input_is_refused_with_the_reason():
    with pytest.raises(ValueError, match='no built-in scenario called "nope"; built-in: paper-two-guards'):
        te.parallel_env("nope")
    with pytest.raises(ValueError, match="time_limit"):
        te.parallel_env(set={"time_limit": -1})
    with pytest.raises(ValueError, match="unknown field `max_time`"):
        te.parallel_env(set={"max_time": 5})
    with pytest.raises(ValueError, match="start 'moon'"):
        te.parallel_env(start="moon")
    env = te.parallel_env()
    env.reset(seed=0)
    before = env.state()
    with pytest.raises(ValueError, match=r"guard_1: a heading must be a finite number, got \[nan\]"):
        env.step({"guard_0": [0.0], "guard_1": [np.nan], "invader_2": [0.0]})
    with pytest.raises(KeyError, match="no action for invader_2"):
        env.step({"guard_0": [0.0], "guard_1": [0.0]})
    with pytest.raises(ValueError, match="1 heading"):
        env.step({"guard_0": [0.0, 1.0], "guard_1": [0.0], "invader_2": [0.0]})
    np.testing.assert_array_equal(env.state(), before)
    env.step({a: [0.0] for a in env.agents})  # still playable
