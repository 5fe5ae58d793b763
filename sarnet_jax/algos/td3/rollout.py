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
from sarnet_jax import rollout as rollouts
from sarnet_jax.algos.td3.critic import (
    critic_input,
    critic_step_all,
)
from sarnet_jax.algos.td3.state import ActingCarry, Chunk, Context, HParams, RolloutState, StepRecord, TrainState
from sarnet_jax.evaluate import episode_sums, td3_policy
from sarnet_jax.training.actions import env_action, policy_action

Tree = Any


# ------------------------------------------------------------------- actors
def unroll_actor(
    model: models.Model,
    params: Tree,
    carry: Any,
    obs: jax.Array,
    alive: jax.Array,
    key: jax.Array | None,
    train: bool,
    explore: bool = False,
    foreign: jax.Array | None = None,
) -> tuple[jax.Array, Any]:
    """Run a team actor over ``obs: [T, ..., n, obs_dim]`` from ``carry``.

    Returns ``(logits [T, ..., n, A], carries [T, ...])`` with ``carries[t]``
    the carry after step t. ``key`` may be None when neither ``train`` nor
    ``explore`` (the model's exploration noise, e.g. IC3Net's sampled gate) is set.
    ``foreign: [..., M, H]``: the other teams' hidden states for a model that
    reads them (:func:`sarnet_jax.models.foreign_states` of the stored
    carries), held fixed over the unroll: the original unrolls only the
    team's own agents and feeds the others' stored states at every step."""
    steps = obs.shape[0]
    keys = jax.random.split(key, steps) if key is not None else None

    def body(c, inputs):
        o, a, k = inputs
        c, out = model.apply(params, c, o, a, k, train, explore=explore, **models.foreign_kwargs(foreign))
        return c, (out.logits, c)

    _, (logits, carries) = jax.lax.scan(body, carry, (obs, alive, keys))
    return logits, carries


# ------------------------------------------------------------------- rollout
def _act(
    ctx: Context, train: TrainState, hparams: HParams, _params: None, carry: ActingCarry, obs, alive, key: jax.Array
) -> tuple[ActingCarry, dict[str, jax.Array], tuple[dict[str, jax.Array], ActingCarry]]:
    """The exploring policy (a :data:`sarnet_jax.rollout.ActFn`): every team's
    actor without dropout, with its exploration noise (Gumbel or Gaussian
    actions, IC3Net's sampled gate), and the online critics stepped on the
    executed ``(o_t, a_t)``. ``aux`` is ``(policy actions, carry after the
    step)``: the critics consume the policy actions, and the replay item keeps
    the carry before any reset."""
    cfg = ctx.config
    act_keys = dict(zip(ctx.teams, jax.random.split(key, len(ctx.teams))))
    actor_after, actions = {}, {}
    for team in ctx.teams:
        key_model, key_action = jax.random.split(act_keys[team])
        actor_after[team], out = ctx.models[team].apply(
            train.actor[team],
            carry.actor[team],
            obs[team],
            alive[team],
            key_model,
            False,
            explore=True,
            **models.foreign_kwargs(models.foreign_states(ctx.models, carry.actor, team)),
        )
        actions[team] = policy_action(
            key_action, out.logits, cfg.action_mode, temperature=hparams.gumbel_temperature, noise=hparams.explore_noise
        )
    critic_after = critic_step_all(train.critic, carry.critic, critic_input(obs, actions, ctx.teams))
    after = ActingCarry(actor=actor_after, critic=critic_after)
    env_actions = {t: env_action(actions[t], cfg.action_mode) for t in ctx.teams}
    return after, env_actions, (actions, after)


def fresh_acting_carry(ctx: Context, num_envs: int) -> ActingCarry:
    """Zero actor and critic states for ``num_envs`` environments."""
    return ActingCarry(
        actor={t: ctx.models[t].initial_carry((num_envs,), ctx.team_sizes[t]) for t in ctx.teams},
        critic=jnp.zeros((num_envs, ctx.critic_groups, 2, ctx.config.critic_units)),
    )


def _env_step(
    ctx: Context, train: TrainState, hparams: HParams, rollout: RolloutState, key: jax.Array
) -> tuple[RolloutState, StepRecord]:
    """One vectorised step of all ``E`` environments (scan body): the shared
    :func:`sarnet_jax.rollout.rollout_step` with :func:`_act`; the recurrent
    states of finished episodes restart from zero."""
    act = functools.partial(_act, ctx, train, hparams)
    fresh = fresh_acting_carry(ctx, ctx.config.num_envs)
    new_rollout, tr = rollouts.rollout_step(ctx.env, ctx.env_params, act, None, rollout, key, initial_carry=fresh)
    actions, after = tr.aux
    step, done = tr.step, tr.step.done
    completed = new_rollout.stats.completed
    record = StepRecord(
        obs=tr.obs,
        actions=actions,
        rewards=step.rewards,
        alive=tr.alive,
        next_obs=step.info["final_observation"],
        terminated=step.terminated,
        truncated=step.truncated,
        actor_carry_after=after.actor,
        critic_carry_after=after.critic,
        finished_return={t: jnp.where(done, completed.team_return(t), 0.0) for t in ctx.teams},
        finished_benchmark=jax.tree.map(lambda v: jnp.where(done[:, None], v, 0.0), completed.benchmark),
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
        actor_carry=start.policy_carry.actor,
        actor_carry_next=jax.tree.map(lambda x: x[0], records.actor_carry_after),
        critic_carry=start.policy_carry.critic,
        critic_carry_next=records.critic_carry_after[0],
    )


# -------------------------------------------------------------- evaluation
def evaluate(ctx: Context, actor: dict[str, Tree], key: jax.Array, num_envs: int) -> dict[str, jax.Array]:
    """One episode in ``num_envs`` fresh environments with the deterministic
    policy (no dropout, no noise: ``softmax(ℓ)`` or ``tanh(ℓ)``;
    :func:`sarnet_jax.evaluate.episode_sums` with the run's
    :func:`~sarnet_jax.evaluate.td3_policy`).

    Returns ``return/<team>`` (team-summed episode return) and
    ``benchmark/<team>/<name>`` (per-agent episode sums), averaged over
    environments (and agents)."""
    sums = episode_sums(ctx.env, ctx.env_params, td3_policy(ctx.config), actor, key, num_envs)
    return {
        **{f"return/{t}": jnp.mean(sums.team_return(t)) for t in ctx.teams},
        **{f"benchmark/{t}/{k}": jnp.mean(sums.benchmark[t][k]) for t in ctx.teams for k in ctx.benchmark_keys[t]},
    }
