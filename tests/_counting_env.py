"""A two-agent probe environment whose per-step values are known in closed
form (shared by the evaluation and rollout tests)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.base import EnvParams, EnvState, MultiAgentEnv
from envs.spaces import Box, Discrete


@struct.dataclass
class _State(EnvState):
    crashed: jax.Array  # bool scalar, sticky


@struct.dataclass
class _Params(EnvParams):
    max_steps: int = 5


class CountingEnv(MultiAgentEnv):
    """Two agents, ``Discrete(2)`` actions. Benchmark ``x`` of agent i at step
    t (1-based, after the step) is ``t + 0.25 + 0.5 i``; the episode crashes
    once any agent takes action 1 at a step ``t >= 3``; ``success`` is
    ``not crashed`` as in the traffic junction."""

    teams = ("agents",)
    name = "counting"

    def num_agents(self, team):
        return 2

    def observation_space(self, team):
        return Box(0.0, 10.0, (1,))

    def action_space(self, team):
        return Discrete(2)

    @property
    def default_params(self):
        return _Params()

    def reset_env(self, key, params):
        state = _State(step=jnp.int32(0), crashed=jnp.bool_(False))
        return {"agents": jnp.zeros((2, 1))}, state

    def step_env(self, key, state, actions, params):
        t = state.step + 1
        crashed = state.crashed | ((t >= 3) & jnp.any(actions["agents"] == 1))
        x = t.astype(jnp.float32) + 0.25 + 0.5 * jnp.arange(2, dtype=jnp.float32)
        new = _State(step=t, crashed=crashed)
        info = {"benchmark": {"agents": {"x": x, "neg": -x}}, "success": ~crashed}
        obs = {"agents": jnp.full((2, 1), t, jnp.float32)}
        return obs, new, {"agents": -x}, jnp.bool_(False), t >= params.max_steps, info
