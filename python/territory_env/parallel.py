"""The game as a PettingZoo `ParallelEnv`: every player is an agent, all act at once.

Agents are named by role and slot (`guard_0`, `guard_1`, `invader_2` in the paper's scenario).
An invader leaves `agents` when it is captured or arrives; everyone leaves when the game is over
(no invader left: terminated; the time limit: truncated).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from . import _core
from ._common import (
    GameViews,
    action_box,
    agent_names,
    as_headings,
    check_decisions,
    check_dtype,
    check_start,
    entropy_seed,
    observation_box,
)
from ._documents import overrides, scenario_json
from .render import Frames


class TerritoryParallelEnv(GameViews, Frames, ParallelEnv):
    """Every slot of `scenario` is a learning agent.

    - `observation`: `"inputs"` (each agent's controller inputs: the paper's eqs. 4-6 unless the
      scenario's `facl` settings say otherwise, e.g. `set={"facl.frame": "territory"}`) or
      `"state"` (`x, y, heading, active` of every slot).
    - `rewards`: `"paper"` (eqs. 23, 26-27, every step) or `"payoff"` (at the end only: minus
      its payoff to an invader, the team payoff to each guard).
    - `start`: where `reset` starts a game unless its `options` say: `"regions"` (each player in
      its training region, as training does), `"scenario"` (the test start) or `"arena"` (across
      the arena, as `territory eval --starts-from arena`).
    - `set`: scenario fields by path, as the CLI's `--set`; `max_cycles` the time limit in
      steps (MPE's setting).
    - `decision_steps`, `action`, `dtype`, `render_mode`: as every environment's
      (docs/python.md).

    Actions are one heading each, radians in the agent's frame, as arrays of shape `(1,)`
    (with `action="normalized"`, a turn in [-1, 1]).
    """

    metadata = {"name": "territory_v0", "render_modes": ["rgb_array"], "render_fps": 100, "is_parallelizable": True}

    def __init__(
        self,
        scenario: Any = "paper-two-guards",
        *,
        observation: str = "inputs",
        rewards: str = "paper",
        start: str = "regions",
        set: Any = None,
        decision_steps: int = 1,
        action: str = "heading",
        dtype: Any = "float64",
        render_mode: str | None = None,
        max_cycles: int | None = None,
    ):
        self._scenario = scenario_json(scenario, _with_cycles(scenario, set, max_cycles, decision_steps))
        self.scenario = json.loads(self._scenario)
        self.possible_agents = agent_names(self.scenario)
        n = len(self.possible_agents)
        self._index = {a: k for k, a in enumerate(self.possible_agents)}
        decision_steps, self.action = check_decisions(decision_steps, action)
        self.dtype = check_dtype(dtype)
        # Until a reset is given a seed, the starts are drawn from the OS's entropy.
        self._core = _core.Env(
            self._scenario,
            [None] * n,
            list(range(n)),
            observation,
            rewards,
            check_start(start),
            entropy_seed(),
            decision_steps=decision_steps,
            action=self.action,
        )
        self.metadata = {**self.metadata, "render_fps": 1 / (self.scenario["dt"] * decision_steps)}
        self._lens = [self._core.observation_len(k) for k in range(n)]
        self._observation_spaces = {a: observation_box(self._core, k, self.dtype) for a, k in self._index.items()}
        self._action_spaces = {a: action_box(self.action, (1,)) for a in self.possible_agents}
        arena = self.scenario["arena"]
        low = np.tile([arena["x_min"], arena["y_min"], -np.pi, 0.0], n)
        high = np.tile([arena["x_max"], arena["y_max"], np.pi, 1.0], n)
        self.state_space = spaces.Box(low=low, high=high, dtype=np.float64)
        self._init_render(render_mode, self.scenario)
        self._ready = False
        self.agents: list[str] = []
        self._slot_cache: dict[tuple[str, ...], list[int]] = {}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """A new game. `options={"start": "regions" | "scenario" | "arena"}` changes where this
        and later games start; `seed` restarts the draws of the starts."""
        start = (options or {}).get("start")
        if start is not None:
            self._core.set_start(check_start(start))
        obs = self._core.reset(seed)
        live = self._core.live()
        self.agents = [a for a, k in self._index.items() if live[k]]
        self._ready = True
        self._noted(restart=True)
        return self._observations(obs, self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """One step: a heading for each agent in `agents` (radians, an array of shape `(1,)`)."""
        if not self._ready:
            raise RuntimeError("step() before reset(): call reset() to start a game")
        index = self._index
        acting = self.agents
        try:
            given = np.asarray([actions[a] for a in acting], dtype=np.float64)
        except KeyError:
            missing = [a for a in acting if a not in actions]
            raise KeyError(f"no action for {', '.join(missing)}: every agent in `agents` acts") from None
        except ValueError:
            given = None
        if given is None or given.size != len(acting) or len(actions) != len(acting):
            self._refuse(actions)
        headings = np.zeros(len(self.possible_agents))
        headings[self._slots(acting)] = given.reshape(-1)
        try:
            obs, rewards, terminated, truncated = self._core.step(headings)
        except ValueError:
            # The core refuses a heading that is not a finite number, before anything moves.
            self._refuse(actions)
            raise
        self._noted()
        live = self._core.live()
        ending = self._core.ending()
        info = {} if ending is None else dict(zip(("outcome", "payoff", "steps"), ending))
        terminations, truncations, infos = {}, {}, {}
        for a in acting:
            terminations[a] = not truncated and not live[index[a]]
            truncations[a] = truncated
            infos[a] = dict(info)
        self.agents = [a for a in acting if live[index[a]]]
        return (
            self._observations(obs, acting),
            {a: float(rewards[index[a]]) for a in acting},
            terminations,
            truncations,
            infos,
        )

    def _slots(self, agents: list[str]) -> list[int]:
        key = tuple(agents)
        if key not in self._slot_cache:
            self._slot_cache[key] = [self._index[a] for a in agents]
        return self._slot_cache[key]

    def _refuse(self, actions: dict[str, Any]):
        """The reason a step's actions are refused, naming the agent."""
        for a, action in actions.items():
            if a not in self._index:
                raise KeyError(f"no agent {a!r}; agents are {self.possible_agents}")
            as_headings(action, 1, a)
        extra = [a for a in actions if a not in self.agents]
        if extra:
            raise KeyError(f"{', '.join(extra)} acted but left the game")

    def _observations(self, obs: np.ndarray, agents: list[str]) -> dict[str, np.ndarray]:
        out = {}
        for a in agents:
            k = self._index[a]
            out[a] = obs[k, : self._lens[k]].astype(self.dtype, copy=False)
        return out

    def optimal_actions(self) -> dict[str, np.ndarray]:
        """The Apollonius action of every live agent, in its frame: what optimal play does now."""
        h = self._core.optimal_actions()
        return {a: h[self._index[a] : self._index[a] + 1] for a in self.agents}

    def close(self):
        pass


def _with_cycles(scenario: Any, set: Any, max_cycles: int | None, decision_steps: int) -> Any:
    """`set` with the time limit at `max_cycles` steps (MPE's setting; each of `decision_steps`
    steps of the physics), when given."""
    if max_cycles is None:
        return set
    if not isinstance(max_cycles, (int, np.integer)) or max_cycles < 1:
        raise ValueError(f"max_cycles {max_cycles!r}: a whole number of steps, at least 1")
    dt = json.loads(scenario_json(scenario, set))["dt"]
    return [*overrides(set), f"time_limit={max_cycles * decision_steps * dt!r}"]


def parallel_env(scenario: Any = "paper-two-guards", **settings: Any) -> TerritoryParallelEnv:
    """`TerritoryParallelEnv(scenario, **settings)`, PettingZoo's constructor name."""
    return TerritoryParallelEnv(scenario, **settings)


def env(scenario: Any = "paper-two-guards", **settings: Any):
    """The same game as a PettingZoo AEC environment (agents act in turn, a step each)."""
    return parallel_to_aec(parallel_env(scenario, **settings))
