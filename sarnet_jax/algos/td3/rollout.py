"""TD3 acting: the vectorised environment step with actors and online
critics stepped alongside (:func:`collect_chunk`), the chunk's replay item, and
the deterministic evaluation episode (:func:`evaluate`).

Shapes: ``E`` environments, ``T`` chunk length, ``N`` agents over all teams,
``n`` agents of one team, ``U`` critic width, ``A`` action size.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from sarnet_jax import models
from sarnet_jax.algos.td3.critic import (
    critic_input,
    critic_step_all,
)
from sarnet_jax.algos.td3.state import Chunk, Context, HParams, RolloutState, StepRecord, TrainState
from sarnet_jax.training.actions import env_action, policy_action

Tree = Any


# ------------------------------------------------------------------- helpers
def _select(done: jax.Array, fresh: Tree, old: Tree) -> Tree:
    """Per-environment ``where(done, fresh, old)``; ``done: [E]`` broadcasts
    over trailing axes."""
    return jax.tree.map(lambda f, o: jnp.where(done.reshape(done.shape + (1,) * (o.ndim - 1)), f, o), fresh, old)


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
