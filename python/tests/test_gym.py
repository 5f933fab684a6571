"""The Gymnasium environments: the checker, opponents in Rust, determinism and errors."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import territory_env as te


@pytest.mark.parametrize(
    "make",
    [
        lambda trained: te.InvaderEnv(),
        lambda trained: te.InvaderEnv(guards="straight", observation="state", rewards="payoff"),
        lambda trained: te.InvaderEnv(guards=str(trained), start="arena"),
        lambda trained: te.InvaderEnv(set={"facl.frame": "territory", "facl.frame_mates": True}),
        lambda trained: te.GuardsEnv(),
        lambda trained: te.GuardsEnv(invader=str(trained), start="scenario"),
        lambda trained: te.GuardsEnv(scenario="four-guards-two-invaders", invader="straight"),
    ],
    ids=["invader", "invader-state-payoff", "invader-vs-facl", "invader-territory-frame", "guards",
         "guards-vs-facl", "four-guards"],
)
def test_passes_gymnasium_s_check_env(make, trained):
    env = make(trained)
    # check_env's only warning here is its advice to scale Box actions to [-1, 1]; headings are
    # radians (docs/python.md says how to rescale).
    with pytest.warns(UserWarning, match="symmetric and normalized"):
        check_env(env, skip_render_check=True)


def play(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(1)
    trace = [obs]
    done = False
    while not done:
        a = env.optimal_actions() if actions == "optimal" else rng.uniform(-np.pi, np.pi, env.action_space.shape)
        obs, r, term, trunc, info = env.step(a)
        trace.append((obs, r))
        done = term or trunc
    return trace, info


def test_the_same_seed_gives_the_same_episode():
    a, ia = play(te.InvaderEnv(), 9, "random")
    b, ib = play(te.InvaderEnv(), 9, "random")
    c, _ = play(te.InvaderEnv(), 10, "random")
    assert repr(a) == repr(b) and ia == ib
    assert not np.array_equal(a[0], c[0])


def test_the_optimal_invader_against_apollonius_guards_is_optimal_play():
    trace, info = play(te.InvaderEnv(start="scenario"), 0, "optimal")
    assert info["outcome"] == "captured"
    assert info["payoff"] == pytest.approx(5.173443932931987, abs=1e-9)
    trace, info = play(te.GuardsEnv(start="scenario"), 0, "optimal")
    assert info["payoff"] == pytest.approx(5.173443932931987, abs=1e-9)
    assert info["rewards"].shape == (2,)


def test_a_guard_policy_for_the_invader_s_slot_is_refused(trained, tmp_path):
    import json

    file = json.loads(trained.read_text())
    file["players"] = [p for p in file["players"] if p["role"] == "guard"]
    guards_only = tmp_path / "guards.json"
    guards_only.write_text(json.dumps(file))
    with pytest.raises(ValueError, match="no invader policy for slot 2"):
        te.GuardsEnv(invader=str(guards_only))
    with pytest.raises(ValueError, match='controller "nobody": one of apollonius, straight, policy'):
        te.InvaderEnv(guards="nobody")
    with pytest.raises(ValueError, match='observation "pixels": one of inputs, state'):
        te.InvaderEnv(observation="pixels")
    with pytest.raises(ValueError, match='rewards "points": one of paper, payoff'):
        te.VecEnv(2, rewards="points")
    env = te.InvaderEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step([np.inf])
    with pytest.raises(ValueError, match="1 heading"):
        env.step([0.0, 0.0])


def test_the_envs_are_registered_with_gymnasium():
    import gymnasium as gym

    env = gym.make("territory_env/Invader-v0", guards="straight", start="scenario")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5,)
    env = gym.make("territory_env/Guards-v0")
    assert env.action_space.shape == (2,)
