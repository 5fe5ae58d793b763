"""Pure-JAX multi-agent environments: particle environments and traffic junction.

Use ``envs.make(name, **kwargs) -> (env, params)``; ``envs.registered()`` lists
the names.
"""

# Environment modules register themselves on import.
from envs import _all  # noqa: F401,E402
from envs.base import EnvParams, EnvState, MultiAgentEnv
from envs.registry import make, register, registered
from envs.spaces import Box, Discrete

__all__ = [
    "Box",
    "Discrete",
    "EnvParams",
    "EnvState",
    "MultiAgentEnv",
    "make",
    "register",
    "registered",
]
