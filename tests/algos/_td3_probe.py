"""A tiny two-team probe environment for the TD3 tests (test-only).

Each agent sees a private target ``g ∈ [0, 1]`` (resampled every step) and
is rewarded ``−(a[0] − g)²``: a contextual bandit whose optimal soft action is
known, so a working learner improves quickly. Teams ``red`` (2 agents,
obs ``[g, step/T, 1]``) and ``blue`` (1 agent, obs ``[g, step/T]``); actions
``Box(0, 1, (3,))``; episodes of ``max_steps`` transitions (time limit only).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

import envs
from envs.base import EnvParams, EnvState, MultiAgentEnv
from envs.spaces import Box
from sarnet_jax.algos.td3 import TD3Config, TeamModel

NAME = "td3_probe"
#: the probe tests' actor widths
TINY = {"encoder_units": 8, "lstm_units": 8}


@struct.dataclass
class ProbeState(EnvState):
    target: jax.Array  # [3] per agent, red agents first


@struct.dataclass
class ProbeParams(EnvParams):
    max_steps: int = 4


class ProbeEnv(MultiAgentEnv):
    teams = ("red", "blue")
    name = NAME
    _sizes = {"red": 2, "blue": 1}
    _obs = {"red": 3, "blue": 2}

    def num_agents(self, team):
        return self._sizes[team]

    def observation_space(self, team):
        return Box(-1.0, 2.0, (self._obs[team],))

    def action_space(self, team):
        return Box(0.0, 1.0, (3,))

    @property
    def default_params(self):
        return ProbeParams()

    def _observe(self, state, params):
        frac = jnp.full((3,), state.step / params.max_steps, jnp.float32)
        red = jnp.stack([state.target[:2], frac[:2], jnp.ones(2)], -1)
        blue = jnp.stack([state.target[2:], frac[2:]], -1)
        return {"red": red, "blue": blue}

    def reset_env(self, key, params):
        state = ProbeState(step=jnp.int32(0), target=jax.random.uniform(key, (3,)))
        return self._observe(state, params), state

    def step_env(self, key, state, actions, params):
        a = jnp.concatenate([actions["red"], actions["blue"]], 0)
        err = jnp.square(a[:, 0] - state.target)
        rewards = -err
        new = ProbeState(step=state.step + 1, target=jax.random.uniform(key, (3,)))
        info = {"benchmark": {"red": {"err": err[:2]}, "blue": {"err": err[2:]}}}
        return (
            self._observe(new, params),
            new,
            {"red": rewards[:2], "blue": rewards[2:]},
            jnp.bool_(False),
            new.step >= params.max_steps,
            info,
        )


def register() -> None:
    if NAME not in envs.registered():
        envs.register(NAME, lambda max_steps=4: (ProbeEnv(), ProbeParams(max_steps=max_steps)))


def probe_config(red: str = "rmaddpg", blue: str = "commnet", **changes) -> TD3Config:
    """A tiny TD3 config on the probe (``red``'s and ``blue``'s models at
    :data:`TINY` widths): 4 environments, 2-step chunks, batch 4, critics of 8
    units, warm-up 2 chunk rounds and 4 segments of 2 unless ``changes`` say
    otherwise."""
    base = dict(
        env=NAME,
        model=TeamModel(red, TINY),
        team_models={"blue": TeamModel(blue, TINY)},
        num_envs=4,
        chunk_len=2,
        buffer_capacity=64,
        learning_starts=8,
        batch_size=4,
        update_every=1,
        critic_units=8,
        segment_chunks=2,
        total_env_steps=4 * 2 * (2 + 4 * 2),
        eval_envs=8,
    )
    base.update(changes)
    return TD3Config(**base)
