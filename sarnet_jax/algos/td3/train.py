"""The TD3 training program: rollout, replay, updates, all inside one jit.

Layout of one *chunk round* (a ``lax.scan`` step of :func:`Trainer.train_segment`):

1. collect ``chunk_len`` vectorised steps from ``num_envs`` environments
   (:func:`collect_chunk`, a ``lax.scan`` of :func:`_env_step`), stepping the
   actors and the online critics' GRU states alongside;
2. write one replay item per environment (:func:`replay_add`);
3. run ``chunk_len / update_every`` update rounds (:func:`update_round`).

Shapes: ``E`` environments, ``T`` chunk length, ``N`` agents over all teams,
``n`` agents of one team, ``B`` batch, ``U`` critic width, ``A`` action size.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

import envs
from sarnet_jax import models
from sarnet_jax.algos.td3.config import TD3Config
from sarnet_jax.algos.td3.critic import (
    critic_init,
    critic_input,
    critic_step_all,
    critic_unroll_one,
    twin_unroll,
)
from sarnet_jax.algos.td3.losses import (
    actor_loss,
    chunk_priority,
    critic_loss,
    masked_mean,
    td_target,
    valid_mask,
)
from sarnet_jax.algos.td3.replay import (
    ReplayState,
    importance_weights,
    replay_add,
    replay_gather,
    replay_init,
    replay_sample_indices,
    replay_update_priorities,
)
from sarnet_jax.training.actions import env_action, policy_action
from sarnet_jax.training.optim import make_optimizer, optimizer_step, polyak
from sarnet_jax.training.trainer import Trainer, traced_from_config

Tree = Any


# --------------------------------------------------------------------- state
@struct.dataclass
class HParams:
    """Traced float hyperparameters (scalars; vmappable for sweeps)."""

    gamma: jax.Array
    tau: jax.Array
    actor_lr: jax.Array
    critic_lr: jax.Array
    q_reg: jax.Array
    logit_reg: jax.Array
    gumbel_temperature: jax.Array
    explore_noise: jax.Array
    target_noise: jax.Array
    target_noise_clip: jax.Array
    per_alpha: jax.Array
    per_beta: jax.Array
    per_eta: jax.Array

    @classmethod
    def from_config(cls, config: TD3Config) -> HParams:
        return traced_from_config(cls, config)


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
    - ``critic_carry`` / ``critic_carry_next``: ``[N, 2, U]``, likewise.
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
    leaves and the critic optimiser state are ``[N, 2, ...]``; with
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
class RolloutState:
    """The acting side, batched over ``E`` environments.

    ``episode_return[team]: [E]`` (team-summed reward so far),
    ``episode_benchmark[team][name]: [E, n]`` (benchmark sums so far)."""

    env_state: Any
    obs: dict[str, jax.Array]
    actor_carry: dict[str, Any]
    critic_carry: jax.Array
    episode_return: dict[str, jax.Array]
    episode_benchmark: dict[str, dict[str, jax.Array]]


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

    def agent_slice(self, team: str) -> slice:
        return slice(self.offsets[team], self.offsets[team] + self.team_sizes[team])


def make_context(config: TD3Config) -> Context:
    env, env_params = envs.make(config.env, **dict(config.env_kwargs))
    teams = tuple(env.teams)
    team_models = {t: models.make(config.model_for(t).name, **dict(config.model_for(t).kwargs)) for t in teams}
    sizes = {t: int(env.num_agents(t)) for t in teams}
    offsets, total = {}, 0
    for t in teams:
        offsets[t] = total
        total += sizes[t]
    # Probe one step for the benchmark keys each team reports (trace only).
    obs_shape = jax.eval_shape(lambda k: env.reset(k, env_params), jax.random.key(0))
    zero_actions = {t: jnp.zeros((sizes[t], *env.action_space(t).shape)) for t in teams}
    step_shape = jax.eval_shape(lambda k, s: env.step(k, s, zero_actions, env_params), jax.random.key(0), obs_shape[1])
    bench = step_shape[5].get("benchmark", {})
    return Context(
        config=config,
        env=env,
        env_params=env_params,
        teams=teams,
        models=team_models,
        team_sizes=sizes,
        obs_dims={t: int(env.observation_space(t).shape[0]) for t in teams},
        action_dims={t: int(env.action_space(t).shape[0]) for t in teams},
        offsets=offsets,
        benchmark_keys={t: tuple(sorted(bench.get(t, {}))) for t in teams},
        actor_optimizer=make_optimizer(config.max_grad_norm),
        critic_optimizer=make_optimizer(config.max_grad_norm),
    )


# ------------------------------------------------------------------- helpers
def _select(done: jax.Array, fresh: Tree, old: Tree) -> Tree:
    """Per-environment ``where(done, fresh, old)``; ``done: [E]`` broadcasts
    over trailing axes."""
    return jax.tree.map(lambda f, o: jnp.where(done.reshape(done.shape + (1,) * (o.ndim - 1)), f, o), fresh, old)


def _global(ctx: Context, per_team: dict[str, jax.Array]) -> jax.Array:
    """Concatenate ``[..., n]`` team arrays into ``[..., N]`` in team order."""
    return jnp.concatenate([per_team[t] for t in ctx.teams], axis=-1)


def unroll_actor(
    model: models.Model,
    params: Tree,
    carry: Any,
    obs: jax.Array,
    alive: jax.Array,
    key: jax.Array | None,
    train: bool,
    explore: bool = False,
) -> tuple[jax.Array, Any]:
    """Run a team actor over ``obs: [T, ..., n, obs_dim]`` from ``carry``.

    Returns ``(logits [T, ..., n, A], carries [T, ...])`` with ``carries[t]``
    the carry after step t. ``key`` may be None when neither ``train`` nor
    ``explore`` (the model's exploration noise, e.g. IC3Net's sampled gate) is set."""
    steps = obs.shape[0]
    keys = jax.random.split(key, steps) if key is not None else None

    def body(c, inputs):
        o, a, k = inputs
        c, out = model.apply(params, c, o, a, k, train, explore=explore)
        return c, (out.logits, c)

    _, (logits, carries) = jax.lax.scan(body, carry, (obs, alive, keys))
    return logits, carries


# ------------------------------------------------------------------- rollout
def _env_step(
    ctx: Context, train: TrainState, hparams: HParams, rollout: RolloutState, key: jax.Array
) -> tuple[RolloutState, StepRecord]:
    """One vectorised step of all ``E`` environments (scan body)."""
    cfg = ctx.config
    key_act, key_env = jax.random.split(key)
    act_keys = dict(zip(ctx.teams, jax.random.split(key_act, len(ctx.teams))))
    alive = jax.vmap(ctx.env.alive)(rollout.env_state)

    # --- act: the network without dropout, with exploration noise (actions; IC3Net's gate)
    carry_after, actions = {}, {}
    for team in ctx.teams:
        key_model, key_action = jax.random.split(act_keys[team])
        carry_after[team], out = ctx.models[team].apply(
            train.actor[team],
            rollout.actor_carry[team],
            rollout.obs[team],
            alive[team],
            key_model,
            False,
            explore=True,
        )
        actions[team] = policy_action(
            key_action,
            out.logits,
            cfg.action_mode,
            temperature=hparams.gumbel_temperature,
            noise=hparams.explore_noise,
        )
    # --- the online critics' states follow the executed (o_t, a_t)
    critic_after = critic_step_all(train.critic, rollout.critic_carry, critic_input(rollout.obs, actions, ctx.teams))

    # --- environment step (auto-reset inside)
    env_keys = jax.random.split(key_env, cfg.num_envs)
    obs, env_state, rewards, terminated, truncated, info = jax.vmap(ctx.env.step, in_axes=(0, 0, 0, None))(
        env_keys, rollout.env_state, {t: env_action(actions[t], cfg.action_mode) for t in ctx.teams}, ctx.env_params
    )
    done = jnp.logical_or(terminated, truncated)

    # --- episode statistics
    ep_return = {t: rollout.episode_return[t] + jnp.sum(rewards[t], -1) for t in ctx.teams}
    bench = info.get("benchmark", {})
    ep_bench = {
        t: {k: rollout.episode_benchmark[t][k] + bench[t][k].astype(jnp.float32) for k in ctx.benchmark_keys[t]}
        for t in ctx.teams
    }
    finished_return = {t: jnp.where(done, ep_return[t], 0.0) for t in ctx.teams}
    finished_bench = jax.tree.map(lambda v: jnp.where(done[:, None], v, 0.0), ep_bench)

    # --- reset recurrent states and statistics of finished episodes
    zero_actor = {t: ctx.models[t].initial_carry((cfg.num_envs,), ctx.team_sizes[t]) for t in ctx.teams}
    new_rollout = RolloutState(
        env_state=env_state,
        obs=obs,
        actor_carry=_select(done, zero_actor, carry_after),
        critic_carry=_select(done, jnp.zeros_like(critic_after), critic_after),
        episode_return=_select(done, jax.tree.map(jnp.zeros_like, ep_return), ep_return),
        episode_benchmark=_select(done, jax.tree.map(jnp.zeros_like, ep_bench), ep_bench),
    )
    record = StepRecord(
        obs=rollout.obs,
        actions=actions,
        rewards=rewards,
        alive=alive,
        next_obs=info["final_observation"],
        terminated=terminated,
        truncated=truncated,
        actor_carry_after=carry_after,
        critic_carry_after=critic_after,
        finished_return=finished_return,
        finished_benchmark=finished_bench,
    )
    return new_rollout, record


def collect_chunk(
    ctx: Context, train: TrainState, hparams: HParams, rollout: RolloutState, key: jax.Array
) -> tuple[RolloutState, StepRecord, Chunk]:
    """``T`` vectorised steps; returns the new rollout state, the per-step
    records ``[T, E, ...]`` and the ``E`` replay items ``[E, ...]``."""
    body = functools.partial(_env_step, ctx, train, hparams)
    new_rollout, records = jax.lax.scan(body, rollout, jax.random.split(key, ctx.config.chunk_len))
    return new_rollout, records, records_to_chunk(ctx, rollout, records)


def records_to_chunk(ctx: Context, start: RolloutState, records: StepRecord) -> Chunk:
    """Assemble the ``E`` replay items of one chunk from its records."""
    steps = ctx.config.chunk_len
    done = jnp.logical_or(records.terminated, records.truncated)  # [T, E]
    # index of the first episode end in the chunk, or T - 1
    last = jnp.where(jnp.any(done, 0), jnp.argmax(done, 0), steps - 1)  # [E]
    env_idx = jnp.arange(ctx.config.num_envs)
    batch_major = lambda x: jnp.swapaxes(x, 0, 1)
    return Chunk(
        obs=jax.tree.map(batch_major, records.obs),
        actions=jax.tree.map(batch_major, records.actions),
        rewards=jax.tree.map(batch_major, records.rewards),
        alive=jax.tree.map(batch_major, records.alive),
        final_obs=jax.tree.map(lambda x: x[last, env_idx], records.next_obs),
        terminated=batch_major(records.terminated),
        truncated=batch_major(records.truncated),
        actor_carry=start.actor_carry,
        actor_carry_next=jax.tree.map(lambda x: x[0], records.actor_carry_after),
        critic_carry=start.critic_carry,
        critic_carry_next=records.critic_carry_after[0],
    )


# -------------------------------------------------------------------- update
def _next_obs(obs: jax.Array, final_obs: jax.Array, valid: jax.Array) -> jax.Array:
    """Next observations ``[T, ...]`` from ``obs: [T, ...]`` and the
    bootstrap observation ``final_obs: [...]``: ``obs[t+1]`` before the
    chunk's last valid step, ``final_obs`` from it on (later steps are masked)."""
    shifted = jnp.concatenate([obs[1:], final_obs[None]], axis=0)
    is_last_or_after = jnp.concatenate([valid[1:], jnp.zeros_like(valid[:1])], axis=0) == 0
    mask = is_last_or_after.reshape(is_last_or_after.shape + (1,) * (obs.ndim - is_last_or_after.ndim))
    return jnp.where(mask, final_obs[None], shifted)


@struct.dataclass
class Batch:
    """Per-agent minibatches, time-major: sequence leaves ``[T, N_b, B, ...]``,
    carries ``[N_b, B, ...]``, ``weights: [N_b, B]``, with ``N_b = N`` (each
    agent its own batch) or ``N_b = 1`` (``shared_batch``: one batch for all
    agents, broadcast by :func:`_per_agent` where per-agent work needs it);
    ``rewards`` is always ``[T, N, B]``, each agent's own reward."""

    obs: dict[str, jax.Array]
    next_obs: dict[str, jax.Array]
    actions: dict[str, jax.Array]
    rewards: jax.Array  # [T, N, B] agent p's own reward in its batch
    alive: dict[str, jax.Array]
    next_alive: dict[str, jax.Array]
    terminated: jax.Array  # [T, N, B]
    valid: jax.Array  # [T, N, B]
    actor_carry: dict[str, Any]
    actor_carry_next: dict[str, Any]
    critic_carry: jax.Array  # [N, B, N, 2, U]
    critic_carry_next: jax.Array
    weights: jax.Array


def make_batch(ctx: Context, items: Chunk, weights: jax.Array) -> Batch:
    """Time-major :class:`Batch` from gathered items (leaves ``[N, B, ...]``)."""
    tm = lambda x: jnp.moveaxis(x, 2, 0)  # [N, B, T, ...] -> [T, N, B, ...]
    valid = valid_mask(tm(items.terminated), tm(items.truncated))  # [T, N, B]
    obs = jax.tree.map(tm, items.obs)
    alive = jax.tree.map(tm, items.alive)
    next_obs = {t: _next_obs(obs[t], items.final_obs[t], valid) for t in ctx.teams}
    # the bootstrap step reuses the current alive mask (constant in the particle envs)
    next_alive = {t: jnp.concatenate([alive[t][1:], alive[t][-1:]], axis=0) for t in ctx.teams}
    rewards_all = _global(ctx, jax.tree.map(tm, items.rewards))  # [T, N(batch), B, N(agent)]
    if rewards_all.shape[1] == ctx.num_agents:  # agent p's own reward in its own batch
        rewards = jnp.moveaxis(jnp.diagonal(rewards_all, axis1=1, axis2=3), -1, 1)  # [T, N, B]
    else:  # shared batch: every agent's reward in the one batch
        rewards = jnp.moveaxis(rewards_all[:, 0], -1, 1)
    return Batch(
        obs=obs,
        next_obs=next_obs,
        actions=jax.tree.map(tm, items.actions),
        rewards=rewards,
        alive=alive,
        next_alive=next_alive,
        terminated=tm(items.terminated).astype(jnp.float32),
        valid=valid,
        actor_carry=items.actor_carry,
        actor_carry_next=items.actor_carry_next,
        critic_carry=items.critic_carry,
        critic_carry_next=items.critic_carry_next,
        weights=weights,
    )


def _per_agent(x: jax.Array, num_agents: int, axis: int = 1) -> jax.Array:
    """Broadcast a shared batch's size-1 batch-agent ``axis`` to ``num_agents``
    (a per-agent batch passes through)."""
    if x.shape[axis] == num_agents:
        return x
    return jnp.broadcast_to(x, x.shape[:axis] + (num_agents,) + x.shape[axis + 1 :])


def _own_critic_carry(carry: jax.Array, twin: int | None = None) -> jax.Array:
    """``[N_b, B, N, 2, U]`` → agent p's own state in its batch ``[N, B, 2, U]``
    (or ``[N, B, U]`` for one ``twin``)."""
    if carry.shape[0] == carry.shape[2]:
        own = jnp.arange(carry.shape[0])
        out = carry[own, :, own]  # advanced indices split by a slice lead: [N, B, 2, U]
    else:  # shared batch
        out = jnp.moveaxis(carry[0], 1, 0)
    return out if twin is None else out[..., twin, :]


def target_actions(
    ctx: Context, train: TrainState, hparams: HParams, batch: Batch, key: jax.Array
) -> dict[str, jax.Array]:
    """Target-actor actions on the next observations of every agent's batch,
    ``[T, N, B, n, A]`` per team, with fresh exploration noise (Gumbel for
    discrete, TD3's clipped Gaussian for continuous)."""
    cfg = ctx.config
    out = {}
    for team, k in zip(ctx.teams, jax.random.split(key, len(ctx.teams))):
        key_model, key_action = jax.random.split(k)
        logits, _ = unroll_actor(
            ctx.models[team],
            train.actor_target[team],
            batch.actor_carry_next[team],
            batch.next_obs[team],
            batch.next_alive[team],
            key_model,
            False,
            explore=True,
        )
        out[team] = policy_action(
            key_action,
            logits,
            cfg.action_mode,
            temperature=hparams.gumbel_temperature,
            noise=hparams.target_noise,
            noise_clip=hparams.target_noise_clip,
        )
    return out


def critic_targets(ctx: Context, train: TrainState, hparams: HParams, batch: Batch, key: jax.Array) -> jax.Array:
    """``y: [N, T, B]``, each agent's TD target on its own batch."""
    next_actions = target_actions(ctx, train, hparams, batch, key)
    # [T, N, B, D]; with a shared batch the target actor ran once, for all agents
    x_next = _per_agent(critic_input(batch.next_obs, next_actions, ctx.teams), ctx.num_agents)
    h0 = _own_critic_carry(batch.critic_carry_next)  # [N, B, 2, U]
    q_next, _ = jax.vmap(twin_unroll, in_axes=(0, 0, 1))(train.critic_target, h0, x_next)  # [N, 2, T, B]
    swap = lambda x: jnp.moveaxis(x, 1, 0)  # [T, N, B] -> [N, T, B]
    return jax.vmap(td_target, in_axes=(0, 0, 0, 0, None))(
        swap(batch.rewards),
        swap(_per_agent(batch.terminated, ctx.num_agents)),
        q_next[:, 0],
        q_next[:, 1],
        hparams.gamma,
    )


def _agent_critic_loss(params, h0, x, y, valid, weights, q_reg):
    """One agent's twin loss; ``x: [T, B, D]`` (vmapped over agents)."""
    q, _ = twin_unroll(params, h0, x)
    loss, abs_err = critic_loss(q, y, valid, weights, q_reg)
    return loss, (q, abs_err)


def critic_optimizer_step(ctx: Context, critic: Tree, grads: Tree, opt_state: Tree, lr: jax.Array) -> tuple[Tree, Tree]:
    """Adam step of all ``[N, 2]`` critics, vmapped over agents *and* twins so
    the per-variable clip sees each twin's own variables (the original's
    separate Q1 and Q2 steps); Adam itself is elementwise."""
    step = functools.partial(optimizer_step, ctx.critic_optimizer)
    both = jax.vmap(jax.vmap(step, in_axes=(0, 0, 0, None)), in_axes=(0, 0, 0, None))
    return both(critic, grads, opt_state, lr)


def critic_update(
    ctx: Context, train: TrainState, hparams: HParams, batch: Batch, y: jax.Array
) -> tuple[TrainState, dict[str, jax.Array], jax.Array]:
    """One Adam step of every agent's twin critics; returns the new state,
    metrics and ``|δ|: [N, 2, T, B]``."""
    n = ctx.num_agents
    x = jnp.moveaxis(_per_agent(critic_input(batch.obs, batch.actions, ctx.teams), n), 1, 0)  # [N, T, B, D]
    valid = jnp.moveaxis(_per_agent(batch.valid, n), 1, 0)
    grad_fn = jax.vmap(jax.value_and_grad(_agent_critic_loss, has_aux=True), in_axes=(0, 0, 0, 0, 0, 0, None))
    (loss, (q, abs_err)), grads = grad_fn(
        train.critic, _own_critic_carry(batch.critic_carry), x, y, valid, _per_agent(batch.weights, n, 0), hparams.q_reg
    )
    critic, critic_opt = critic_optimizer_step(ctx, train.critic, grads, train.critic_opt, hparams.critic_lr)
    metrics = {
        "loss/critic": jnp.mean(loss),
        "q/mean": jnp.mean(jax.vmap(masked_mean)(q[:, 0], valid)),
        "q/target": jnp.mean(jax.vmap(masked_mean)(y, valid)),
        "q/abs_td": jnp.mean(jax.vmap(masked_mean)(abs_err[:, 0], valid)),
    }
    return train.replace(critic=critic, critic_opt=critic_opt), metrics, abs_err


@struct.dataclass
class AgentActorBatch:
    """What agent ``p``'s actor loss reads: p's own minibatch (``[T, B, ...]``
    sequences, every team's agents on the axis after ``B``), its first critic
    and that critic's stored state. Stacked ``[n, ...]`` over a team's agents
    by :func:`_team_actor_batches`."""

    agent: jax.Array  # int32 index of p within its team
    obs: dict[str, jax.Array]  # [T, B, n_t, obs]
    actions: dict[str, jax.Array]  # [T, B, n_t, A] buffer actions
    alive: jax.Array  # bool[T, B, n] of p's team
    valid: jax.Array  # [T, B]
    actor_carry: Any  # [B, n, ...]
    q1: Tree  # p's first critic, leaves without the [N, 2] axes
    q1_carry: jax.Array  # [B, U]
    key: jax.Array


def _team_actor_batches(ctx: Context, team: str, critic: Tree, batch: Batch, key: jax.Array) -> AgentActorBatch:
    """Every agent of ``team``'s :class:`AgentActorBatch`, stacked ``[n, ...]``."""
    sl = ctx.agent_slice(team)
    n, total = ctx.team_sizes[team], ctx.num_agents
    agent_major = lambda x: jnp.moveaxis(_per_agent(x, total)[:, sl], 1, 0)  # [T, N, B, ...] -> [n, T, B, ...]
    return AgentActorBatch(
        agent=jnp.arange(n, dtype=jnp.int32),
        obs=jax.tree.map(agent_major, batch.obs),
        actions=jax.tree.map(agent_major, batch.actions),
        alive=agent_major(batch.alive[team]),
        valid=agent_major(batch.valid),
        actor_carry=jax.tree.map(lambda x: _per_agent(x, total, 0)[sl], batch.actor_carry[team]),
        q1=jax.tree.map(lambda p: p[sl, 0], critic),
        q1_carry=_own_critic_carry(batch.critic_carry, twin=0)[sl],
        key=jax.random.split(key, n),
    )


def team_actor_logits(ctx: Context, team: str, actor_params: Tree, ab: AgentActorBatch) -> jax.Array:
    """The team actor unrolled (dropout on) over one agent's batch: ``[T, B, n, A]``."""
    key_net, _ = jax.random.split(ab.key)
    logits, _ = unroll_actor(ctx.models[team], actor_params, ab.actor_carry, ab.obs[team], ab.alive, key_net, True)
    return logits


def agent_actor_loss(
    ctx: Context,
    team: str,
    actor_params: Tree,
    hparams: HParams,
    ab: AgentActorBatch,
    logits: jax.Array | None = None,
) -> jax.Array:
    """Agent p's actor loss on its own batch (one element of
    :func:`_team_actor_batches`): p's action is a fresh reparameterised sample
    of the current policy (dropout on), every other agent's action comes from
    the buffer; ``−mean Q_p1 + logit_reg · mean Σ ℓ_p²``. ``logits``: the
    team's unroll on this batch when already computed (a shared batch)."""
    cfg = ctx.config
    n = ctx.team_sizes[team]
    _, key_act = jax.random.split(ab.key)
    if logits is None:
        logits = team_actor_logits(ctx, team, actor_params, ab)  # [T, B, n, A]
    own_logits = jnp.take(logits, ab.agent, axis=2)  # [T, B, A]
    own_action = policy_action(
        key_act,
        own_logits,
        cfg.action_mode,
        temperature=hparams.gumbel_temperature,
        explore=cfg.action_mode == "discrete",
    )
    is_own = (jnp.arange(n) == ab.agent)[None, None, :, None]
    actions = {**ab.actions, team: jnp.where(is_own, own_action[:, :, None, :], ab.actions[team])}
    q1, _ = critic_unroll_one(ab.q1, ab.q1_carry, critic_input(ab.obs, actions, ctx.teams))  # [T, B]
    return actor_loss(q1, own_logits, ab.valid, hparams.logit_reg)


def _actor_opt_init(ctx: Context, team: str, params: Tree) -> Tree:
    """A team actor's optimiser state: one per agent (stacked ``[n, ...]``) for
    ``actor_update="per_agent"``, one for the team for ``"mean"``."""
    state = ctx.actor_optimizer.init(params)
    if ctx.config.actor_update == "mean":
        return state
    n = ctx.team_sizes[team]
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), state)


@struct.dataclass
class ActorStepCarry:
    """Carry of :func:`_agent_actor_step` (scan over a team's agents)."""

    params: Tree
    target: Tree


def _agent_actor_step(
    ctx: Context, team: str, hparams: HParams, carry: ActorStepCarry, inputs: tuple[AgentActorBatch, Tree]
) -> tuple[ActorStepCarry, tuple[jax.Array, Tree]]:
    """Agent p's turn (scan body): its loss's gradient at the parameters left by
    agent p − 1, one step with p's own Adam state, Polyak τ/n of the target."""
    ab, opt_state = inputs
    loss, grads = jax.value_and_grad(functools.partial(agent_actor_loss, ctx, team))(carry.params, hparams, ab)
    params, opt_state = optimizer_step(ctx.actor_optimizer, carry.params, grads, opt_state, hparams.actor_lr)
    target = polyak(carry.target, params, hparams.tau / ctx.team_sizes[team])
    return ActorStepCarry(params=params, target=target), (loss, opt_state)


def team_actor_update(
    ctx: Context,
    team: str,
    params: Tree,
    target: Tree,
    opt_state: Tree,
    critic: Tree,
    hparams: HParams,
    batch: Batch,
    key: jax.Array,
) -> tuple[Tree, Tree, Tree, jax.Array]:
    """One actor update of ``team``'s shared actor; returns ``(params, target,
    opt_state, mean loss)``.

    - ``actor_update="per_agent"`` (the original): a ``lax.scan`` over the
      team's agents; agent p's gradient is taken at the parameters after agent
      p − 1's step, with p's own Adam state, and the target moves τ/n after
      each step (≈ τ per update);
    - ``"mean"``: one step on the mean of the agents' losses, target τ."""
    abs_ = _team_actor_batches(ctx, team, critic, batch, key)
    if ctx.config.actor_update == "per_agent":
        body = functools.partial(_agent_actor_step, ctx, team, hparams)
        carry, (losses, opt_state) = jax.lax.scan(body, ActorStepCarry(params, target), (abs_, opt_state))
        return carry.params, carry.target, opt_state, jnp.mean(losses)

    def mean_loss(p):
        logits = None
        if ctx.config.shared_batch:  # one batch: the team's unroll is shared by its agents' losses
            logits = team_actor_logits(ctx, team, p, jax.tree.map(lambda x: x[0], abs_))
        per_agent = jax.vmap(lambda ab: agent_actor_loss(ctx, team, p, hparams, ab, logits))
        return jnp.mean(per_agent(abs_))

    loss, grads = jax.value_and_grad(mean_loss)(params)
    params, opt_state = optimizer_step(ctx.actor_optimizer, params, grads, opt_state, hparams.actor_lr)
    return params, polyak(target, params, hparams.tau), opt_state, loss


def actor_update(
    ctx: Context, train: TrainState, hparams: HParams, batch: Batch, key: jax.Array
) -> tuple[TrainState, jax.Array]:
    """One actor update of every team (:func:`team_actor_update`)."""
    actor, actor_opt, target, losses = {}, {}, {}, []
    for team, k in zip(ctx.teams, jax.random.split(key, len(ctx.teams))):
        actor[team], target[team], actor_opt[team], loss = team_actor_update(
            ctx,
            team,
            train.actor[team],
            train.actor_target[team],
            train.actor_opt[team],
            train.critic,
            hparams,
            batch,
            k,
        )
        losses.append(loss)
    new = train.replace(actor=actor, actor_opt=actor_opt, actor_target=target, actor_updates=train.actor_updates + 1)
    return new, jnp.mean(jnp.stack(losses))


def update_round(
    ctx: Context,
    hparams: HParams,
    state: tuple[TrainState, ReplayState],
    key: jax.Array,
    actor: bool | None = None,
) -> tuple[tuple[TrainState, ReplayState], dict[str, jax.Array]]:
    """One update round (scan body): sample, critic step, delayed actor step,
    Polyak, priorities.

    ``actor``: whether this round steps the actors, when the schedule is known
    at trace time (:func:`update_rounds`); ``None`` decides from the update
    counter with a ``lax.cond`` (every ``policy_delay``-th critic update)."""
    cfg = ctx.config
    train, buffer = state
    key_sample, key_target, key_actor = jax.random.split(key, 3)
    indices = replay_sample_indices(buffer, key_sample, cfg.batch_size, cfg.prioritized)  # [N, B]
    if cfg.shared_batch:  # one index set for every agent (agent 0's draw): [1, B]
        indices = indices[:1]
    if cfg.prioritized:
        weights = importance_weights(buffer, indices, hparams.per_beta)
    else:
        weights = jnp.ones(indices.shape, jnp.float32)
    batch = make_batch(ctx, replay_gather(buffer, indices), weights)

    y = critic_targets(ctx, train, hparams, batch, key_target)
    train, metrics, abs_err = critic_update(ctx, train, hparams, batch, y)
    train = train.replace(updates=train.updates + 1)

    if actor is None:
        do_actor = train.updates % cfg.policy_delay == 0
        train, a_loss = jax.lax.cond(
            do_actor,
            lambda t: actor_update(ctx, t, hparams, batch, key_actor),
            lambda t: (t, jnp.float32(0.0)),
            train,
        )
    elif actor:
        do_actor = jnp.bool_(True)
        train, a_loss = actor_update(ctx, train, hparams, batch, key_actor)
    else:
        do_actor, a_loss = jnp.bool_(False), jnp.float32(0.0)
    train = train.replace(critic_target=polyak(train.critic_target, train.critic, hparams.tau))

    if cfg.prioritized:
        valid = jnp.moveaxis(_per_agent(batch.valid, ctx.num_agents), 1, 0)  # [N, T, B]
        prio = jax.vmap(chunk_priority, in_axes=(0, 0, None, None))(abs_err, valid, hparams.per_eta, hparams.per_alpha)
        buffer = replay_update_priorities(buffer, indices, prio)
    metrics = {**metrics, "loss/actor": a_loss, "actor_step": do_actor.astype(jnp.float32)}
    return (train, buffer), metrics


def _delay_group(
    ctx: Context, hparams: HParams, state: tuple[TrainState, ReplayState], keys: jax.Array
) -> tuple[tuple[TrainState, ReplayState], dict[str, jax.Array]]:
    """``policy_delay`` update rounds, the last one with the actor step (scan body)."""
    delay = ctx.config.policy_delay
    out = []
    for j in range(delay):
        state, metrics = update_round(ctx, hparams, state, keys[j], actor=j == delay - 1)
        out.append(metrics)
    return state, jax.tree.map(lambda *m: jnp.stack(m), *out)


def update_rounds(
    ctx: Context, hparams: HParams, state: tuple[TrainState, ReplayState], key: jax.Array
) -> tuple[tuple[TrainState, ReplayState], dict[str, jax.Array]]:
    """A chunk round's ``chunk_len / update_every`` update rounds; metrics ``[U]``.

    When ``policy_delay`` divides the rounds per chunk (the default: 2 and 2),
    every chunk round starts at a multiple of ``policy_delay`` updates, so which
    rounds step the actors is static: a scan over groups of ``policy_delay``
    rounds whose last one steps them. No ``lax.cond`` on the update counter is
    left, which under ``vmap`` (seeds, sweeps) would become a select that runs
    the actor update in *every* round. Otherwise the counter decides (cond)."""
    cfg = ctx.config
    rounds, delay = cfg.updates_per_chunk, cfg.policy_delay
    keys = jax.random.split(key, rounds)
    if rounds % delay == 0:
        body = functools.partial(_delay_group, ctx, hparams)
        state, upd = jax.lax.scan(body, state, keys.reshape(rounds // delay, delay))
        return state, jax.tree.map(lambda x: x.reshape((rounds,) + x.shape[2:]), upd)
    return jax.lax.scan(functools.partial(update_round, ctx, hparams), state, keys)


# ----------------------------------------------------------- chunk rounds
def _round_stats(ctx: Context, records: StepRecord) -> dict[str, Any]:
    """Sums over one chunk's records: finished episodes and their totals."""
    done = jnp.logical_or(records.terminated, records.truncated)
    return {
        "episodes": jnp.sum(done).astype(jnp.float32),
        "return_sum": {t: jnp.sum(records.finished_return[t]) for t in ctx.teams},
        "benchmark_sum": jax.tree.map(lambda v: jnp.sum(jnp.mean(v, -1)), records.finished_benchmark),
    }


def collect_round(ctx: Context, runner: RunnerState, _: Any = None) -> tuple[RunnerState, dict[str, Any]]:
    """Collect one chunk per environment and store it (warm-up scan body)."""
    key, key_collect = jax.random.split(runner.key)
    rollout, records, chunk = collect_chunk(ctx, runner.train, runner.hparams, runner.rollout, key_collect)
    runner = runner.replace(
        rollout=rollout,
        buffer=replay_add(runner.buffer, chunk),
        key=key,
        env_steps=runner.env_steps + ctx.config.steps_per_round,
    )
    return runner, _round_stats(ctx, records)


def train_round(ctx: Context, runner: RunnerState, _: Any = None) -> tuple[RunnerState, dict[str, Any]]:
    """Collect one chunk round then run ``chunk_len / update_every`` update
    rounds (scan body of ``train_segment``)."""
    runner, stats = collect_round(ctx, runner)
    key, key_update = jax.random.split(runner.key)
    (train, buffer), upd = update_rounds(ctx, runner.hparams, (runner.train, runner.buffer), key_update)
    runner = runner.replace(train=train, buffer=buffer, key=key)
    return runner, {**stats, "updates": upd}


def summarize_segment(ctx: Context, runner: RunnerState, rounds: dict[str, Any]) -> dict[str, jax.Array]:
    """Reduce a segment's per-round outputs to scalars.

    Episode metrics average the episodes finished in the segment (NaN if
    none finished); update metrics average the update rounds; the actor
    loss averages the rounds that updated the actor."""
    episodes = jnp.sum(rounds["episodes"])
    per_episode = lambda s: jnp.where(episodes > 0, jnp.sum(s) / jnp.maximum(episodes, 1.0), jnp.nan)
    upd = rounds["updates"]
    actor_steps = jnp.sum(upd["actor_step"])
    out = {
        "env_steps": runner.env_steps,
        "updates": runner.train.updates,
        "episodes": episodes,
        **{f"return/{t}": per_episode(rounds["return_sum"][t]) for t in ctx.teams},
        **{
            f"benchmark/{t}/{k}": per_episode(rounds["benchmark_sum"][t][k])
            for t in ctx.teams
            for k in ctx.benchmark_keys[t]
        },
        **{k: jnp.mean(v) for k, v in upd.items() if k not in ("loss/actor", "actor_step")},
        "loss/actor": jnp.sum(upd["loss/actor"]) / jnp.maximum(actor_steps, 1.0),
    }
    return out


# -------------------------------------------------------------------- init
def _empty_chunk(ctx: Context) -> Chunk:
    """A zero item with the shapes of one replay entry (no leading axis)."""
    cfg, steps = ctx.config, ctx.config.chunk_len
    per_team = lambda f: {t: f(t) for t in ctx.teams}
    carry = per_team(lambda t: ctx.models[t].initial_carry((), ctx.team_sizes[t]))
    critic = jnp.zeros((ctx.num_agents, 2, cfg.critic_units))
    return Chunk(
        obs=per_team(lambda t: jnp.zeros((steps, ctx.team_sizes[t], ctx.obs_dims[t]))),
        actions=per_team(lambda t: jnp.zeros((steps, ctx.team_sizes[t], ctx.action_dims[t]))),
        rewards=per_team(lambda t: jnp.zeros((steps, ctx.team_sizes[t]))),
        alive=per_team(lambda t: jnp.zeros((steps, ctx.team_sizes[t]), bool)),
        final_obs=per_team(lambda t: jnp.zeros((ctx.team_sizes[t], ctx.obs_dims[t]))),
        terminated=jnp.zeros((steps,), bool),
        truncated=jnp.zeros((steps,), bool),
        actor_carry=carry,
        actor_carry_next=carry,
        critic_carry=critic,
        critic_carry_next=critic,
    )


def init_runner(ctx: Context, key: jax.Array, hparams: HParams | None = None) -> RunnerState:
    """Fresh runner state: networks (targets are copies), optimisers, reset
    environments, zero recurrent states, empty buffer."""
    cfg = ctx.config
    hparams = HParams.from_config(cfg) if hparams is None else hparams
    key, key_env, key_critic, key_actor = jax.random.split(key, 4)
    actor = {
        t: ctx.models[t].init(k, ctx.obs_dims[t], ctx.action_dims[t], ctx.team_sizes[t])
        for t, k in zip(ctx.teams, jax.random.split(key_actor, len(ctx.teams)))
    }
    critic = critic_init(key_critic, ctx.critic_input_dim, cfg.critic_units, ctx.num_agents)
    train = TrainState(
        actor=actor,
        actor_target=jax.tree.map(jnp.copy, actor),
        actor_opt={t: _actor_opt_init(ctx, t, actor[t]) for t in ctx.teams},
        critic=critic,
        critic_target=jax.tree.map(jnp.copy, critic),
        critic_opt=jax.vmap(jax.vmap(ctx.critic_optimizer.init))(critic),
        updates=jnp.int32(0),
        actor_updates=jnp.int32(0),
    )
    obs, env_state = jax.vmap(ctx.env.reset, in_axes=(0, None))(jax.random.split(key_env, cfg.num_envs), ctx.env_params)
    rollout = RolloutState(
        env_state=env_state,
        obs=obs,
        actor_carry={t: ctx.models[t].initial_carry((cfg.num_envs,), ctx.team_sizes[t]) for t in ctx.teams},
        critic_carry=jnp.zeros((cfg.num_envs, ctx.num_agents, 2, cfg.critic_units)),
        episode_return={t: jnp.zeros((cfg.num_envs,)) for t in ctx.teams},
        episode_benchmark={
            t: {k: jnp.zeros((cfg.num_envs, ctx.team_sizes[t])) for k in ctx.benchmark_keys[t]} for t in ctx.teams
        },
    )
    return RunnerState(
        train=train,
        rollout=rollout,
        buffer=replay_init(_empty_chunk(ctx), cfg.buffer_capacity, ctx.num_agents),
        hparams=hparams,
        key=key,
        env_steps=jnp.int32(0),
    )


# -------------------------------------------------------------- evaluation
def evaluate(ctx: Context, actor: dict[str, Tree], key: jax.Array, num_envs: int) -> dict[str, jax.Array]:
    """One episode in ``num_envs`` fresh environments with the deterministic
    policy (no dropout, no noise: ``softmax(ℓ)`` or ``tanh(ℓ)``).

    Returns ``return/<team>`` (team-summed episode return) and
    ``benchmark/<team>/<name>`` (per-agent episode sums), averaged over
    environments (and agents)."""
    cfg = ctx.config
    key_reset, key_steps = jax.random.split(key)
    obs, env_state = jax.vmap(ctx.env.reset, in_axes=(0, None))(jax.random.split(key_reset, num_envs), ctx.env_params)
    carry = {t: ctx.models[t].initial_carry((num_envs,), ctx.team_sizes[t]) for t in ctx.teams}

    def body(state, key_step):
        obs, env_state, carry = state
        alive = jax.vmap(ctx.env.alive)(env_state)
        actions = {}
        new_carry = {}
        for t in ctx.teams:
            new_carry[t], out = ctx.models[t].apply(actor[t], carry[t], obs[t], alive[t], None, False)
            actions[t] = env_action(policy_action(None, out.logits, cfg.action_mode, explore=False), cfg.action_mode)
        obs, env_state, rewards, _, _, info = jax.vmap(ctx.env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(key_step, num_envs), env_state, actions, ctx.env_params
        )
        bench = info.get("benchmark", {})
        out = {
            "return": {t: jnp.sum(rewards[t], -1) for t in ctx.teams},
            "benchmark": {t: {k: jnp.mean(bench[t][k], -1) for k in ctx.benchmark_keys[t]} for t in ctx.teams},
        }
        return (obs, env_state, new_carry), out

    steps = int(ctx.env_params.max_steps)
    _, per_step = jax.lax.scan(body, (obs, env_state, carry), jax.random.split(key_steps, steps))
    episode = jax.tree.map(lambda x: jnp.mean(jnp.sum(x, 0)), per_step)
    return {
        **{f"return/{t}": episode["return"][t] for t in ctx.teams},
        **{f"benchmark/{t}/{k}": episode["benchmark"][t][k] for t in ctx.teams for k in ctx.benchmark_keys[t]},
    }


# ----------------------------------------------------------------- trainer
def make_trainer(config: TD3Config) -> Trainer:
    """Build the pure training functions for ``config`` (validated already)."""
    if not isinstance(config, TD3Config):
        raise TypeError(f"make_trainer: config must be a TD3Config, got {type(config).__name__}")
    ctx = make_context(config)

    def init(key: jax.Array, hparams: HParams | None = None) -> RunnerState:
        return init_runner(ctx, key, hparams)

    def warmup(runner: RunnerState) -> RunnerState:
        runner, _ = jax.lax.scan(functools.partial(collect_round, ctx), runner, None, config.warmup_rounds)
        return runner

    def train_segment(runner: RunnerState) -> tuple[RunnerState, dict[str, jax.Array]]:
        runner, rounds = jax.lax.scan(functools.partial(train_round, ctx), runner, None, config.segment_chunks)
        return runner, summarize_segment(ctx, runner, rounds)

    def train(key: jax.Array, hparams: HParams | None = None):
        runner = warmup(init(key, hparams))
        return jax.lax.scan(lambda r, _: train_segment(r), runner, None, config.num_segments)

    def evaluate_fn(actor: dict[str, Tree], key: jax.Array, num_envs: int | None = None):
        return evaluate(ctx, actor, key, config.eval_envs if num_envs is None else num_envs)

    return Trainer(
        context=ctx, init=init, train_segment=train_segment, train=train, evaluate=evaluate_fn, warmup=warmup
    )


def make_train(config: TD3Config) -> Callable[..., tuple[RunnerState, dict[str, jax.Array]]]:
    """``train(key, hparams=None) -> (runner_state, metrics)``: the whole run as
    one pure, jittable, vmappable function (metrics stacked per segment)."""
    return make_trainer(config).train
