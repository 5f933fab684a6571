"""The package plays exactly the game of `territory eval`: optimal play to 1e-9, step by step,
and a stored FACL policy driven from Python to the payoff the CLI gives it."""

import csv

import numpy as np
import pytest
from conftest import run_json

import territory_env as te

# The tolerance: the same double-precision arithmetic in the same order gives the same bits;
# 1e-9 leaves room only for a heading turned into a frame and back (a rounding or two), never
# for a different game.
TOL = 1e-9


def read_trajectory(path):
    """`territory eval --trajectory`'s CSV as frames of `[x, y, heading, active]` per slot."""
    frames = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            frames.setdefault(int(row["step"]), []).append(
                [float(row["x"]), float(row["y"]), float(row["heading"]), float(row["active"])]
            )
    return np.array([frames[k] for k in sorted(frames)])


def test_every_agent_taking_optimal_actions_is_territory_eval_s_game(territory, tmp_path):
    csv_path = tmp_path / "optimal.csv"
    cli = run_json(territory, "eval", "--trajectory", str(csv_path))
    want = read_trajectory(csv_path)
    assert cli["payoff"] == pytest.approx(5.173, abs=5e-4)

    env = te.parallel_env()
    env.reset(seed=0, options={"start": "scenario"})
    frames = [env.state().reshape(-1, 4)]
    while env.agents:
        _, _, _, _, infos = env.step(env.optimal_actions())
        frames.append(env.state().reshape(-1, 4))
    got = np.array(frames)
    assert infos["invader_2"]["outcome"] == cli["outcome"]
    assert infos["invader_2"]["steps"] == cli["steps"]
    assert abs(infos["invader_2"]["payoff"] - cli["payoff"]) <= TOL
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)


def test_a_stored_policy_driven_from_python_scores_what_territory_eval_gives_it(territory, trained):
    # The guards of the file, each played from Python by `Policy`, against the Apollonius
    # invader in Rust.
    cli = run_json(territory, "eval", "--guards", f"frozen:{trained}")
    guards = [te.Policy(trained, slot) for slot in (0, 1)]
    env = te.GuardsEnv(invader="apollonius", start="scenario", set=guards[0].settings)
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step([g(o) for g, o in zip(guards, obs)])
        done = term or trunc
    assert info["outcome"] == cli["outcome"]
    assert abs(info["payoff"] - cli["payoff"]) <= TOL

    # The invader of the file, played from Python, against the Apollonius guards.
    cli = run_json(territory, "eval", "--invader", f"frozen:{trained}")
    invader = te.Policy(trained, 2)
    env = te.InvaderEnv(guards="apollonius", start="scenario")
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step([invader(obs)])
        done = term or trunc
    assert (info["outcome"], info["steps"]) == (cli["outcome"], cli["steps"])
    assert abs(info["payoff"] - cli["payoff"]) <= TOL


def test_a_stored_policy_as_the_opponent_in_rust_scores_what_territory_eval_gives_it(territory, trained):
    cli = run_json(territory, "eval", "--guards", f"frozen:{trained}")
    env = te.InvaderEnv(guards=str(trained), start="scenario")
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(env.optimal_actions())
        done = term or trunc
    assert abs(info["payoff"] - cli["payoff"]) <= TOL


def test_arena_starts_are_territory_eval_s_arena_starts(territory):
    # `territory eval --starts 3 --starts-from arena --seed 3` draws its starts one after
    # another on one stream of the seed; a reset with the seed, then two more resets, draw the
    # same three, and optimal play from them has the optimal payoffs the CLI reports.
    cli = run_json(territory, "eval", "--starts", "3", "--starts-from", "arena", "--seed", "3")
    assert cli["counted"] == 3, "every start of this seed can be stopped"
    env = te.parallel_env(start="arena")
    payoffs = []
    for k in range(3):
        env.reset(seed=3 if k == 0 else None)
        while env.agents:
            _, _, _, _, infos = env.step(env.optimal_actions())
        payoffs.append(infos["invader_2"]["payoff"])
    assert abs(np.mean(payoffs) - cli["mean_optimal_payoff"]) <= TOL
