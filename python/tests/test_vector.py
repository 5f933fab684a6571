"""VecEnv: Gymnasium's vector conventions, autoreset, threads, the GIL."""

import sys
import threading
import time

import numpy as np
import pytest

from gymnasium.vector import AutoresetMode

import territory_env as te


def test_spaces_follow_gymnasium_s_vector_conventions():
    env = te.VecEnv(8)
    assert env.num_envs == 8
    assert env.single_observation_space.shape == (5,)
    assert env.single_action_space.shape == (1,)
    assert env.action_space.sample().shape == (8, 1)
    assert env.observation_space.shape == (8, 5)
    obs, info = env.reset(seed=3)
    assert obs.shape == (8, 5) and obs in env.observation_space
    obs, rew, term, trunc, info = env.step(env.action_space.sample())
    assert rew.shape == term.shape == trunc.shape == (8,)
    guards = te.VecEnv(4, learners="guards")
    assert guards.single_observation_space.shape == (2, 3)
    assert guards.action_space.sample().shape == (4, 2)
    every = te.VecEnv(4, learners="all")
    assert every.single_observation_space.shape == (3, 5)
    obs, _ = every.reset(seed=0)
    assert obs in every.observation_space
    assert (obs[:, :2, 3:] == 0).all(), "a guard's three inputs are padded to the invader's five"
    _, rew, *_ = every.step(every.action_space.sample())
    assert rew.shape == (4, 3)


# With two invaders, the learner's episode (and its game, in a VecEnv) ends when it stops,
# while the other invader may play on.
@pytest.mark.parametrize("scenario", ["paper-two-guards", "four-guards-two-invaders"])
def test_game_i_is_the_lone_invader_env_of_its_game_seed_and_resets_itself(scenario):
    n, seed = 5, 20
    vec = te.VecEnv(n, scenario, start="arena", autoreset_mode="same_step")
    lone = [te.InvaderEnv(scenario=scenario, start="arena") for _ in range(n)]
    obs, _ = vec.reset(seed=seed)
    for i, (e, s) in enumerate(zip(lone, te.game_seeds(seed, n))):
        o, _ = e.reset(seed=s)
        np.testing.assert_array_equal(obs[i], o)
    ends = 0
    for t in range(3000):
        a = np.full((n, 1), 0.3 + 0.01 * (t % 50))
        obs, rew, term, trunc, info = vec.step(a)
        for i, e in enumerate(lone):
            o, r, te_, tr, inf = e.step(a[i])
            assert rew[i] == r
            assert (term[i], trunc[i]) == (te_, tr)
            if te_ or tr:
                ends += 1
                assert info["_final_obs"][i]
                np.testing.assert_array_equal(info["final_obs"][i], o)
                assert info["final_info"]["payoff"][i] == inf["payoff"]
                assert info["final_info"]["steps"][i] == inf["steps"]
                assert vec.outcome(info["final_info"]["outcome"][i]) == inf["outcome"]
                o, _ = e.reset()
            elif info:
                assert not info["_final_obs"][i] and np.isnan(info["final_info"]["payoff"][i])
            np.testing.assert_array_equal(obs[i], o)
    assert ends >= n, f"only {ends} games ended"


def test_an_invader_s_game_resets_when_it_is_caught_while_the_other_invader_plays():
    # Four guards, two invaders; the learner (slot 4, from its region about (5, 25)) runs for the
    # guards in the middle of the arena. Observing the whole state, a game's last observation
    # shows who still played when it ended.
    n = 8
    vec = te.VecEnv(n, "four-guards-two-invaders", observation="state", rewards="payoff", autoreset_mode="same_step")
    vec.reset(seed=0)
    a = np.full((n, 1), -np.pi / 4)
    early = 0
    for _ in range(2000):
        obs, rew, term, trunc, info = vec.step(a)
        if not info:
            assert (rew == 0).all()
            continue
        ended = info["_final_obs"] & term
        final = info["final_obs"][ended].reshape(-1, 6, 4)
        assert (final[:, 4, 3] == 0).all(), "a game ends only once its invader has stopped"
        early += (final[:, 5, 3] == 1).sum()
        for code, r in zip(info["final_info"]["outcome"][ended], rew[ended]):
            assert vec.outcome(code) in ("captured", "reached", "mixed")
            if vec.outcome(code) == "captured":
                assert r < 0, "minus its payoff, at its end"
        nxt = obs[ended].reshape(-1, 6, 4)
        assert (nxt[:, :, 3] == 1).all(), "the next game starts with everyone in play"
    assert early >= 3, f"{early} games ended while the other invader played on"


def test_next_step_autoreset_is_the_lone_env_step_for_step():
    # Gymnasium's default: the step that ends a game answers its last observation and the
    # ending's info; the next step resets it, ignores its action, and rewards nothing.
    n, seed = 4, 8
    vec = te.VecEnv(n, start="arena")
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    lone = [te.InvaderEnv(start="arena") for _ in range(n)]
    obs, _ = vec.reset(seed=seed)
    for e, s in zip(lone, te.game_seeds(seed, n)):
        e.reset(seed=s)
    pending = np.zeros(n, dtype=bool)
    ends = 0
    for t in range(4000):
        a = np.full((n, 1), 0.3 + 0.01 * (t % 50))
        obs, rew, term, trunc, info = vec.step(a)
        for i, e in enumerate(lone):
            if pending[i]:
                o, _ = e.reset()
                assert (rew[i], term[i], trunc[i]) == (0.0, False, False)
                assert not (info and info["_payoff"][i])
                pending[i] = False
            else:
                o, r, te_, tr, inf = e.step(a[i])
                assert (rew[i], term[i], trunc[i]) == (r, te_, tr)
                if te_ or tr:
                    pending[i], ends = True, ends + 1
                    assert info["_payoff"][i] and info["payoff"][i] == inf["payoff"]
                    assert info["steps"][i] == inf["steps"] and vec.outcome(info["outcome"][i]) == inf["outcome"]
            np.testing.assert_array_equal(obs[i], o)
    assert ends >= n, f"only {ends} games ended"


def test_make_vec_gives_the_vec_env_and_gymnasium_s_vector_wrappers_take_it():
    import gymnasium as gym
    from gymnasium.wrappers import vector as vw

    env = gym.make_vec("territory_env/Invader-v0", num_envs=16, vectorization_mode="vector_entry_point",
                       guards="apollonius", start="arena")
    assert isinstance(env.unwrapped, te.VecEnv) and env.num_envs == 16
    guards = gym.make_vec("territory_env/Guards-v0", num_envs=4, vectorization_mode="vector_entry_point")
    assert guards.single_action_space.shape == (2,)
    capped = gym.make_vec("territory_env/Invader-v0", num_envs=2, vectorization_mode="vector_entry_point",
                          max_episode_steps=50)
    capped.reset(seed=0)
    for _ in range(49):
        assert not capped.step(capped.action_space.sample())[3].any()
    assert capped.step(capped.action_space.sample())[3].all(), "truncated at max_episode_steps"
    env = vw.RecordEpisodeStatistics(env)
    env = vw.NormalizeObservation(env)
    env = vw.FlattenObservation(env)
    env = vw.DtypeObservation(env, np.float32)
    env = vw.NormalizeReward(env)
    env = vw.RescaleAction(env, -1.0, 1.0)
    env = vw.ClipAction(env)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (16, 5)
    episodes = 0
    for _ in range(1500):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        if "episode" in info:
            episodes += info["_episode"].sum()
    assert episodes > 0 and obs.dtype == np.float32


def test_one_thread_and_two_give_the_same_numbers():
    def run(threads):
        env = te.VecEnv(300, learners="all", threads=threads, start="arena")
        out = [env.reset(seed=4)[0]]
        rng = np.random.default_rng(0)
        for _ in range(400):
            obs, rew, term, trunc, info = env.step(rng.uniform(-4, 4, (300, 3)))
            out += [obs, rew, term, trunc]
        return out

    for a, b in zip(run(1), run(2)):
        np.testing.assert_array_equal(a, b)


def test_optimal_actions_everywhere_give_optimal_play():
    env = te.VecEnv(3, learners="all", start="scenario")
    env.reset(seed=0)
    for _ in range(5000):
        obs, rew, term, trunc, info = env.step(env.optimal_actions())
        if info:
            np.testing.assert_allclose(info["payoff"], 5.173443932931987, atol=1e-9)
            assert (info["steps"] > 0).all() and info["_steps"].all()
            return
    pytest.fail("no game ended")


def test_the_gil_is_released_while_the_games_step():
    # A Python thread notes the time every few hundred counts while the main thread steps a big
    # batch (the guards plan in Rust: some 5 us a game). Python code runs only with the GIL, so
    # a note dated inside a step proves the step released it. The GIL can change hands for a
    # switch interval (5 ms) on either side of the call, so only notes well inside count.
    env = te.VecEnv(20_000, learners="invader", guards="apollonius")
    env.reset(seed=0)
    actions = env.action_space.sample()
    notes, running = [], [True]

    def noter():
        k = 0
        while running[0]:
            k += 1
            if k % 256 == 0:
                notes.append(time.perf_counter())

    t = threading.Thread(target=noter)
    t.start()
    calls = []
    try:
        for _ in range(6):
            t0 = time.perf_counter()
            env.step(actions)
            calls.append((t0, time.perf_counter()))
    finally:
        running[0] = False
        t.join()
    margin = 2 * sys.getswitchinterval() + 0.002
    middles = [(a + margin, b - margin) for a, b in calls if b - a > 3 * margin]
    assert len(middles) >= 3, f"steps of {[round(b - a, 4) for a, b in calls]} s: too short to tell"
    noted = [sum(lo < n < hi for n in notes) for lo, hi in middles]
    assert all(k > 0 for k in noted), f"notes inside each step's middle: {noted}"

def test_bad_batches_are_refused_with_the_game_named():
    env = te.VecEnv(4)
    env.reset(seed=0)
    a = np.zeros((4, 1))
    a[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"game 2: the heading of learner 0 \(slot 2\) is NaN"):
        env.step(a)
    with pytest.raises(ValueError, match=r"expected \(4, 1\)"):
        env.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match="learners 'cats'"):
        te.VecEnv(2, learners="cats")
    with pytest.raises(ValueError, match="at least one game"):
        te.VecEnv(0)
