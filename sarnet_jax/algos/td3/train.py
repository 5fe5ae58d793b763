"""The TD3 training program: rollout, replay, updates, all inside one jit.

Layout of one *chunk round* (a ``lax.scan`` step of :func:`Trainer.train_segment`):

1. collect ``chunk_len`` vectorised steps from ``num_envs`` environments
   (:func:`~sarnet_jax.algos.td3.rollout.collect_chunk`), stepping the
   actors and the online critics' GRU states alongside;
2. write one replay item per environment (:func:`~sarnet_jax.algos.td3.replay.replay_add`);
3. run ``chunk_len / update_every`` update rounds
   (:func:`~sarnet_jax.algos.td3.update.update_rounds`).

The package's modules: ``state`` (hyperparameters, runner state, static
context), ``rollout`` (acting and evaluation), ``update`` (minibatches, critic
and actor steps), ``replay``, ``critic``, ``losses``; this module holds the
chunk rounds, the initial state and :func:`make_trainer`.

Shapes: ``E`` environments, ``T`` chunk length, ``N`` agents over all teams,
``n`` agents of one team, ``B`` batch, ``U`` critic width, ``A`` action size.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp

from sarnet_jax import rollout as rollouts
from sarnet_jax.algos.td3.config import TD3Config
from sarnet_jax.algos.td3.critic import critic_init, map_critic_vars
from sarnet_jax.algos.td3.replay import (
    replay_add,
    replay_init,
)
from sarnet_jax.algos.td3.rollout import collect_chunk, evaluate, fresh_acting_carry
from sarnet_jax.algos.td3.state import (
    Chunk,
    Context,
    HParams,
    RunnerState,
    StepRecord,
    TrainState,
    make_context,
)
from sarnet_jax.algos.td3.update import actor_opt_init, update_rounds
from sarnet_jax.training.trainer import Trainer

Tree = Any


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
    critic = jnp.zeros((ctx.critic_groups, 2, cfg.critic_units))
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
    critic = critic_init(key_critic, ctx.critic_input_dim, cfg.critic_units, ctx.num_agents, cfg.critic_arch)
    train = TrainState(
        actor=actor,
        actor_target=jax.tree.map(jnp.copy, actor),
        actor_opt={t: actor_opt_init(ctx, t, actor[t]) for t in ctx.teams},
        critic=critic,
        critic_target=jax.tree.map(jnp.copy, critic),
        critic_opt=map_critic_vars(ctx.critic_optimizer.init, critic),
        updates=jnp.int32(0),
        actor_updates=jnp.int32(0),
    )
    rollout = rollouts.start(ctx.env, ctx.env_params, key_env, cfg.num_envs, fresh_acting_carry(ctx, cfg.num_envs))
    return RunnerState(
        train=train,
        rollout=rollout,
        buffer=replay_init(_empty_chunk(ctx), cfg.buffer_capacity, ctx.num_agents),
        hparams=hparams,
        key=key,
        env_steps=jnp.int32(0),
    )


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
