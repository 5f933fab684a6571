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
from ._common import (
    GameViews,
    action_box,
    as_headings,
    check_decisions,
    check_dtype,
    check_start,
    controller,
    entropy_seed,
    padded_box,
)
from ._documents import scenario_json
from .render import Frames


class _OneLearner(GameViews, Frames, gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, scenario, learners_of, opponents, settings: dict):
        self._scenario = scenario_json(scenario, settings["set"])
        self.scenario = json.loads(self._scenario)
        roles = [p["role"] for p in self.scenario["players"]]
        self.learners = learners_of(roles)
        if not self.learners:
            raise ValueError("the scenario has no such player to learn")
        controllers = [None if i in self.learners else controller(opponents[r]) for i, r in enumerate(roles)]
        decision_steps, self.action = check_decisions(settings["decision_steps"], settings["action"])
        self.dtype = check_dtype(settings["dtype"])
        # The episode is the learners': it ends once they have all stopped, even while other
        # invaders play on (the core's rule, which `VecEnv` follows too).
        self._core = _core.Env(
            self._scenario,
            controllers,
            self.learners,
            settings["observation"],
            settings["rewards"],
            check_start(settings["start"]),
            entropy_seed(),
            ends="learners",
            decision_steps=decision_steps,
            action=self.action,
        )
        self.metadata = {**self.metadata, "render_fps": 1 / (self.scenario["dt"] * decision_steps)}
        self._init_render(settings["render_mode"], self.scenario)
        self._ready = False

    def _reset(self, seed, options):
        super().reset(seed=seed)
        start = (options or {}).get("start")
        if start is not None:
            self._core.set_start(check_start(start))
        # Gymnasium seeds once and then goes on; so do the core's draws of the starts, which
        # begin from the OS's entropy until a seed is given.
        obs = self._core.reset(seed)
        self._ready = True
        self._noted(restart=True)
        return obs.astype(self.dtype, copy=False)

    def _step(self, action, n):
        if not self._ready:
            raise RuntimeError("step() before reset(): call reset() to start a game")
        obs, rewards, terminated, truncated = self._core.step(as_headings(action, n, "action"))
        self._noted()
        return obs.astype(self.dtype, copy=False), rewards, terminated, truncated

    def _ending_info(self) -> dict:
        ending = self._core.ending()
        if ending is None:
            return {}
        outcome, payoff, steps = ending
        return {"outcome": outcome, "payoff": payoff, "steps": steps}


#: What every environment takes besides its scenario and players (docs/python.md).
_SETTINGS = dict(observation="inputs", rewards="paper", start="regions", set=None, decision_steps=1,
                 action="heading", dtype="float64", render_mode=None)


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
        **settings: Any,
    ):
        super().__init__(
            scenario,
            lambda roles: [roles.index("invader")] if "invader" in roles else [],
            {"guard": guards, "invader": invaders},
            _settings(settings),
        )
        self.observation_space = padded_box(self._core, 1, one=True, dtype=self.dtype)
        self.action_space = action_box(self.action, (1,))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._reset(seed, options)[0], {}

    def step(self, action):
        obs, rewards, terminated, truncated = self._step(action, 1)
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

    def __init__(self, invader: Any = "apollonius", scenario: Any = "paper-two-guards", **settings: Any):
        super().__init__(
            scenario,
            lambda roles: [i for i, r in enumerate(roles) if r == "guard"],
            {"invader": invader},
            _settings(settings),
        )
        self.observation_space = padded_box(self._core, len(self.learners), dtype=self.dtype)
        self.action_space = action_box(self.action, (len(self.learners),))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._reset(seed, options), {}

    def step(self, action):
        obs, rewards, terminated, truncated = self._step(action, len(self.learners))
        info = {"rewards": rewards}
        if terminated or truncated:
            info.update(self._ending_info())
        return obs, float(rewards.sum()), terminated, truncated, info

    def optimal_actions(self) -> np.ndarray:
        """The Apollonius action of every guard now, shape `(G,)`."""
        return self._core.optimal_actions()


def _settings(given: dict) -> dict:
    """`given` over the defaults of `_SETTINGS`, refusing a setting there is not."""
    unknown = sorted(set(given) - set(_SETTINGS))
    if unknown:
        raise TypeError(f"no setting {', '.join(unknown)}: the settings are {', '.join(_SETTINGS)}")
    return {**_SETTINGS, **given}
