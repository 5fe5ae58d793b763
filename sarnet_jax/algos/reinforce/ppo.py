"""PPO as the update of the on-policy trainer (``ReinforceConfig.update="ppo"``).

One update (:func:`ppo_update_step`, the scan body of ``train_segment`` in
place of REINFORCE's :func:`~.train.update_step`):

1. the curriculum epoch, the schedules (:func:`~.train.coefficients`: value
   warm-up, entropy anneal, learning-rate warm-up) as in REINFORCE;
2. roll out ``episodes_per_update`` whole episodes from ``num_envs`` freshly
   reset environments with the current policy, train-time noise on, outside
   any gradient (:func:`collect_rollout`); the rollout is *replayable*: every
   environment draws its policy noise from a key of its own, and each step
   stores its observations, alive mask, action, gate, key, log-probability
   and value (:class:`~.train.StepRecord`);
3. GAE(λ) advantages and value targets with the junction's masks
   (:func:`~.losses.gae_advantages`), then the records are cut into
   ``detach_gap``-step chunks, each with the model carry the rollout had at
   its start (:func:`prepare_batch`, :class:`PPOBatch`);
4. ``ppo_epochs`` passes over the batch, each split into ``num_minibatches``
   minibatches of whole environments (a fresh permutation per pass); per
   minibatch the model re-runs over its chunks from the stored carries, all
   chunks in parallel (:func:`reevaluate`: a ``lax.scan`` of ``detach_gap``
   steps, i.e. truncated backpropagation over ``detach_gap`` steps as in
   REINFORCE), then one optimiser step on the clipped surrogate, clipped
   value error and entropy bonus (:func:`~.losses.ppo_loss`).

Replaying the stored keys and, for IC3Net's learned gate, the stored gate
(``apply(..., gate_action=)``) makes the first re-evaluation reproduce the
rollout's log-probabilities and values: SARNet's dropout masks are redrawn
identically, and the gate's log-probability joins the action's as in
:func:`~.train.act_policy`.

Data parallelism (``env_shards = S > 1``): the update runs once per shard of
``E / S`` environments (:func:`ppo_update_step` maps :func:`ppo_update_shard`
over the shards: ``shard_map`` over ``S`` devices when this process has them,
else ``vmap`` on one). Each shard rolls out with its own keys (the update's
keys folded with the shard index) and draws its own minibatch permutation;
minibatch ``m`` is the union of every shard's minibatch ``m``, its loss
normalised by the whole minibatch (:func:`~.losses.ppo_loss`'s ``axis_name``:
advantage statistics over all shards), and the gradient is the sum of the
shards' (``psum``), so every shard takes the same optimiser step and the
parameters stay replicated. Only the environment-to-minibatch assignment and
the noise differ from the unsharded update, and the numbers depend on ``S``,
not on the devices. The metrics are the means over the shards. On a 2-core
CPU whose cores JAX sees as two devices, two shards run the quickstart's
update 1.82× faster than one (``experiments/results/bench_ppo_shards``).

Shapes: ``T`` episode length, ``K`` episodes per update, ``E`` environments,
``N`` slots, ``O`` observation width, ``G = detach_gap``, ``C = ⌈T / G⌉``
chunks per episode (an episode's last chunk is padded to ``G`` steps with
untrained entries when ``G`` does not divide ``T``), ``M`` minibatches.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.sharding import PartitionSpec

from sarnet_jax.algos.reinforce.losses import PPOLossTerms, ppo_loss
from sarnet_jax.algos.reinforce.rollout import act_policy, episode_mask, policy_terms, rollout_episodes
from sarnet_jax.algos.reinforce.schedules import Coefficients, coefficients
from sarnet_jax.algos.reinforce.state import Context, HParams, RunnerState, StepRecord, curriculum_params
from sarnet_jax.algos.reinforce.train import (
    lambda_returns,
    loss_masks,
    loss_normalizer,
    next_train_state,
    update_metrics,
)
from sarnet_jax.sharding import ENV_SHARD_AXIS, env_shard_mesh
from sarnet_jax.training.optim import optimizer_step

Tree = Any


# ------------------------------------------------------------------ shards
def shard_axis(ctx: Context) -> str | None:
    """The mapped axis the update's collectives reduce over, None unsharded."""
    return ENV_SHARD_AXIS if ctx.config.env_shards > 1 else None


def shard_envs(ctx: Context) -> int:
    """Environments of one shard, ``E / env_shards``."""
    return ctx.config.num_envs // ctx.config.env_shards


def shard_key(ctx: Context, key: jax.Array) -> jax.Array:
    """``key`` folded with this shard's index (unchanged unsharded), so that
    every shard draws its own noise from the update's replicated key."""
    axis = shard_axis(ctx)
    return key if axis is None else jax.random.fold_in(key, jax.lax.axis_index(axis))


def shard_sum(ctx: Context, tree: Tree) -> Tree:
    """``tree`` summed over the shards (unchanged unsharded)."""
    axis = shard_axis(ctx)
    return tree if axis is None else jax.lax.psum(tree, axis)


def shard_mean(ctx: Context, tree: Tree) -> Tree:
    """``tree`` averaged over the shards (unchanged unsharded)."""
    axis = shard_axis(ctx)
    return tree if axis is None else jax.lax.pmean(tree, axis)


# ------------------------------------------------------------------- rollout
def act_replayable(ctx: Context, params: Tree, carry: Any, obs: jax.Array, alive: jax.Array, keys: jax.Array):
    """:func:`~.train.act_policy` (train-time noise on, sampled actions) for
    ``obs: [E, N, O]`` with one key per environment (``keys: key[E]``), so
    that the noise of an environment does not depend on the batch it is in."""
    act = functools.partial(act_policy, ctx, True, False, params)
    return jax.vmap(act)(carry, obs, alive, keys)


def evaluate_actions(
    ctx: Context,
    params: Tree,
    carry: Any,
    obs: jax.Array,
    alive: jax.Array,
    key: jax.Array,
    action: jax.Array,
    gate: jax.Array | None,
) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
    """The policy at a stored step of one environment: ``obs: [N, O]``,
    ``alive: bool[N]``, the step's policy ``key``, the stored ``action:
    int32[N]`` and ``gate: [N]``.

    The model's noise comes from the same half of ``key`` as in
    :func:`~.train.act_policy`; a learned IC3Net gate replays ``gate``.
    Returns ``(carry, log_prob [N], value [N], entropy [N])``, log-probability
    and entropy summed over the action and gate heads."""
    key_model, _ = jax.random.split(key)
    gate_action = gate if ctx.replays_gate else None
    carry, out = ctx.model.apply(params, carry, obs, alive, key_model, True, gate_action=gate_action)
    log_prob, entropy = policy_terms(out, action)
    return carry, log_prob, out.value, entropy


def collect_rollout(ctx: Context, params: Tree, env_params: Any, key: jax.Array) -> StepRecord:
    """One update's replayable rollout with ``params`` (no gradient flows
    through it) in this shard's environments: records ``[K·T, E / S, ...]`` with ``obs``, ``act_key`` and the
    per-step start ``carry`` stored (:func:`~.train.rollout_step`)."""
    act = functools.partial(act_replayable, ctx)
    params = jax.lax.stop_gradient(params)
    return rollout_episodes(
        ctx, act, params, env_params, key, shard_envs(ctx), ctx.config.episodes_per_update, replayable=True
    )


# --------------------------------------------------------------------- batch
@struct.dataclass
class PPOBatch:
    """One update's rollout in chunks: step fields ``[G, K·C, E, ...]`` (step
    within the chunk, chunk, environment), chunk fields ``[K·C, E, ...]``.

    - ``obs``: ``[G, K·C, E, N, O]``; ``alive``: ``bool[..., N]`` the pre-step
      alive mask the model saw; ``action``: ``int32[..., N]``; ``gate``:
      ``[..., N]`` the gate chosen (IC3Net) or None; ``act_key``: ``key[G, K·C, E]``;
    - ``log_prob``, ``value``: ``[..., N]`` the rollout's (π_old, V_old);
    - ``advantage``, ``target``: ``[..., N]`` GAE advantages, value targets;
    - ``mask``, ``entropy_mask``: ``float[..., N]`` trained entries of the
      loss and of the entropy bonus (0 on padding steps);
    - ``start_carry``: the model carry at each chunk start, leaves ``[K·C, E, N, ...]``.
    """

    obs: jax.Array
    alive: jax.Array
    action: jax.Array
    gate: jax.Array | None
    act_key: jax.Array
    log_prob: jax.Array
    value: jax.Array
    advantage: jax.Array
    target: jax.Array
    mask: jax.Array
    entropy_mask: jax.Array
    start_carry: Any


def to_chunks(x: jax.Array, episode_len: int, gap: int) -> jax.Array:
    """``[K·T, E, ...] → [G, K·C, E, ...]``: each episode cut into ``C =
    ⌈T / G⌉`` chunks of ``G = gap`` steps; a short last chunk is padded by
    repeating the episode's last step (padding is masked out by the caller).
    Works on typed key arrays too."""
    num_chunks = math.ceil(episode_len / gap)
    pad = num_chunks * gap - episode_len
    x = x.reshape((-1, episode_len) + x.shape[1:])  # [K, T, E, ...]
    if pad:
        x = jnp.concatenate([x, jnp.repeat(x[:, -1:], pad, axis=1)], axis=1)
    x = x.reshape((x.shape[0], num_chunks, gap) + x.shape[2:])  # [K, C, G, E, ...]
    x = jnp.moveaxis(x, 2, 0)  # [G, K, C, E, ...]
    return x.reshape((gap, -1) + x.shape[3:])


def prepare_batch(ctx: Context, records: StepRecord, hparams: HParams) -> PPOBatch:
    """GAE and masks of one update's replayable ``records [K·T, E, ...]``, in
    chunks (:class:`PPOBatch`).

    The loss mask (``loss_mask``: the post- or pre-step alive mask) selects
    the trained entries and the values the λ-returns bootstrap from; the
    entropy mask follows ``entropy_mask``, as in REINFORCE's
    :func:`~.train.records_loss`."""
    cfg = ctx.config
    gap, episode_len = cfg.detach_gap, ctx.episode_len
    steps, num_envs = records.reward.shape[:2]
    em = episode_mask(episode_len, steps // episode_len, num_envs)
    mask, entropy_mask = loss_masks(cfg, records)
    advantage, target = lambda_returns(records, records.value, em, mask, hparams)
    chunks = functools.partial(to_chunks, episode_len=episode_len, gap=gap)
    # [G, K·C, 1, 1]: 1 on the real steps, 0 on the padding of each episode's last chunk
    real = _real_steps(episode_len, gap, steps // episode_len)[:, :, None, None]
    return PPOBatch(
        obs=chunks(records.obs),
        alive=chunks(records.alive),
        action=chunks(records.action),
        gate=None if records.gate is None else chunks(records.gate),
        act_key=chunks(records.act_key),
        log_prob=chunks(records.log_prob),
        value=chunks(records.value),
        advantage=chunks(advantage),
        target=chunks(target),
        mask=chunks(mask) * real,
        entropy_mask=chunks(entropy_mask) * real,
        start_carry=jax.tree.map(lambda x: chunks(x)[0], records.carry),
    )


def _real_steps(episode_len: int, gap: int, num_episodes: int) -> jax.Array:
    """``float[G, K·C]``: 1 where chunk step ``g`` of chunk ``c`` is a step of
    the episode (``c·G + g < T``), 0 on the padding (chunks are episode-major,
    as :func:`to_chunks` lays them out)."""
    num_chunks = math.ceil(episode_len / gap)
    step = jnp.arange(gap)[:, None] + gap * jnp.arange(num_chunks)[None, :]  # [G, C]
    return jnp.tile((step < episode_len).astype(jnp.float32), (1, num_episodes))


def select_envs(batch: PPOBatch, envs: jax.Array) -> PPOBatch:
    """The minibatch of environments ``envs: int32[E']`` (step fields on axis
    2, chunk-start carries on axis 1)."""
    steps = jax.tree.map(lambda x: x[:, :, envs], batch.replace(start_carry=None))
    return steps.replace(start_carry=jax.tree.map(lambda x: x[:, envs], batch.start_carry))


# ------------------------------------------------------------ re-evaluation
@struct.dataclass
class ReplayInputs:
    """One chunk step of every chunk of a minibatch, rows ``R = K·C·E'``."""

    obs: jax.Array  # [R, N, O]
    alive: jax.Array  # bool[R, N]
    action: jax.Array  # int32[R, N]
    gate: jax.Array | None  # [R, N]
    act_key: jax.Array  # key[R]


@struct.dataclass
class ReplayCarry:
    """Scan carry of :func:`replay_step`: the model carry of every chunk, leaves ``[R, N, ...]``."""

    model_carry: Any


@struct.dataclass
class ReplayOutputs:
    """What :func:`replay_step` returns per step, each ``[R, N]``."""

    log_prob: jax.Array
    value: jax.Array
    entropy: jax.Array


def replay_step(ctx: Context, params: Tree, carry: ReplayCarry, xs: ReplayInputs) -> tuple[ReplayCarry, ReplayOutputs]:
    """One step of every chunk (scan body of :func:`reevaluate`)."""
    evaluate = jax.vmap(functools.partial(evaluate_actions, ctx, params))
    model_carry, log_prob, value, entropy = evaluate(
        carry.model_carry, xs.obs, xs.alive, xs.act_key, xs.action, xs.gate
    )
    return ReplayCarry(model_carry=model_carry), ReplayOutputs(log_prob=log_prob, value=value, entropy=entropy)


def reevaluate(ctx: Context, params: Tree, batch: PPOBatch) -> ReplayOutputs:
    """Re-run the policy with ``params`` over a (mini)batch's chunks, each
    from its stored start carry, all chunks in parallel: a ``lax.scan`` over
    the ``G`` chunk steps. Gradients flow ``G`` steps back at most (the
    start carries are constants), as REINFORCE's detach every ``detach_gap``.

    Returns log π_new of the stored actions (and gates), values and
    entropies, each ``[G, K·C, E', N]`` like ``batch.log_prob``."""
    gap, num_chunks, num_envs = batch.action.shape[:3]
    rows = lambda x: x.reshape((gap, num_chunks * num_envs) + x.shape[3:])
    xs = ReplayInputs(
        obs=rows(batch.obs),
        alive=rows(batch.alive),
        action=rows(batch.action),
        gate=None if batch.gate is None else rows(batch.gate),
        act_key=rows(batch.act_key),
    )
    start = ReplayCarry(
        model_carry=jax.tree.map(
            lambda x: jax.lax.stop_gradient(x.reshape((num_chunks * num_envs,) + x.shape[2:])), batch.start_carry
        )
    )
    _, out = jax.lax.scan(functools.partial(replay_step, ctx, params), start, xs)
    return jax.tree.map(lambda x: x.reshape((gap, num_chunks, num_envs) + x.shape[2:]), out)


# ---------------------------------------------------------------- the loss
def minibatch_loss(
    ctx: Context, params: Tree, hparams: HParams, coeffs: Coefficients, batch: PPOBatch
) -> tuple[jax.Array, PPOLossTerms]:
    """PPO's loss of one minibatch (:func:`~.losses.ppo_loss` over the
    re-evaluated policy), differentiable in ``params``; the summed loss is
    divided by the minibatch's env steps (``normalizer="steps"``) or its
    trained entries (``"alive"``), over all shards: sharded, the loss is this
    shard's share of the whole minibatch's."""
    cfg = ctx.config
    axis = shard_axis(ctx)
    new = reevaluate(ctx, params, batch)
    # the whole minibatch's env steps: K·T per environment (the chunks' padding excluded)
    env_steps = cfg.episodes_per_update * ctx.episode_len * batch.action.shape[2] * cfg.env_shards
    normalizer = loss_normalizer(cfg, batch.mask, env_steps, axis)
    terms = ppo_loss(
        new.log_prob,
        batch.log_prob,
        new.value,
        batch.value,
        batch.advantage,
        batch.target,
        batch.mask,
        new.entropy,
        hparams.clip_eps,
        hparams.value_clip_eps,
        hparams.value_coeff,
        coeffs.entropy,
        normalizer,
        policy_coeff=coeffs.policy,
        entropy_mask=batch.entropy_mask,
        normalize_advantages=cfg.normalize_advantages,
        axis_name=axis,
    )
    return terms.loss, terms


# ---------------------------------------------------- epochs and minibatches
@struct.dataclass
class OptCarry:
    """Scan carry of the epoch and minibatch loops."""

    params: Tree
    opt_state: Tree
    key: jax.Array


@struct.dataclass
class MinibatchMetrics:
    """Per-minibatch diagnostics (stacked ``[ppo_epochs, M]``)."""

    terms: PPOLossTerms
    grad_norm: jax.Array


def minibatch_step(
    ctx: Context,
    hparams: HParams,
    coeffs: Coefficients,
    batch: PPOBatch,
    carry: OptCarry,
    envs: jax.Array,
) -> tuple[OptCarry, MinibatchMetrics]:
    """One optimiser step on the minibatch of environments ``envs: int32[E / (S·M)]``
    of this shard (scan body of :func:`epoch_step`); sharded, the gradient and
    the loss terms are summed over the shards first."""
    loss_fn = functools.partial(minibatch_loss, ctx, hparams=hparams, coeffs=coeffs, batch=select_envs(batch, envs))
    (_, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(carry.params)
    grads = shard_sum(ctx, grads)  # unchanged unsharded
    # sharded, the loss terms are this shard's share; the means are over all shards already
    terms = terms.replace(
        **shard_sum(ctx, {"loss": terms.loss, "policy_loss": terms.policy_loss, "value_loss": terms.value_loss})
    )
    params, opt_state = optimizer_step(ctx.optimizer, carry.params, grads, carry.opt_state, coeffs.learning_rate)
    grad_norm = optax.global_norm(grads)
    return carry.replace(params=params, opt_state=opt_state), MinibatchMetrics(terms=terms, grad_norm=grad_norm)


def epoch_step(
    ctx: Context, hparams: HParams, coeffs: Coefficients, batch: PPOBatch, carry: OptCarry, _: Any = None
) -> tuple[OptCarry, MinibatchMetrics]:
    """One pass over the batch: a fresh permutation of the (shard's)
    environments cut into ``num_minibatches`` minibatches, one optimiser step
    each (scan body)."""
    cfg = ctx.config
    key, key_perm = jax.random.split(carry.key)
    order = jax.random.permutation(shard_key(ctx, key_perm), shard_envs(ctx)).reshape(cfg.num_minibatches, -1)
    body = functools.partial(minibatch_step, ctx, hparams, coeffs, batch)
    carry, metrics = jax.lax.scan(body, carry.replace(key=key), order)
    return carry, metrics


def ppo_update_step(ctx: Context, runner: RunnerState, _: Any = None) -> tuple[RunnerState, dict[str, jax.Array]]:
    """One PPO update (scan body of ``train_segment``): :func:`ppo_update_shard`,
    mapped over the ``env_shards`` shards when there are several (``shard_map``
    over that many devices of this process when it has them, else ``vmap``;
    the runner state is the same on every shard before and after)."""
    num_shards = ctx.config.env_shards
    if num_shards == 1:
        return ppo_update_shard(ctx, runner)
    update = functools.partial(ppo_update_shard, ctx)
    mesh = env_shard_mesh(num_shards)
    if mesh is not None:
        # check_vma off: the rollout's zero initial carries are replicated and
        # its outputs per shard, which the checker would have cast at every
        # scan; that the outputs are the same on every shard is tested instead
        # (tests/algos/test_ppo_shards.py, on the vmapped shards)
        return jax.shard_map(update, mesh=mesh, in_specs=PartitionSpec(), out_specs=PartitionSpec(), check_vma=False)(
            runner
        )
    stacked = jax.vmap(update, in_axes=None, out_axes=0, axis_name=ENV_SHARD_AXIS, axis_size=num_shards)(runner)
    return jax.tree.map(lambda x: x[0], stacked)


def ppo_update_shard(ctx: Context, runner: RunnerState) -> tuple[RunnerState, dict[str, jax.Array]]:
    """One PPO update of one shard's environments (all of them unsharded):
    rollout, GAE, then ``ppo_epochs × num_minibatches`` optimiser steps.
    ``runner.key`` splits into ``(next key, rollout key, epochs key)``.
    Metrics: REINFORCE's keys (losses, entropy, advantage and gradient norm
    averaged over the minibatches, and over the shards) plus
    ``ppo/approx_kl``, ``ppo/clip_fraction`` and ``ppo/value_clip_fraction``."""
    cfg = ctx.config
    train = runner.train
    key, key_roll, key_epochs = jax.random.split(runner.key, 3)
    env_params = curriculum_params(ctx, train.updates)
    coeffs = coefficients(cfg, runner.hparams, train.updates, train.log_entropy_coeff)
    records = collect_rollout(ctx, train.params, env_params, shard_key(ctx, key_roll))
    batch = prepare_batch(ctx, records, runner.hparams)
    start = OptCarry(params=train.params, opt_state=train.opt_state, key=key_epochs)
    body = functools.partial(epoch_step, ctx, runner.hparams, coeffs, batch)
    done, per_minibatch = jax.lax.scan(body, start, None, cfg.ppo_epochs)
    terms = jax.tree.map(jnp.mean, per_minibatch.terms)
    metrics = {
        **update_metrics(ctx, records, terms, jnp.mean(per_minibatch.grad_norm), coeffs, env_params),
        "ppo/approx_kl": terms.approx_kl,
        "ppo/clip_fraction": terms.clip_fraction,
        "ppo/value_clip_fraction": terms.value_clip_fraction,
    }
    metrics = shard_mean(ctx, metrics)
    runner = runner.replace(
        train=next_train_state(ctx, runner, done.params, done.opt_state, terms.entropy),
        key=key,
        env_steps=runner.env_steps + ctx.steps_per_update,
    )
    return runner, metrics


__all__ = [
    "ENV_SHARD_AXIS",
    "MinibatchMetrics",
    "OptCarry",
    "PPOBatch",
    "ReplayCarry",
    "ReplayInputs",
    "ReplayOutputs",
    "act_replayable",
    "collect_rollout",
    "epoch_step",
    "evaluate_actions",
    "minibatch_loss",
    "minibatch_step",
    "ppo_update_shard",
    "ppo_update_step",
    "prepare_batch",
    "reevaluate",
    "select_envs",
    "shard_axis",
    "shard_envs",
    "shard_key",
    "shard_mean",
    "shard_sum",
    "to_chunks",
]
