"""Stable-Baselines3: its checker takes the Gymnasium envs, and its PPO trains on the games
stepped in Rust through `territory_env.sb3.VecEnv`, on exactly the environment's games."""

import numpy as np
import pytest

import territory_env as te

sb3 = pytest.importorskip("stable_baselines3")


def test_sb3_s_check_env_passes_the_gymnasium_envs():
    from stable_baselines3.common.env_checker import check_env

    for env in (te.InvaderEnv(), te.GuardsEnv()):
        check_env(env, warn=False)


def test_the_adapter_speaks_sb3_s_vector_api():
    from stable_baselines3.common.vec_env import VecEnv as SB3VecEnv

    from territory_env.sb3 import VecEnv

    env = VecEnv(8, start="arena", set={"time_limit": 2})
    assert isinstance(env, SB3VecEnv) and env.num_envs == 8
    env.seed(4)
    obs = env.reset()
    assert obs.shape == (8, 5)
    ended = 0
    for _ in range(201):
        obs, rew, dones, infos = env.step(np.zeros((8, 1)))
        assert rew.shape == dones.shape == (8,) and len(infos) == 8
        for i in np.flatnonzero(dones):
            ended += 1
            assert infos[i]["terminal_observation"].shape == (5,)
            assert infos[i]["outcome"] in te.OUTCOMES and infos[i]["steps"] <= 200
            assert infos[i]["TimeLimit.truncated"] == (infos[i]["outcome"] == "timeout")
    assert ended >= 8, "2 s is 200 steps: every game ended"
    with pytest.raises(ValueError, match="same_step"):
        VecEnv(2, autoreset_mode="next_step")


def test_ppo_s_rollouts_on_the_adapter_are_the_environment_s_games():
    import torch
    from stable_baselines3 import PPO

    from territory_env.sb3 import VecEnv

    torch.set_num_threads(1)
    n, steps, seed = 16, 64, 11
    env = VecEnv(n, start="arena")
    model = PPO("MlpPolicy", env, n_steps=steps, batch_size=256, n_epochs=1, seed=seed, device="cpu")
    model.learn(total_timesteps=n * steps)
    buf = model.rollout_buffer
    # Training flattened the buffer's tensors game by game (SB3's `swap_and_flatten`); its
    # rewards stay `(steps, games)`.
    assert buf.generator_ready

    def per_step(x):
        return x.reshape(n, steps, -1).swapaxes(0, 1)

    observations, actions = per_step(buf.observations), per_step(buf.actions)
    # The same games again, from the seed PPO gave, with the actions it took (clipped to the
    # action space, as SB3 clips them before stepping): the observations it stored are these
    # games' observations, and its rewards their rewards.
    again = te.VecEnv(n, start="arena", autoreset_mode="same_step")
    obs, _ = again.reset(seed=seed)
    low, high = env.action_space.low, env.action_space.high
    for t in range(steps):
        np.testing.assert_allclose(observations[t], obs, rtol=1e-6, atol=1e-6)
        obs, rew, term, trunc, _ = again.step(np.clip(actions[t], low, high))
        np.testing.assert_allclose(buf.rewards[t], rew, rtol=1e-5, atol=1e-6)
