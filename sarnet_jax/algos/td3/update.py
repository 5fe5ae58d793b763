"""TD3 update rounds: minibatches from replay (:func:`make_batch`), twin-critic
targets and steps, the per-agent (or mean-loss) actor steps, Polyak targets,
and the delayed schedule (:func:`update_rounds`).

Shapes: ``T`` chunk length, ``N`` agents over all teams, ``n`` agents of one
team, ``B`` batch, ``U`` critic width, ``A`` action size.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax import models
from sarnet_jax.algos.td3.critic import (
    agent_critic,
    critic_input,
    critic_unroll_one,
    is_shared_trunk,
    map_critic_vars,
    twin_q_all,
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
    replay_gather,
    replay_sample_indices,
    replay_update_priorities,
)
from sarnet_jax.algos.td3.rollout import unroll_actor
from sarnet_jax.algos.td3.state import Chunk, Context, HParams, TrainState
from sarnet_jax.training.actions import policy_action
from sarnet_jax.training.optim import optimizer_step, polyak

Tree = Any


# -------------------------------------------------------------------- update
def _next_obs(obs: jax.Array, final_obs: jax.Array, valid: jax.Array) -> jax.Array:
    """Next observations ``[T, ...]`` from ``obs: [T, ...]`` and the
    bootstrap observation ``final_obs: [...]``: ``obs[t+1]`` before the
    chunk's last valid step, ``final_obs`` from it on (later steps are masked)."""
    shifted = jnp.concatenate([obs[1:], final_obs[None]], axis=0)
    is_last_or_after = jnp.concatenate([valid[1:], jnp.zeros_like(valid[:1])], axis=0) == 0
    mask = is_last_or_after.reshape(is_last_or_after.shape + (1,) * (obs.ndim - is_last_or_after.ndim))
    return jnp.where(mask, final_obs[None], shifted)


def _global(ctx: Context, per_team: dict[str, jax.Array]) -> jax.Array:
    """Concatenate ``[..., n]`` team arrays into ``[..., N]`` in team order."""
    return jnp.concatenate([per_team[t] for t in ctx.teams], axis=-1)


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
    critic_carry: jax.Array  # [N_b, B, N_c, 2, U] (N_c = N, or 1 for the shared trunk)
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
    """``[N_b, B, N_c, 2, U]`` → the state agent p's critics start from in its
    batch, ``[N, B, 2, U]`` (or ``[N, B, U]`` for one ``twin``); the shared
    trunk's state (``N_c = 1``) stays per batch, ``[N_b, B, 2, U]``."""
    if carry.shape[2] == 1:  # one state group: the shared trunk's (or a one-agent run's)
        out = carry[:, :, 0]
    elif carry.shape[0] == carry.shape[2]:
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
            foreign=models.foreign_states(ctx.models, batch.actor_carry_next, team),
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
    # [T, N_b, B, D]; with a shared batch the target actor ran once, for all agents (and the
    # shared trunk runs once too; per-agent critics each need the batch)
    x_next = critic_input(batch.next_obs, next_actions, ctx.teams)
    if not is_shared_trunk(train.critic_target):
        x_next = _per_agent(x_next, ctx.num_agents)
    h0 = _own_critic_carry(batch.critic_carry_next)  # [N or N_b, B, 2, U]
    q_next = twin_q_all(train.critic_target, h0, x_next)  # [N, 2, T, B]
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
    separate Q1 and Q2 steps); Adam itself is elementwise. The shared trunk's
    variables are clipped per twin, its heads per agent and twin."""
    step = lambda p, g, s: optimizer_step(ctx.critic_optimizer, p, g, s, lr)  # noqa: E731
    return map_critic_vars(step, critic, grads, opt_state, outputs=2)


def _trunk_critic_loss(params, h0, x, y, valid, weights, q_reg):
    """Every agent's twin loss on the shared trunk, summed over agents (each
    head gets its own agent's gradient, the trunk their sum); ``x: [T, N_b, B,
    D]``, ``h0: [N_b, B, 2, U]``, ``y``/``valid``: ``[N, T, B]``, ``weights: [N, B]``."""
    q = twin_q_all(params, h0, x)  # [N, 2, T, B]
    loss, abs_err = jax.vmap(critic_loss, in_axes=(0, 0, 0, 0, None))(q, y, valid, weights, q_reg)
    return jnp.sum(loss), (loss, q, abs_err)


def critic_update(
    ctx: Context, train: TrainState, hparams: HParams, batch: Batch, y: jax.Array
) -> tuple[TrainState, dict[str, jax.Array], jax.Array]:
    """One Adam step of every agent's twin critics; returns the new state,
    metrics and ``|δ|: [N, 2, T, B]``."""
    n = ctx.num_agents
    x = critic_input(batch.obs, batch.actions, ctx.teams)  # [T, N_b, B, D]
    valid = jnp.moveaxis(_per_agent(batch.valid, n), 1, 0)  # [N, T, B]
    weights = _per_agent(batch.weights, n, 0)
    h0 = _own_critic_carry(batch.critic_carry)
    if is_shared_trunk(train.critic):
        grad_fn = jax.value_and_grad(_trunk_critic_loss, has_aux=True)
        (_, (loss, q, abs_err)), grads = grad_fn(train.critic, h0, x, y, valid, weights, hparams.q_reg)
    else:
        x = jnp.moveaxis(_per_agent(x, n), 1, 0)  # [N, T, B, D]
        grad_fn = jax.vmap(jax.value_and_grad(_agent_critic_loss, has_aux=True), in_axes=(0, 0, 0, 0, 0, 0, None))
        (loss, (q, abs_err)), grads = grad_fn(train.critic, h0, x, y, valid, weights, hparams.q_reg)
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
    foreign: jax.Array | None  # [B, M, H] the other teams' stored states, for a model that reads them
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
        foreign=jax.tree.map(
            lambda x: _per_agent(x, total, 0)[sl], models.foreign_states(ctx.models, batch.actor_carry, team)
        ),
        q1=agent_critic(critic, sl, 0),
        q1_carry=_per_agent(_own_critic_carry(batch.critic_carry, twin=0), total, 0)[sl],
        key=jax.random.split(key, n),
    )


def team_actor_logits(ctx: Context, team: str, actor_params: Tree, ab: AgentActorBatch) -> jax.Array:
    """The team actor unrolled (dropout on) over one agent's batch: ``[T, B, n, A]``."""
    key_net, _ = jax.random.split(ab.key)
    logits, _ = unroll_actor(
        ctx.models[team], actor_params, ab.actor_carry, ab.obs[team], ab.alive, key_net, True, foreign=ab.foreign
    )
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


def actor_opt_init(ctx: Context, team: str, params: Tree) -> Tree:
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
    """One actor update of every team (:func:`team_actor_update`) but the
    ``frozen_teams``, whose actors, targets and optimiser states stay as they are."""
    actor, actor_opt, target, losses = dict(train.actor), dict(train.actor_opt), dict(train.actor_target), []
    for team, k in zip(ctx.teams, jax.random.split(key, len(ctx.teams))):
        if team in ctx.config.frozen_teams:
            continue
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
