"""`VecEnv` as Stable-Baselines3's vector environment, so SB3's algorithms train on the games
stepped in Rust rather than on `DummyVecEnv`'s Python loop.

`territory_env.sb3.VecEnv(n, ...)` takes `territory_env.VecEnv`'s arguments. SB3's vector API
is Gymnasium's same-step autoreset with a list of infos: `step_wait()` answers observations,
rewards, `dones` (terminated or truncated) and one info dict a game; a game that ended has its
last observation in `info["terminal_observation"]`, `info["TimeLimit.truncated"]` when the time
limit ended it, and its `payoff`, `outcome` (a word of `OUTCOMES`) and `steps`.

Importing this module imports stable-baselines3 (`pip install stable-baselines3`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv as _SB3VecEnv

from ._common import OUTCOMES
from .vector import VecEnv as _VecEnv


class VecEnv(_SB3VecEnv):
    """`n` games of `territory_env.VecEnv(n, scenario, **settings)` (same-step autoreset, as
    SB3 wants), as SB3's `VecEnv`. `self.env` is that environment."""

    def __init__(self, n: int, scenario: Any = "paper-two-guards", **settings: Any):
        if settings.get("autoreset_mode", "same_step") != "same_step":
            raise ValueError("SB3's vector environments reset a game at the step that ends it: autoreset_mode='same_step'")
        settings["autoreset_mode"] = "same_step"
        self.env = _VecEnv(n, scenario, **settings)
        super().__init__(n, self.env.single_observation_space, self.env.single_action_space)
        self.render_mode = self.env.render_mode
        self._actions: np.ndarray | None = None

    def reset(self):
        # SB3's `seed(s)` asks game i for seed s + i; the games are seeded from the first, as
        # `territory_env.VecEnv.reset(seed=s)` seeds them (`game_seeds`).
        obs, _ = self.env.reset(seed=self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if info:
            final = info["final_info"]
            for i in np.flatnonzero(info["_final_obs"]):
                infos[i] = {
                    "terminal_observation": info["final_obs"][i],
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "payoff": float(final["payoff"][i]),
                    "outcome": OUTCOMES[final["outcome"][i]],
                    "steps": int(final["steps"][i]),
                }
        return obs, rewards.astype(np.float32), dones, infos

    def render(self, mode: str | None = None):
        return self.env.render()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.env.render()
        return [None] * self.num_envs if frames is None else list(frames)

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.env, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        answer = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [answer] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))
