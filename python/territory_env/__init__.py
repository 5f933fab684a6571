"""The guarding-a-territory game (Territory's Rust core) as Python multi-agent environments.

- `parallel_env(scenario, **settings)`: PettingZoo `ParallelEnv`, every player an agent.
- `InvaderEnv(guards=...)`, `GuardsEnv(invader=...)`: Gymnasium envs for one learner against
  controllers of the core (the Apollonius policy, the straight line, a stored FACL policy).
- `VecEnv(n, ...)`: n games stepped in Rust per call, numpy in and out (Gymnasium's vector API).
- `optimal_actions()` on each: the Apollonius action, from the core.
- `Policy`: a stored FACL policy, played from Python.
- `protocol`: the live server's WebSocket protocol, for bots.

See docs/python.md.
"""

import os as _os

try:
    from . import _core
except ImportError as _e:  # pragma: no cover - what a checkout's source folder says
    raise ImportError(
        f"territory_env's Rust extension (_core) is not in {_os.path.dirname(__file__)}: that is the "
        "package's source folder (python/territory_env of a checkout), which Python imports first when "
        "it runs from python/. Run Python from another folder, or build the extension there with "
        "`maturin develop`."
    ) from _e

import gymnasium as _gym

from ._common import OUTCOMES, STARTS, game_seeds, load_scenario, scenarios
from .parallel import TerritoryParallelEnv, env, parallel_env
from .policy import Policy
from .protocol import Observer, decode_state
from .single import GuardsEnv, InvaderEnv
from .vector import VecEnv

# `gymnasium.make("territory_env/Invader-v0", guards=...)` and `make("territory_env/Guards-v0")`,
# for libraries that take an environment id (`make("territory_env:Invader-v0")` imports the
# package first); `make_vec(..., vectorization_mode="vector_entry_point")` gives a `VecEnv`.
# The core truncates at the scenario's time limit: the paper's 60 s are 6,000 steps of 10 ms.
for _id, _entry, _vector in (("territory_env/Invader-v0", "territory_env.single:InvaderEnv", "territory_env.vector:invader_vector"),
                             ("territory_env/Guards-v0", "territory_env.single:GuardsEnv", "territory_env.vector:guards_vector")):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=_entry, vector_entry_point=_vector, max_episode_steps=6000,
                      disable_env_checker=True)

__all__ = [
    "OUTCOMES",
    "STARTS",
    "GuardsEnv",
    "InvaderEnv",
    "Observer",
    "Policy",
    "TerritoryParallelEnv",
    "VecEnv",
    "decode_state",
    "env",
    "game_seeds",
    "load_scenario",
    "parallel_env",
    "scenarios",
]
