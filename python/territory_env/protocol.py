"""The live server's WebSocket protocol (docs/protocol.md), for bots that play a session with a
policy from this package.

`decode_state` is docs/protocol.md's decoder of protocol 2's binary state frame, as printed
there; `Observer` turns a live state into the observations the environments give, so a policy
learned on `territory_env` plays on the server unchanged.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

from . import _core
from ._common import agent_names
from ._documents import scenario_json

#: Protocol 2's status byte: a session status's index here.
STATUSES: tuple[str, ...] = tuple(_core.STATUSES)


def decode_state(b):  # -> tick, time, [{"slot", "role" (0 guard, 1 invader), "active", "x", "y", "heading"}]
    kind, status, n, tick, time = struct.unpack_from("<BBHId", b)
    players = [dict(zip(("slot", "role", "active", "x", "y", "heading"), struct.unpack_from("<HBBfff", b, 16 + 16 * k)))
               for k in range(n)]
    return tick, time, players


class Observer:
    """The observations of every agent in a given state of `scenario` (a built-in name, a file,
    JSON text, or the `scenario` of a session's `welcome`), as `parallel_env` with the same
    settings would give them.

    `observe(players)` takes the players of a `state` message (JSON's dicts or
    `decode_state`'s) or `(x, y, heading)` tuples, in slot order.
    """

    def __init__(self, scenario: Any = "paper-two-guards", *, observation: str = "inputs", set: Any = None):
        text = scenario_json(scenario, set)
        spec = json.loads(text)
        self.agents = agent_names(spec)
        n = len(self.agents)
        self._core = _core.Env(text, [None] * n, list(range(n)), observation, "paper", "scenario", 0)
        self._lens = [self._core.observation_len(k) for k in range(n)]

    def observe(self, players) -> dict[str, np.ndarray]:
        poses = [
            (float(p["x"]), float(p["y"]), float(p["heading"])) if isinstance(p, dict) else tuple(map(float, p))
            for p in players
        ]
        obs = self._core.place(poses)
        return {a: obs[k, : self._lens[k]] for k, a in enumerate(self.agents)}
