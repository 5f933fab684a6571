"""What the environments share: scenarios, controllers, agents and spaces.

Nothing of the game is here: the core (`territory_env._core`, Rust) simulates, draws the starts
and plays the opponents and the optimal policy; this module only turns Python arguments into its
inputs.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from . import _core
from ._documents import read_document, scenario_json
from .policy import Policy

#: The words of a game's outcome, in the order of the codes `VecEnv` reports.
OUTCOMES: tuple[str, ...] = tuple(_core.OUTCOMES)

#: The starts a reset can draw: the scenario's test start, the training regions, the arena.
STARTS: tuple[str, ...] = tuple(_core.STARTS)


def scenarios() -> list[tuple[str, str]]:
    """The built-in scenarios: `(name, description)`."""
    return list(_core.builtin_scenarios())


def load_scenario(scenario: Any = "paper-two-guards", set: Mapping[str, Any] | Iterable[str] | None = None) -> dict:
    """A checked scenario document.

    `scenario` is a built-in name, a path to a scenario JSON file, the JSON text itself, or the
    document as a dict. `set` edits fields by path, as the CLI's `--set` does:
    `{"facl.frame": "territory", "time_limit": 60}` or `["facl.frame=territory"]`.
    """
    return json.loads(scenario_json(scenario, set))


def entropy_seed() -> int:
    """A seed from the operating system's entropy: where an environment's draws of starts begin
    until a reset is given a seed (Gymnasium's convention), so unseeded instances, in one
    process or many, play different games."""
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0])


def game_seeds(seed: int | None, n: int) -> list[int]:
    """The seeds of `n` games from one: game i's is the first word of the i-th child of
    `numpy.random.SeedSequence(seed)` (of the OS's entropy when `seed` is None). Children of
    two seeds are independent streams, so `VecEnv` runs seeded 0 and 1 share no game; game i of
    `VecEnv(n).reset(seed=s)` is `InvaderEnv().reset(seed=game_seeds(s, n)[i])`."""
    children = np.random.SeedSequence(seed).spawn(n)
    return [int(c.generate_state(1, np.uint64)[0]) for c in children]


def controller(c: Any) -> tuple[str, str | None]:
    """One slot's controller for the core: `"apollonius"`, `"straight"`, a policy file (a path
    or a dict; its entry for the slot plays, frozen), or a `Policy`. Any other string is a word
    the core checks."""
    if isinstance(c, Policy):
        return ("policy", c.file_json)
    if isinstance(c, str) and not os.path.isfile(c):
        if c.endswith(".json") or os.sep in c:
            raise FileNotFoundError(f"controller {c!r}: no such file (the words are {', '.join(_core.CONTROLLERS)})")
        return (c, None)
    return ("policy", read_document(c, "controller (a word or a policy file)"))


def agent_names(spec: dict) -> list[str]:
    """Agents are named by role and slot: `guard_0`, `guard_1`, `invader_2`."""
    return [f"{p['role']}_{i}" for i, p in enumerate(spec["players"])]


def check_start(start: str) -> str:
    if start not in STARTS:
        raise ValueError(f"start {start!r}: one of {', '.join(STARTS)}")
    return start


#: The forms of a learner's action: a heading in radians (the paper's), or a turn in [-1, 1].
ACTIONS = ("heading", "normalized")


def check_dtype(dtype: Any) -> np.dtype:
    """The observations' dtype: float64 (the core's numbers) or float32 (cast once a step)."""
    d = np.dtype(dtype)
    if d not in (np.float64, np.float32):
        raise ValueError(f"dtype {dtype!r}: float64 or float32")
    return d


def check_decisions(decision_steps: int, action: str) -> tuple[int, str]:
    if not isinstance(decision_steps, (int, np.integer)) or decision_steps < 1:
        raise ValueError(f"decision_steps {decision_steps!r}: a whole number of steps, at least 1")
    if action not in ACTIONS:
        raise ValueError(f"action {action!r}: one of {', '.join(ACTIONS)}")
    return int(decision_steps), action


def observation_box(core: Any, k: int, dtype: Any = np.float64) -> spaces.Box:
    low, high = core.bounds(k)
    return spaces.Box(low=low.astype(dtype), high=high.astype(dtype), dtype=dtype)


def heading_box(shape: tuple[int, ...]) -> spaces.Box:
    """Headings in radians. The game takes any real number (only the heading's angle counts);
    the space samples one turn."""
    return spaces.Box(low=-math.pi, high=math.pi, shape=shape, dtype=np.float64)


def action_box(action: str, shape: tuple[int, ...]) -> spaces.Box:
    """The space of an action form: headings (`heading_box`), or turns on [-1, 1] as float32
    (`"normalized"`: a asks for the heading theta + a pi; the core clamps to [-1, 1])."""
    if action == "normalized":
        return spaces.Box(low=-1.0, high=1.0, shape=shape, dtype=np.float32)
    return heading_box(shape)


def as_headings(action: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{what}: {n} heading(s) expected, got shape {np.shape(action)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what}: a heading must be a finite number, got {a.tolist()}")
    return np.ascontiguousarray(a)


def padded_box(core: Any, learners: int, one: bool = False, dtype: Any = np.float64) -> spaces.Box:
    """The observation space of `learners` rows, each zero-padded to the widest learner's
    (`core.width`); with `one`, the single learner's row alone."""
    low = np.zeros((learners, core.width))
    high = np.zeros((learners, core.width))
    for k in range(learners):
        lo, hi = core.bounds(k)
        low[k, : len(lo)] = lo
        high[k, : len(hi)] = hi
    if one:
        low, high = low[0], high[0]
    return spaces.Box(low=low.astype(dtype), high=high.astype(dtype), dtype=dtype)


class GameViews:
    """What every environment tells of its current game (`self._core` is a core `Env`)."""

    _core: Any

    def state(self) -> np.ndarray:
        """`x, y, heading, active` of every slot (a centralised critic's input)."""
        return self._core.state()

    @property
    def payoff(self) -> float:
        """The team payoff now: the invaders' mean distance to the territory's edge."""
        return self._core.payoff

    @property
    def start(self) -> list[tuple[float, float, float]]:
        """This game's start: `(x, y, heading)` per slot."""
        return self._core.start()
