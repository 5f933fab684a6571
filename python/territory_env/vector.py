"""Many games stepped in Rust in one call: a Gymnasium `VectorEnv`.

`VecEnv(n, ...)` holds n games of one scenario. Each `step` takes the actions of every game as
one numpy array, steps all of them in Rust with the GIL released (on `threads` threads), resets
each game that ended, and answers numpy arrays: no Python object per game or per agent per
step. Autoreset is Gymnasium's default, `NEXT_STEP` (the step that ends a game answers its
last observation, the next one resets it and ignores its action), or `SAME_STEP` with
`autoreset_mode="same_step"` (the step that ends a game answers its next game's first
observation, its last in `infos["final_obs"]`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as _GymVectorEnv
from gymnasium.vector.utils import batch_space

from . import _core
from ._common import (
    OUTCOMES,
    action_box,
    check_decisions,
    check_dtype,
    check_start,
    controller,
    game_seeds,
    padded_box,
)
from ._documents import overrides, scenario_json
from .render import GameTrails

#: The autoreset modes' words, as `autoreset_mode=` takes them, and Gymnasium's.
AUTORESET = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}


def _autoreset_word(mode: str | AutoresetMode) -> str:
    for word, m in AUTORESET.items():
        if mode == word or mode == m:
            return word
    raise ValueError(f"autoreset_mode {mode!r}: next_step or same_step (gymnasium's AutoresetMode)")


def _learner_slots(learners: str | Sequence[int], roles: list[str]) -> list[int]:
    if isinstance(learners, str):
        if learners == "invader":
            return [roles.index("invader")]
        if learners == "invaders":
            return [i for i, r in enumerate(roles) if r == "invader"]
        if learners == "guards":
            return [i for i, r in enumerate(roles) if r == "guard"]
        if learners == "all":
            return list(range(len(roles)))
        raise ValueError(f"learners {learners!r}: invader, invaders, guards, all, or a list of slots")
    return [int(s) for s in learners]


class VecEnv(_GymVectorEnv):
    """`n` games of `scenario`; the caller steers the `learners` (`"invader"`: the first
    invader, the default, which makes this the vector form of `InvaderEnv`; `"invaders"`;
    `"guards"`: the vector form of `GuardsEnv`; `"all"`; or a list of slots) and the core the
    others (`guards`, `invaders`: `"apollonius"`, `"straight"`, or a policy file). A game's
    episode ends, and the game resets, once its learners have all stopped (as `InvaderEnv`'s
    when its invader is caught while another invader plays on) or when it is over.

    With one learner a game's observation is that learner's `(D,)` inputs and its action shape
    `(1,)`, as in `InvaderEnv`; with L learners `(L, W)` rows (zero-padded to the widest) and
    `(L,)` headings, rewards `(n, L)`. Game i's starts are drawn from the i-th of
    `game_seeds(seed, n)` (`numpy.random.SeedSequence(seed).spawn(n)`; the OS's entropy until a
    seed is given), so runs of different seeds share no game.

    `autoreset_mode`: `"next_step"` (Gymnasium's default, which its vector wrappers take) or
    `"same_step"` (SB3's; `territory_env.sb3.VecEnv`). At the step that ends a game, `infos`
    has its `"payoff"`, `"outcome"` (a code of `OUTCOMES`) and `"steps"`, each masked by its
    `"_"` key; under `same_step` these are in `infos["final_info"]`, beside `"final_obs"`.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        n: int,
        scenario: Any = "paper-two-guards",
        *,
        learners: str | Sequence[int] = "invader",
        guards: Any = "apollonius",
        invaders: Any = "apollonius",
        observation: str = "inputs",
        rewards: str = "paper",
        start: str = "regions",
        set: Any = None,
        threads: int = 1,
        seed: int | None = None,
        autoreset_mode: str | AutoresetMode = "next_step",
        decision_steps: int = 1,
        action: str = "heading",
        dtype: Any = "float64",
        render_mode: str | None = None,
    ):
        self._scenario = scenario_json(scenario, set)
        self.scenario = json.loads(self._scenario)
        roles = [p["role"] for p in self.scenario["players"]]
        self.learners = _learner_slots(learners, roles)
        opponents = {"guard": guards, "invader": invaders}
        controllers = [None if i in self.learners else controller(opponents[r]) for i, r in enumerate(roles)]
        if n < 1:
            raise ValueError("n: at least one game")
        decision_steps, self.action = check_decisions(decision_steps, action)
        self.dtype = check_dtype(dtype)
        word = _autoreset_word(autoreset_mode)
        self._core = _core.VecCore(
            self._scenario,
            controllers,
            self.learners,
            game_seeds(seed, n),
            observation,
            rewards,
            check_start(start),
            threads,
            ends="learners",
            autoreset=word,
            decision_steps=decision_steps,
            action=self.action,
        )
        self.metadata = {**type(self).metadata, "autoreset_mode": AUTORESET[word],
                         "render_fps": 1 / (self.scenario["dt"] * decision_steps)}
        self.num_envs = n
        self.threads = threads
        l = len(self.learners)
        self._one = l == 1
        self.single_observation_space = padded_box(self._core, l, one=self._one, dtype=self.dtype)
        self.single_action_space = action_box(self.action, (l,))
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._init_render(render_mode)

    def _init_render(self, render_mode: str | None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: None or 'rgb_array'")
        self.render_mode = render_mode
        self._trails = GameTrails(self.scenario, self.num_envs) if render_mode else None
        self._ready = False
        self._ended = np.zeros(self.num_envs, dtype=bool)

    def _states(self) -> np.ndarray:
        return np.stack([self._core.state(i) for i in range(self.num_envs)])

    def render(self):
        """Every game's frame now (`render_mode="rgb_array"`), a tuple of `(height, width, 3)`
        uint8 arrays, one a game; None without a render mode."""
        return None if self._trails is None else self._trails.frames(self._states())

    def _shape(self, obs: np.ndarray) -> np.ndarray:
        return obs[:, 0, :] if self._one else obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Resets every game; with `seed`, game i at the first draw of `game_seeds(seed, n)[i]`."""
        if options:
            raise ValueError("VecEnv takes its start at construction (start=...)")
        if seed is not None:
            self._np_random, self._np_random_seed = np.random.default_rng(seed), seed
            self.action_space.seed(seed)
        seeds = None if seed is None else game_seeds(seed, self.num_envs)
        obs = self._core.reset(seeds)
        self._ready = True
        self._ended[:] = False
        if self._trails is not None:
            self._trails.note(self._states())
        return self._shape(obs).astype(self.dtype, copy=False), {}

    def step(self, actions):
        if not self._ready:
            raise RuntimeError("step() before reset(): call reset() to start the games")
        a = np.asarray(actions, dtype=np.float64)
        n, l = self.num_envs, len(self.learners)
        if a.shape == (n,) and l == 1:
            a = a.reshape(n, 1)
        if a.shape != (n, l):
            raise ValueError(f"actions of shape {a.shape}, expected ({n}, {l}): one heading per learner per game")
        a = np.ascontiguousarray(a)
        obs, rewards, terminated, truncated, final, payoffs, codes, steps = self._core.step(a)
        infos: dict[str, Any] = {}
        ended = codes >= 0
        same_step = self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        if self._trails is not None:
            self._trails.note(self._states(), ended if same_step else self._ended)
        self._ended = ended
        if ended.any():
            info = {"payoff": payoffs, "outcome": codes, "steps": steps}
            info.update({f"_{k}": ended for k in list(info)})
            if same_step:
                infos = {"final_obs": self._shape(final).astype(self.dtype, copy=False), "_final_obs": ended, "final_info": info, "_final_info": ended}
            else:
                infos = info
        obs = self._shape(obs).astype(self.dtype, copy=False)
        return obs, rewards[:, 0] if self._one else rewards, terminated, truncated, infos

    def optimal_actions(self) -> np.ndarray:
        """The Apollonius action of every learner of every game, shaped as `action_space`."""
        return self._core.optimal_actions()

    def state(self, i: int) -> np.ndarray:
        """Game i's `x, y, heading, active` of every slot."""
        return self._core.state(i)

    @staticmethod
    def outcome(code: int) -> str:
        """The word of an outcome code of `final_info["outcome"]`."""
        return OUTCOMES[code]

    def close_extras(self, **kwargs):
        pass


def _capped(scenario: Any, settings: dict, max_episode_steps: int | None) -> dict:
    """`settings` with the time limit lowered to `max_episode_steps` steps when that is fewer
    than the scenario's (`gymnasium.make_vec` passes the spec's)."""
    if max_episode_steps is None:
        return settings
    spec = json.loads(scenario_json(scenario, settings.get("set")))
    # An episode step is a decision: `decision_steps` steps of the physics.
    steps = max_episode_steps * settings.get("decision_steps", 1)
    if steps < round(spec["time_limit"] / spec["dt"]):
        settings = {**settings, "set": [*overrides(settings.get("set")), f"time_limit={steps * spec['dt']!r}"]}
    return settings


def invader_vector(num_envs: int = 1, guards: Any = "apollonius", scenario: Any = "paper-two-guards", *,
                   max_episode_steps: int | None = None, **settings: Any) -> VecEnv:
    """The vector entry point of `territory_env/Invader-v0`: `InvaderEnv`'s arguments, `num_envs`
    games of a `VecEnv` (`gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`)."""
    return VecEnv(num_envs, scenario, learners="invader", guards=guards, **_capped(scenario, settings, max_episode_steps))


def guards_vector(num_envs: int = 1, invader: Any = "apollonius", scenario: Any = "paper-two-guards", *,
                  max_episode_steps: int | None = None, **settings: Any) -> VecEnv:
    """The vector entry point of `territory_env/Guards-v0`: `GuardsEnv`'s arguments as a
    `VecEnv` of `num_envs` games."""
    return VecEnv(num_envs, scenario, learners="guards", invaders=invader, **_capped(scenario, settings, max_episode_steps))
