"""A stored FACL policy, played from Python: the greedy heading of its fuzzy controller (eq. 12),
computed by the core, for observations the environments give."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core
from ._documents import read_document, scenario_json


class Policy:
    """The entry of a policy file (`territory train --out`, `GET /api/policies/{id}`) that plays
    `slot` of `scenario`: the k-th player of a role plays the file's k-th policy of that role.

    `settings` are the scenario settings under which an environment observes what the policy
    takes as inputs (`InvaderEnv(..., set=policy.settings)`).
    """

    def __init__(self, path_or_json: Any, slot: int, scenario: Any = "paper-two-guards", set: Any = None):
        text = read_document(path_or_json, "policy")
        self.file_json = text
        self.slot = slot
        self._core = _core.Policy(text, scenario_json(scenario, set), slot)
        self.settings: list[str] = list(self._core.settings())
        self.role: str = self._core.role

    def __call__(self, observation: Any) -> float:
        """The greedy heading for one observation, in the policy's frame."""
        obs = np.ascontiguousarray(np.asarray(observation, dtype=np.float64).reshape(-1))
        return self._core.heading(obs)
