"""Every environment pickles and deep-copies: the copy is rebuilt from the original's
arguments and its game's state, plays on exactly as the original does, and is independent of
it; so SuperSuit's vector constructors, which copy environments, work."""

import copy
import pickle

import numpy as np
import pytest

import territory_env as te


# Games of at most 10 s (1,000 steps), so that a few thousand steps see several resets.
SHORT = {"time_limit": 10}


def copies(env):
    return [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]


def play_gym(env, actions):
    """Steps a Gymnasium env through `actions`, resetting (unseeded: the draws go on) at each
    end; answers everything it said."""
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs.tolist(), r, term, trunc, repr(info)))
        if term or trunc:
            out.append(env.reset()[0].tolist())
    return out


@pytest.mark.parametrize(
    "make",
    [
        lambda request: te.InvaderEnv(start="arena", set=SHORT),
        lambda request: te.InvaderEnv(guards=str(request.getfixturevalue("trained")), start="arena", set=SHORT),
        lambda request: te.InvaderEnv(scenario="four-guards-two-invaders", observation="state", set=SHORT),
        lambda request: te.GuardsEnv(invader="straight", set=SHORT),
    ],
    ids=["invader", "invader-vs-facl", "four-guards-state", "guards"],
)
def test_a_copied_gymnasium_env_plays_on_as_the_original_and_alone(make, request):
    env = make(request)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(120):
        env.step(env.action_space.sample())
    actions = rng.uniform(-np.pi, np.pi, (3000,) + env.action_space.shape)
    for twin in copies(env):
        assert twin is not env and twin._core is not env._core
        # The copy is independent: playing it leaves the original where it was.
        before = env.state().copy()
        theirs = play_gym(twin, actions)
        np.testing.assert_array_equal(env.state(), before)
        mine = play_gym(copy.deepcopy(env), actions)
        assert mine == theirs
        assert sum(isinstance(x, list) for x in theirs) >= 2, "the copies reset and drew the same starts"


def test_a_copied_parallel_env_plays_on_as_the_original():
    env = te.parallel_env(start="arena", set=SHORT)
    env.reset(seed=1)
    for _ in range(50):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    twin = pickle.loads(pickle.dumps(env))
    assert twin.agents == env.agents
    rng = np.random.default_rng(2)
    for _ in range(2000):
        if not env.agents:
            assert env.reset()[0].keys() == twin.reset()[0].keys()
        actions = {a: rng.uniform(-3, 3, (1,)) for a in env.agents}
        mine, theirs = env.step(actions), twin.step(actions)
        assert repr(mine) == repr(theirs)
    aec = te.env()
    aec.reset(seed=0)
    aec.step(aec.action_space(aec.agent_selection).sample())
    twin = copy.deepcopy(aec)
    assert twin.agent_selection == aec.agent_selection
    assert twin.unwrapped.state().tolist() == aec.unwrapped.state().tolist()


def test_a_copied_vec_env_plays_on_as_the_original():
    env = te.VecEnv(40, start="arena", threads=2, set={"time_limit": 4})
    env.reset(seed=5)
    for _ in range(300):
        env.step(env.action_space.sample())
    rng = np.random.default_rng(3)
    twin = pickle.loads(pickle.dumps(env))
    assert twin.threads == 2
    ends = 0
    for a in rng.uniform(-np.pi, np.pi, (500, 40, 1)):
        mine, theirs = env.step(a), twin.step(a)
        for x, y in zip(mine[:4], theirs[:4]):
            np.testing.assert_array_equal(x, y)
        assert repr(mine[4]) == repr(theirs[4])
        ends += int(np.sum(mine[2] | mine[3]))
    assert ends >= 40, "every game ended at least once (4 s is 400 steps)"


def test_a_state_of_another_game_is_refused():
    env = te.InvaderEnv()
    env.reset(seed=0)
    state = env._core.__reduce__()[2]
    other = te.InvaderEnv(scenario="four-guards-two-invaders")
    with pytest.raises(ValueError, match="not a state of this environment"):
        other._core.__setstate__(state)


@pytest.mark.parametrize("num_cpus", [0, 2])
def test_supersuit_s_concat_vec_envs_copies_the_parallel_env(num_cpus):
    import supersuit as ss

    env = te.parallel_env(start="arena", set={"time_limit": 5})
    # The guards observe 3 numbers and the invader 5: SuperSuit's vector envs want one space.
    env = ss.pad_observations_v0(env)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 3, num_cpus=num_cpus, base_class="gymnasium")
    try:
        obs, _ = vec.reset(seed=7)
        assert obs.shape == (9, 5)
        done, rng = 0, np.random.default_rng(0)
        for _ in range(600):
            obs, rew, term, trunc, infos = vec.step(rng.uniform(-np.pi, np.pi, (9, 1)))
            done += int(np.sum(term | trunc))
        assert obs.shape == (9, 5) and rew.shape == (9,)
        assert done >= 9, "every copy's games end (5 s of game time is 500 steps) and go on"
    finally:
        vec.close()
