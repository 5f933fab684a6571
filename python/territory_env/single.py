"""The game as Gymnasium environments for one learner: the invader against guards the core
plays (`InvaderEnv`), or every guard at once, as one agent, against invaders the core plays
(`GuardsEnv`). The opponents run in Rust: the Apollonius policy, the straight line, or a stored
FACL policy."""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np

from . import _core
from ._common import GameViews, as_headings, check_start, controller, entropy_seed, heading_box, padded_box
from ._documents import scenario_json


class _OneLearner(GameViews, gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scenario, learners_of, opponents, observation, rewards, start, set):
        self._scenario = scenario_json(scenario, set)
        self.scenario = json.loads(self._scenario)
        roles = [p["role"] for p in self.scenario["players"]]
        self.learners = learners_of(roles)
        if not self.learners:
            raise ValueError("the scenario has no such player to learn")
        controllers = [None if i in self.learners else controller(opponents[r]) for i, r in enumerate(roles)]
        # The episode is the learners': it ends once they have all stopped, even while other
        # invaders play on (the core's rule, which `VecEnv` follows too).
        self._core = _core.Env(
            self._scenario,
            controllers,
            self.learners,
            observation,
            rewards,
            check_start(start),
            entropy_seed(),
            ends="learners",
        )
        self.render_mode = None

    def _reset(self, seed, options):
        super().reset(seed=seed)
        start = (options or {}).get("start")
        if start is not None:
            self._core.set_start(check_start(start))
        # Gymnasium seeds once and then goes on; so do the core's draws of the starts, which
        # begin from the OS's entropy until a seed is given.
        return self._core.reset(seed)

    def _ending_info(self) -> dict:
        ending = self._core.ending()
        if ending is None:
            return {}
        outcome, payoff, steps = ending
        return {"outcome": outcome, "payoff": payoff, "steps": steps}



class InvaderEnv(_OneLearner):
    """The first invader of `scenario` learns; the guards are `guards` (`"apollonius"`,
    `"straight"`, or a path to a policy file), any other invader `invaders`.

    Observation: the invader's inputs (`Box` of 1 + 2K numbers; the paper's five by default) or
    the whole state; action: its heading, shape `(1,)`; reward: the paper's (eq. 23) or minus
    its payoff at its end. The episode ends when the invader is captured or arrives
    (terminated), even if other invaders play on, or at the time limit (truncated); the final
    `info` has the outcome (the invader's, or the game's once it is over), the team payoff
    then, and the steps.
    """

    def __init__(
        self,
        guards: Any = "apollonius",
        scenario: Any = "paper-two-guards",
        *,
        invaders: Any = "apollonius",
        observation: str = "inputs",
        rewards: str = "paper",
        start: str = "regions",
        set: Any = None,
    ):
        super().__init__(
            scenario,
            lambda roles: [roles.index("invader")] if "invader" in roles else [],
            {"guard": guards, "invader": invaders},
            observation,
            rewards,
            start,
            set,
        )
        self.observation_space = padded_box(self._core, 1, one=True)
        self.action_space = heading_box((1,))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._reset(seed, options)[0], {}

    def step(self, action):
        obs, rewards, terminated, truncated = self._core.step(as_headings(action, 1, "action"))
        info = self._ending_info() if terminated or truncated else {}
        return obs[0], float(rewards[0]), terminated, truncated, info

    def optimal_actions(self) -> np.ndarray:
        """The Apollonius action of the invader now, shape `(1,)`."""
        return self._core.optimal_actions()


class GuardsEnv(_OneLearner):
    """Every guard of `scenario` learns, as one agent; the invaders are `invader` (`"apollonius"`,
    `"straight"`, or a path to a policy file).

    Observation: a `Box` of shape `(G, D)`, one row of inputs a guard; action: one heading a
    guard, shape `(G,)`; reward: the sum of the guards' rewards (each guard's in
    `info["rewards"]`).
    """

    def __init__(
        self,
        invader: Any = "apollonius",
        scenario: Any = "paper-two-guards",
        *,
        observation: str = "inputs",
        rewards: str = "paper",
        start: str = "regions",
        set: Any = None,
    ):
        super().__init__(
            scenario,
            lambda roles: [i for i, r in enumerate(roles) if r == "guard"],
            {"invader": invader},
            observation,
            rewards,
            start,
            set,
        )
        self.observation_space = padded_box(self._core, len(self.learners))
        self.action_space = heading_box((len(self.learners),))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._reset(seed, options), {}

    def step(self, action):
        obs, rewards, terminated, truncated = self._core.step(as_headings(action, len(self.learners), "action"))
        info = {"rewards": rewards}
        if terminated or truncated:
            info.update(self._ending_info())
        return obs, float(rewards.sum()), terminated, truncated, info

    def optimal_actions(self) -> np.ndarray:
        """The Apollonius action of every guard now, shape `(G,)`."""
        return self._core.optimal_actions()
