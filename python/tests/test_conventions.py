"""What makes the environments learnable as shipped and fit the tools' conventions: a decision
interval, a turn action without a wrap, float32 observations, rgb_array rendering, the
registered specs, and clear refusals."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import territory_env as te


def test_a_decision_of_k_steps_is_k_steps_of_the_physics_with_their_rewards_summed():
    k = 10
    held, each = te.InvaderEnv(decision_steps=k, start="arena"), te.InvaderEnv(start="arena")
    held.reset(seed=2)
    each.reset(seed=2)
    done, decisions = False, 0
    while not done:
        a = np.array([0.1 * (decisions % 40)])
        _, r, term, trunc, info = held.step(a)
        total, done_each = 0.0, False
        for _ in range(k):
            if done_each:
                break
            _, r1, t1, tr1, info1 = each.step(a)
            total, done_each = total + r1, t1 or tr1
        np.testing.assert_array_equal(held.state(), each.state())
        assert r == pytest.approx(total, abs=1e-12)
        done, decisions = term or trunc, decisions + 1
    assert info == info1 and decisions == -(-info["steps"] // k), "steps count the physics' steps"
    vec = te.VecEnv(4, decision_steps=k, start="scenario")
    vec.reset(seed=0)
    while True:
        *_, info = vec.step(vec.optimal_actions())
        if info:
            # Optimal play decided every 0.1 s rather than every 10 ms: a heading held for ten
            # steps drifts a little from the optimal point (here by 0.0009).
            np.testing.assert_allclose(info["payoff"], 5.173443932931987, atol=0.01)
            assert not np.allclose(info["payoff"], 5.173443932931987, atol=1e-6), "the actions were held"
            break


def test_the_normalized_action_is_a_turn_in_minus_one_to_one_and_optimal_play_stays_optimal():
    env = te.InvaderEnv(action="normalized", start="scenario")
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    env.reset(seed=0)
    done = False
    while not done:
        a = env.optimal_actions()
        assert -1 <= a[0] <= 1
        _, _, term, trunc, info = env.step(a.astype(np.float32))
        done = term or trunc
    assert info["payoff"] == pytest.approx(5.1734439, abs=1e-4)
    # Actions near +1 and -1 both ask for an about-turn, from either side: a policy's mean of
    # 0.99 and its sample of -0.99 no longer point the invader in opposite directions while a
    # heading of pi and one of -pi are the same. A turn of 0 goes straight on.
    straight = te.InvaderEnv(action="normalized")
    straight.reset(seed=1)
    h0 = straight.state()[10]
    straight.step(np.zeros(1, dtype=np.float32))
    assert straight.state()[10] == pytest.approx(h0, abs=1e-12)


@pytest.mark.parametrize("make", [
    lambda: gym.make("territory_env/Invader-v0", dtype="float32", action="normalized").unwrapped,
    lambda: gym.make("territory_env/Guards-v0", dtype="float32", action="normalized", decision_steps=5).unwrapped,
], ids=["invader", "guards"])
def test_float32_observations_and_normalized_actions_pass_check_env_without_warnings(make):
    env = make()
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.dtype == np.float32
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def _territory_pixel(env_scenario, frame):
    canvas = te.render.Canvas(env_scenario)
    t = env_scenario["territory"]
    r, c = canvas.pixel(t["center"][0] + 0.7 * t["radius"], t["center"][1])
    return frame[r, c]


def test_every_environment_renders_rgb_arrays_of_the_arena_the_territory_and_the_players():
    single = te.InvaderEnv(render_mode="rgb_array", start="scenario")
    guards = gym.make("territory_env/Guards-v0", render_mode="rgb_array")
    parallel = te.parallel_env(render_mode="rgb_array")
    vec = te.VecEnv(3, render_mode="rgb_array", autoreset_mode="same_step")
    for env in (single, guards, parallel):
        env.reset(seed=0)
        for _ in range(30):
            if isinstance(env, te.TerritoryParallelEnv):
                env.step({a: env.action_space(a).sample() for a in env.agents})
            else:
                env.step(env.action_space.sample())
        frame = env.render()
        assert frame.shape == (300, 300, 3) and frame.dtype == np.uint8
        assert tuple(_territory_pixel(env.unwrapped.scenario, frame)) == te.render.TERRITORY
    vec.reset(seed=0)
    vec.step(vec.action_space.sample())
    frames = vec.render()
    assert len(frames) == 3 and all(f.shape == (300, 300, 3) for f in frames)
    assert tuple(_territory_pixel(vec.scenario, frames[0])) == te.render.TERRITORY
    # The invader is drawn where it is: its disc's centre is the invader's colour.
    x, y = single.state()[8:10]
    r, c = te.render.Canvas(single.scenario).pixel(x, y)
    assert tuple(single.render()[r, c]) == te.render.INVADER
    # Without a render mode, render() is None everywhere, as Gymnasium's environments answer.
    assert te.InvaderEnv().render() is None and te.parallel_env().render() is None
    assert te.VecEnv(2).render() is None
    with pytest.raises(ValueError, match="render_mode 'human'"):
        te.InvaderEnv(render_mode="human")


def test_record_video_s_frames_come_fast_enough():
    import time

    env = te.InvaderEnv(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(2000):
        env.step(env.action_space.sample())
    t = time.perf_counter()
    for _ in range(20):
        env.render()
    per_frame = (time.perf_counter() - t) / 20
    # A 2,000-step trail: a video at 30 frames a second needs a frame in well under 33 ms.
    assert per_frame < 0.033, f"{per_frame * 1e3:.1f} ms a frame"


def test_the_registered_specs_and_the_refusals():
    spec = gym.spec("territory_env/Invader-v0")
    assert spec.max_episode_steps == 6000 and spec.vector_entry_point
    env = gym.make("territory_env/Invader-v0", render_mode="rgb_array", action="normalized")
    assert env.render_mode == "rgb_array" and env.action_space.shape == (1,)
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        te.InvaderEnv().step([0.0])
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        te.parallel_env().step({})
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        te.VecEnv(2).step(np.zeros((2, 1)))
    with pytest.raises(FileNotFoundError, match="no such file"):
        te.InvaderEnv(guards="policies/invader.json")
    with pytest.raises(ValueError, match="decision_steps 0"):
        te.InvaderEnv(decision_steps=0)
    with pytest.raises(ValueError, match="action 'cos'"):
        te.VecEnv(2, action="cos")
    with pytest.raises(TypeError, match="no setting colour"):
        te.InvaderEnv(colour="red")


def test_max_cycles_is_the_time_limit_in_steps():
    env = te.parallel_env(max_cycles=25, start="arena")
    env.reset(seed=3)
    for t in range(25):
        _, _, term, trunc, _ = env.step({a: np.zeros(1) for a in env.agents})
    assert all(trunc.values()) and not env.agents
