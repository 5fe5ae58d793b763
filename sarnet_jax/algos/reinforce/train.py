"""The on-policy training program: rollout, returns, loss and update in one jit.

One REINFORCE update (:func:`update_step`, the scan body of ``train_segment``;
PPO's update, :func:`~.ppo.ppo_update_step`, shares the rollout, schedules and
metrics):

1. set the curriculum epoch ``updates // updates_per_epoch`` in the env params;
2. inside ``jax.value_and_grad``, roll out ``episodes_per_update`` whole
   episodes from ``num_envs`` freshly reset environments in lockstep
   (:func:`~.rollout.rollout_episode`, a ``lax.scan`` of :func:`~.rollout.rollout_step`), sampling
   actions (and IC3Net's gate) from the current policy with its train-time
   noise on; the model carry starts at zero and is detached every
   ``detach_gap`` steps;
3. returns backwards over the episodes (:func:`~.losses.discounted_returns`),
   advantage ``R − stop_gradient(V)``, the masked REINFORCE + value loss
   (:func:`~.losses.reinforce_loss`), one optimiser step.

The loss is differentiated through the rollout's own forward pass instead of
re-running the model over stored observations: the environment's integer
state carries no tangents, so the backward pass only touches the model, and
the update skips a second forward pass (measured in
``experiments/bench_reinforce.py``). The log-probabilities trained are thus
exactly those the actions were sampled with.

Environments without the traffic junction's ``info`` keys (the particle
environments) run too: every slot is alive, none completes, and the episode
metrics are returns instead of successes (:func:`~.rollout.episode_stats`).

The package's modules: ``state`` (hyperparameters, runner state, static
context, curriculum), ``rollout`` (policy steps, rollouts, evaluation),
``schedules`` (annealed and adaptive coefficients), ``losses``, ``ppo``;
this module holds the update, the initial state and the segment summary.

Shapes: ``T`` episode length, ``K`` episodes per update, ``E`` environments,
``N`` car slots (agents), ``O`` observation width.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax

from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.algos.reinforce.losses import (
    LossTerms,
    discounted_returns,
    gae_advantages,
    imitation_loss,
    reinforce_loss,
    teacher_label_weights,
    total,
    value_regression,
)
from sarnet_jax.algos.reinforce.rollout import act_mc_control, act_policy, episode_mask, episode_stats, rollout_episodes
from sarnet_jax.algos.reinforce.schedules import (
    Coefficients,
    coefficients,
    initial_log_entropy_coeff,
    next_log_entropy_coeff,
)
from sarnet_jax.algos.reinforce.state import Context, HParams, RunnerState, StepRecord, TrainState, curriculum_params
from sarnet_jax.training.optim import optimizer_step

Tree = Any


# -------------------------------------------------------------------- update
def loss_masks(config: ReinforceConfig, records: StepRecord) -> tuple[jax.Array, jax.Array]:
    """``(mask, entropy_mask)``, float ``[K·T, E, N]``: the trained entries —
    the post-step (``loss_mask="post"``) or pre-step (``"pre"``) alive mask —
    and the entries whose entropy earns the bonus (``entropy_mask="pre"``: the
    pre-step alive mask; ``"loss"``: the loss mask). REINFORCE and PPO."""
    mask = (records.next_alive if config.loss_mask == "post" else records.alive).astype(jnp.float32)
    entropy_mask = records.alive.astype(jnp.float32) if config.entropy_mask == "pre" else mask
    return mask, entropy_mask


def loss_normalizer(
    config: ReinforceConfig, mask: jax.Array, env_steps: int, axis_name: str | None = None
) -> jax.Array:
    """The divisor of a summed loss: the ``env_steps`` the loss covers
    (``normalizer="steps"``, IC3Net) or the number of trained entries
    (``"alive"``, a mean; at least 1; over all shards of ``axis_name`` when
    given). REINFORCE and PPO."""
    if config.normalizer == "steps":
        return jnp.float32(env_steps)
    return jnp.maximum(total(mask, axis_name), 1.0)


def lambda_returns(
    records: StepRecord, values: jax.Array, em: jax.Array, mask: jax.Array, hparams: HParams
) -> tuple[jax.Array, jax.Array]:
    """``(advantages, targets)`` ``[K·T, E, N]`` of :func:`~.losses.gae_advantages`
    on the records' scaled rewards and exits, ``values`` bootstrapping where
    ``mask`` trains them (γ, λ = ``gae_lambda``, ``mean_ratio`` from
    ``hparams``; ``em``: the episode mask). PPO's GAE (``values`` = V) and
    Monte-Carlo control's Q(λ) targets (``values`` = the recorded state values)."""
    return gae_advantages(
        hparams.reward_scale * records.reward,
        values,
        em,
        records.completed,
        mask,
        hparams.gamma,
        hparams.gae_lambda,
        hparams.mean_ratio,
    )


def value_targets(records: StepRecord, em: jax.Array, mask: jax.Array, hparams: HParams) -> jax.Array:
    """``[K·T, E, N]`` what the value head regresses on: the discounted returns
    (REINFORCE's, Monte-Carlo control without a bootstrap) or, with the
    recorded state values of Monte-Carlo control (``records.bootstrap``),
    their λ-returns (λ = ``gae_lambda``), each slot's own value bootstrapping
    both return streams where it is trained; the streams mix by
    ``hparams.mean_ratio``."""
    if records.bootstrap is None:
        return discounted_returns(
            hparams.reward_scale * records.reward, em, records.completed, hparams.gamma, hparams.mean_ratio
        )
    _, returns = lambda_returns(records, records.bootstrap, em, mask, hparams)
    return returns


def records_loss(
    config: ReinforceConfig,
    records: StepRecord,
    hparams: HParams,
    episode_len: int,
    coeffs: Coefficients | None = None,
) -> tuple[LossTerms, jax.Array, jax.Array]:
    """The REINFORCE loss of one update's records ``[K·T, E, N]`` (whole
    episodes of ``episode_len`` steps back to back on the time axis).

    Returns ``(terms, returns [K·T, E, N], mask [K·T, E, N])``: the returns
    restart at every episode end and are cut at a slot's exit; the mask is
    the post-step (``loss_mask="post"``) or pre-step (``"pre"``) alive mask;
    the summed loss is divided by the env steps ``K·T·E`` (``normalizer=
    "steps"``) or the number of trained entries (``"alive"``). ``coeffs``
    (default: the schedules at update 0 — no warm-up or anneal in effect when
    none is configured) weighs the policy, entropy and imitation terms; with
    a teacher (``records.teacher_log_prob``) the loss adds ``coeffs.imitation
    ·`` :func:`~.losses.imitation_loss` over the cars that acted (the pre-step
    alive mask, whatever ``loss_mask``: a dead slot's action is ignored), the
    teacher's brakes weighted by ``hparams.imitation_brake_weight``."""
    coeffs = coefficients(config, hparams, 0) if coeffs is None else coeffs
    steps, num_envs = records.reward.shape[:2]
    em = episode_mask(episode_len, steps // episode_len, num_envs)
    mask, entropy_mask = loss_masks(config, records)
    returns = value_targets(records, em, mask, hparams)
    normalizer = loss_normalizer(config, mask, steps * num_envs)
    terms = reinforce_loss(
        records.log_prob,
        records.value,
        returns,
        mask,
        records.entropy,
        hparams.value_coeff,
        coeffs.entropy,
        normalizer,
        policy_coeff=coeffs.policy,
        entropy_mask=entropy_mask,
        normalize_advantages=config.normalize_advantages,
    )
    if records.gate_value is not None:
        # Monte-Carlo control's second head: IC3Net's gate values, regressed on the team's
        # targets (gate_target="team") or on the action's
        gate_returns = returns
        if config.gate_target == "team":
            gate_returns = value_targets(records, em, mask, hparams.replace(mean_ratio=jnp.float32(1.0)))
        gate_l = value_regression(records.gate_value, gate_returns, mask) / normalizer
        terms = terms.replace(loss=terms.loss + hparams.value_coeff * gate_l, value_loss=terms.value_loss + gate_l)
    if records.teacher_log_prob is not None:
        # a teacher's labels at the visited states (``teacher``; privileged, centralised training only)
        # brakes weighted by ``imitation_brake_weight`` against GAS (1: the plain mean)
        weights = teacher_label_weights(records.teacher_action, records.alive, hparams.imitation_brake_weight)
        imitation = imitation_loss(records.teacher_log_prob, weights)
        terms = terms.replace(loss=terms.loss + coeffs.imitation * imitation, imitation_loss=imitation)
    return terms, returns, mask


def update_loss(
    ctx: Context, params: Tree, hparams: HParams, coeffs: Coefficients, env_params: Any, key: jax.Array
) -> tuple[jax.Array, tuple[LossTerms, StepRecord]]:
    """Roll out one update's episodes with ``params`` and return the REINFORCE
    loss (differentiable in ``params``) with its terms and the records."""
    cfg = ctx.config
    if cfg.update == "mc_control":
        # with a teacher, DAgger's β rides along (0 unless ``teacher_mix``: the learner drives)
        mix = {} if ctx.teacher is None else {"teacher_mix": coeffs.teacher_mix}
        act = functools.partial(act_mc_control, ctx, coeffs.q_temperature, coeffs.explore_eps, **mix)
    else:
        act = functools.partial(act_policy, ctx, True, False)
    records = rollout_episodes(ctx, act, params, env_params, key, cfg.num_envs, cfg.episodes_per_update)
    terms, _, _ = records_loss(cfg, records, hparams, ctx.episode_len, coeffs)
    return terms.loss, (terms, records)


def update_step(ctx: Context, runner: RunnerState, _: Any = None) -> tuple[RunnerState, dict[str, jax.Array]]:
    """One on-policy update (scan body of ``train_segment``)."""
    train = runner.train
    key, key_roll = jax.random.split(runner.key)
    env_params = curriculum_params(ctx, train.updates)
    coeffs = coefficients(ctx.config, runner.hparams, train.updates, train.log_entropy_coeff)
    (_, (terms, records)), grads = jax.value_and_grad(functools.partial(update_loss, ctx), has_aux=True)(
        train.params, runner.hparams, coeffs, env_params, key_roll
    )
    params, opt_state = optimizer_step(ctx.optimizer, train.params, grads, train.opt_state, coeffs.learning_rate)
    grad_norm = optax.global_norm(grads)
    metrics = update_metrics(ctx, records, terms, grad_norm, coeffs, env_params)
    runner = runner.replace(
        train=next_train_state(ctx, runner, params, opt_state, terms.entropy),
        key=key,
        env_steps=runner.env_steps + ctx.steps_per_update,
    )
    return runner, metrics


def update_metrics(
    ctx: Context, records: StepRecord, terms: Any, grad_norm: jax.Array, coeffs: Coefficients, env_params: Any
) -> dict[str, jax.Array]:
    """The scalars every update reports (REINFORCE, PPO, Monte-Carlo control):
    the training episodes' statistics, the loss terms, the gradient norm, the
    scheduled coefficients, the add rate and IC3Net's talk rate; with a
    teacher, the imitation term and weight, the share of alive car-steps whose
    action was the teacher's (``teacher/agreement``), that share where the
    teacher's action was not 0 (``teacher/recall``: on the junction, its brakes)
    and the share of those (``teacher/brakes``), all over the car-steps the
    learner drove; with Monte-Carlo control also DAgger's β
    (``coeff/teacher_mix``) and the share of car-steps the teacher drove
    (``teacher/driven``)."""
    metrics = {
        **{f"train/{k}": v for k, v in episode_stats(records, ctx.episode_len).items()},
        "loss/total": terms.loss,
        "loss/policy": terms.policy_loss,
        "loss/value": terms.value_loss,
        "entropy": terms.entropy,
        "advantage": terms.mean_advantage,
        "grad_norm": grad_norm,
        "coeff/entropy": coeffs.entropy,
        "coeff/learning_rate": coeffs.learning_rate,
        "coeff/explore_eps": coeffs.explore_eps,
        "coeff/q_temperature": coeffs.q_temperature,
        "add_rate": env_params.add_rate() if hasattr(env_params, "add_rate") else jnp.float32(jnp.nan),
    }
    if records.teacher_action is not None:
        alive = records.alive.astype(jnp.float32)
        if records.teacher_driven is not None:
            # agreement and recall of the learner's own choices: the teacher's steps agree trivially
            driven = records.teacher_driven.astype(jnp.float32) * alive
            metrics["coeff/teacher_mix"] = coeffs.teacher_mix
            metrics["teacher/driven"] = jnp.sum(driven) / jnp.maximum(jnp.sum(alive), 1.0)
            alive = alive - driven
        agree = (records.action == records.teacher_action).astype(jnp.float32) * alive
        taught = alive * (records.teacher_action != 0)
        metrics["coeff/imitation"] = coeffs.imitation
        metrics["loss/imitation"] = terms.imitation_loss
        # how often the acting policy took the teacher's action, and where the teacher left action 0 (GAS)
        metrics["teacher/agreement"] = jnp.sum(agree) / jnp.maximum(jnp.sum(alive), 1.0)
        metrics["teacher/recall"] = jnp.sum(agree * taught) / jnp.maximum(jnp.sum(taught), 1.0)
        metrics["teacher/brakes"] = jnp.sum(taught) / jnp.maximum(jnp.sum(alive), 1.0)
    if records.gate is not None:
        alive = records.alive.astype(jnp.float32)
        metrics["comm_rate"] = jnp.sum(records.gate * alive) / jnp.maximum(jnp.sum(alive), 1.0)
    return metrics


def next_train_state(
    ctx: Context, runner: RunnerState, params: Tree, opt_state: Tree, entropy: jax.Array
) -> TrainState:
    """The train state after one update (REINFORCE or PPO): new parameters
    and optimiser state, one more update, the adapted entropy weight."""
    train = runner.train
    return TrainState(
        params=params,
        opt_state=opt_state,
        updates=train.updates + 1,
        log_entropy_coeff=next_log_entropy_coeff(ctx.config, runner.hparams, train.log_entropy_coeff, entropy),
    )


# --------------------------------------------------------------------- init
def init_runner(ctx: Context, key: jax.Array, hparams: HParams | None = None) -> RunnerState:
    """Fresh runner state: policy parameters, optimiser state, counters."""
    hparams = HParams.from_config(ctx.config) if hparams is None else hparams
    key, key_model = jax.random.split(key)
    params = ctx.model.init(key_model, ctx.obs_dim, ctx.num_actions, ctx.num_agents)
    train = TrainState(
        params=params,
        opt_state=ctx.optimizer.init(params),
        updates=jnp.int32(0),
        log_entropy_coeff=initial_log_entropy_coeff(hparams),
    )
    return RunnerState(train=train, hparams=hparams, key=key, env_steps=jnp.int32(0))


def summarize_segment(
    ctx: Context, runner: RunnerState, updates: dict[str, jax.Array], evaluation: dict[str, jax.Array] | None
) -> dict[str, jax.Array]:
    """Scalars of one segment: update metrics averaged over its updates (every
    update has the same number of episodes, so ``train/success`` is Σ successes
    / Σ episodes as IC3Net logs it), counters, and the evaluation episodes."""
    out = {
        "env_steps": runner.env_steps,
        "updates": runner.train.updates,
        "epoch": runner.train.updates // ctx.config.updates_per_epoch,
        **{k: jnp.mean(v) for k, v in updates.items()},
    }
    if evaluation is not None:
        out.update({f"eval/{k}": v for k, v in evaluation.items()})
    return out
