"""TD3 state and static context: the traced hyperparameters, the replay item
(:class:`Chunk`), the runner state and the :class:`Context` every scan body reads.

Shapes: ``E`` environments, ``T`` chunk length, ``N`` agents over all teams,
``n`` agents of one team, ``U`` critic width, ``A`` action size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
from flax import struct

from sarnet_jax import models
from sarnet_jax.algos.td3.config import TD3Config
from sarnet_jax.algos.td3.replay import ReplayState
from sarnet_jax.rollout import RolloutCarry, benchmark_keys
from sarnet_jax.training.hparams import hparams_class
from sarnet_jax.training.optim import make_optimizer
from sarnet_jax.training.resolve import resolve

Tree = Any


# --------------------------------------------------------------------- state
#: the traced hyperparameters (scalars; vmappable for sweeps): one field per
#: :func:`~sarnet_jax.training.hparams.traced` field of :class:`TD3Config`
HParams = hparams_class(TD3Config, module=__name__, doc="TD3's traced hyperparameters.")


@struct.dataclass
class Chunk:
    """One replay item: one environment's ``T``-step chunk.

    - ``obs[team]: [T, n, obs_dim]``, ``actions[team]: [T, n, A]`` (policy
      actions, what the critics consume), ``rewards[team]: [T, n]``,
      ``alive[team]: bool[T, n]``;
    - ``final_obs[team]: [n, obs_dim]``: observation after the chunk's last
      valid step (its ``final_observation`` if an episode ended there); the
      next observation of step ``t`` before it is ``obs[t + 1]``;
    - ``terminated``, ``truncated``: ``bool[T]``;
    - ``actor_carry[team]`` / ``actor_carry_next[team]``: model carries
      ``[n, ...]`` before step 0 and after step 0 (before any reset);
    - ``critic_carry`` / ``critic_carry_next``: ``[N_c, 2, U]``, likewise
      (``N_c = N``, or 1 for the shared trunk: ``Context.critic_groups``).
    """

    obs: dict[str, jax.Array]
    actions: dict[str, jax.Array]
    rewards: dict[str, jax.Array]
    alive: dict[str, jax.Array]
    final_obs: dict[str, jax.Array]
    terminated: jax.Array
    truncated: jax.Array
    actor_carry: dict[str, Any]
    actor_carry_next: dict[str, Any]
    critic_carry: jax.Array
    critic_carry_next: jax.Array


@struct.dataclass
class TrainState:
    """Networks and optimisers. Actor trees are dicts keyed by team; critic
    leaves and the critic optimiser state are ``[N, 2, ...]`` (the shared
    trunk's: ``{"trunk": [2, ...], "heads": [N, 2, ...]}``); with
    ``actor_update="per_agent"`` a team's actor optimiser state is stacked
    ``[n, ...]`` (one Adam state per agent over the shared parameters)."""

    actor: dict[str, Tree]
    actor_target: dict[str, Tree]
    actor_opt: dict[str, Tree]
    critic: Tree
    critic_target: Tree
    critic_opt: Tree
    #: critic update rounds done so far / actor updates done so far (int32)
    updates: jax.Array
    actor_updates: jax.Array


@struct.dataclass
class ActingCarry:
    """The recurrent states stepped while acting, batched over ``E`` environments
    (the policy carry of the shared rollout's :class:`~sarnet_jax.rollout.RolloutCarry`,
    which is TD3's :data:`RolloutState`).

    - ``actor[team]``: the team actor's carry ``[E, n, ...]``;
    - ``critic``: the online critics' GRU states ``[E, N, 2, U]``, following
      the executed ``(o_t, a_t)``."""

    actor: dict[str, Any]
    critic: jax.Array


#: the acting side, batched over ``E`` environments: observations, environment
#: states, the :class:`ActingCarry` and the episode statistics
RolloutState = RolloutCarry


@struct.dataclass
class RunnerState:
    """Everything a run needs to continue: checkpoint this and resume exactly."""

    train: TrainState
    rollout: RolloutState
    buffer: ReplayState
    hparams: HParams
    key: jax.Array
    #: environment steps taken so far (warm-up included), int32
    env_steps: jax.Array


@struct.dataclass
class StepRecord:
    """Per-step scan output of :func:`_env_step` (leading ``[E]`` axis)."""

    obs: dict[str, jax.Array]
    actions: dict[str, jax.Array]
    rewards: dict[str, jax.Array]
    alive: dict[str, jax.Array]
    next_obs: dict[str, jax.Array]
    terminated: jax.Array
    truncated: jax.Array
    actor_carry_after: dict[str, Any]
    critic_carry_after: jax.Array
    finished_return: dict[str, jax.Array]
    finished_benchmark: dict[str, dict[str, jax.Array]]


# ------------------------------------------------------------ static context
@dataclass(frozen=True)
class Context:
    """Static structure shared by the scan bodies (never traced)."""

    config: TD3Config
    env: Any
    env_params: Any
    teams: tuple[str, ...]
    models: dict[str, models.Model]
    team_sizes: dict[str, int]
    obs_dims: dict[str, int]
    action_dims: dict[str, int]
    offsets: dict[str, int]
    benchmark_keys: dict[str, tuple[str, ...]]
    actor_optimizer: Any
    critic_optimizer: Any

    @property
    def num_agents(self) -> int:
        return sum(self.team_sizes.values())

    @property
    def critic_input_dim(self) -> int:
        return sum(self.team_sizes[t] * (self.obs_dims[t] + self.action_dims[t]) for t in self.teams)

    @property
    def critic_groups(self) -> int:
        """The critic state's group axis: ``N``, or 1 for the shared trunk."""
        return 1 if self.config.critic_arch == "shared_trunk" else self.num_agents

    def agent_slice(self, team: str) -> slice:
        return slice(self.offsets[team], self.offsets[team] + self.team_sizes[team])


def make_context(config: TD3Config) -> Context:
    resolved = resolve(config)
    env, env_params, teams, sizes = resolved.env, resolved.env_params, resolved.teams, resolved.team_sizes
    offsets, total = {}, 0
    for t in teams:
        offsets[t] = total
        total += sizes[t]
    return Context(
        config=config,
        env=env,
        env_params=env_params,
        teams=teams,
        models=dict(resolved.models),
        team_sizes=dict(sizes),
        obs_dims=dict(resolved.obs_dims),
        action_dims={t: int(resolved.action_spaces[t].shape[0]) for t in teams},
        offsets=offsets,
        benchmark_keys=benchmark_keys(env, env_params),
        actor_optimizer=make_optimizer(config.max_grad_norm),
        critic_optimizer=make_optimizer(config.max_grad_norm),
    )
