"""Returns, advantages and the losses of the on-policy trainer: REINFORCE with
a baseline, and PPO's GAE advantages and clipped surrogate.

All arrays are time-major: ``[T, B, N]`` = (step, environment, agent slot).

Returns follow IC3Net's ``trainer.py`` (traffic_junction.md §2.4), computed
backwards over whole episodes:

- cooperative ``Rc_t = r_t + γ·Rc_{t+1}·em_t``
- individual  ``Rn_t = r_t + γ·Rn_{t+1}·em_t·mm_t``, cut at the slot's exit step
- ``R_t = λ·mean_slots(Rc_t) + (1−λ)·Rn_t`` with ``λ = mean_ratio``

where ``em_t`` is 0 at the last step of an episode and ``mm_t = 1 − is_completed_t``
(0 at the step in which the slot's car exits). The slot's return at a dead step is
the future reward of whichever car next occupies the slot (IC3Net's reading); the
loss mask decides whether such steps are trained.

PPO's GAE(λ) (:func:`gae_advantages`) follows the same two streams and masks,
with the value head bootstrapping the λ-returns; at λ = 1 its targets are these
returns.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class _ReturnCarry:
    coop: jax.Array  # [B, N] Rc_{t+1}
    indiv: jax.Array  # [B, N] Rn_{t+1}


def discounted_returns(
    rewards: jax.Array,
    episode_mask: jax.Array,
    completed: jax.Array,
    gamma: float | jax.Array,
    mean_ratio: float | jax.Array,
) -> jax.Array:
    """IC3Net returns.

    Args:
      rewards: ``float[T, B, N]`` per-slot rewards of each step.
      episode_mask: ``float|bool[T, B]``, 0 at the last step of an episode, else 1.
      completed: ``float|bool[T, B, N]``, ``is_completed`` of the step (the slot's car
        exited in this step).
      gamma: discount.
      mean_ratio: λ ∈ [0, 1]; 1 = every slot gets the slot-mean cooperative return
        (CommNet), 0 = individual returns cut at exit (IC3Net).

    Returns:
      ``float[T, B, N]`` returns ``R_t``.
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    em = jnp.asarray(episode_mask, jnp.float32)[..., None]  # [T, B, 1]
    mm = 1.0 - jnp.asarray(completed, jnp.float32)  # [T, B, N]
    zeros = jnp.zeros(rewards.shape[1:], jnp.float32)
    _, (coop, indiv) = jax.lax.scan(
        functools.partial(_return_step, jnp.asarray(gamma, jnp.float32)),
        _ReturnCarry(coop=zeros, indiv=zeros),
        (rewards, em, mm),
        reverse=True,
    )
    lam = jnp.asarray(mean_ratio, jnp.float32)
    return lam * jnp.mean(coop, axis=-1, keepdims=True) + (1.0 - lam) * indiv


def _return_step(gamma: jax.Array, carry: _ReturnCarry, xs):
    r, em, mm = xs
    coop = r + gamma * carry.coop * em
    indiv = r + gamma * carry.indiv * em * mm
    return _ReturnCarry(coop=coop, indiv=indiv), (coop, indiv)


@struct.dataclass
class LossTerms:
    """Scalar diagnostics of one REINFORCE loss evaluation."""

    loss: jax.Array
    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    mean_advantage: jax.Array
    mask_count: jax.Array
    #: the mean imitation term toward a teacher (:func:`imitation_loss`), None without one
    imitation_loss: jax.Array | None = None


def total(x: jax.Array, axis_name: str | None = None) -> jax.Array:
    """``Σ x`` over every entry, and over the shards of the named mapped axis
    ``axis_name`` when given (a batch split over devices or a vmap: the sum of
    the whole batch, the same on every shard)."""
    s = jnp.sum(x)
    return s if axis_name is None else jax.lax.psum(s, axis_name)


def normalized_advantages(
    adv: jax.Array, mask: jax.Array, eps: float = 1e-8, axis_name: str | None = None
) -> jax.Array:
    """``(A − μ) / (σ + eps)`` with the mean and standard deviation over the
    trained entries (``mask`` ≠ 0) of the whole batch (all shards of
    ``axis_name`` together when given); entries outside the mask keep the
    shifted value but are never trained. Constant in the parameters (the
    statistics are of ``stop_gradient`` advantages)."""
    mask = jnp.asarray(mask, jnp.float32)
    count = jnp.maximum(total(mask, axis_name), 1.0)
    mean = total(mask * adv, axis_name) / count
    var = total(mask * jnp.square(adv - mean), axis_name) / count
    return (adv - mean) / (jnp.sqrt(var) + eps)


def _trained_entries(
    mask: jax.Array, entropy_mask: jax.Array | None, adv: jax.Array, normalize: bool, axis_name: str | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(mask, entropy mask, advantages)`` as float32 arrays: the entropy mask
    defaults to the loss mask; the advantages are standardised over the
    trained entries when ``normalize``."""
    mask = jnp.asarray(mask, jnp.float32)
    emask = mask if entropy_mask is None else jnp.asarray(entropy_mask, jnp.float32)
    return mask, emask, normalized_advantages(adv, mask, axis_name=axis_name) if normalize else adv


def value_regression(value: jax.Array, targets: jax.Array, mask: jax.Array) -> jax.Array:
    """``Σ mask·(value − targets)²`` over ``[T, B, N]``: a value head's squared
    error on the trained entries (the baseline's; under Monte-Carlo control the
    action values' and IC3Net's gate values')."""
    return jnp.sum(mask * jnp.square(value - targets))


def imitation_loss(teacher_log_prob: jax.Array, mask: jax.Array) -> jax.Array:
    """``Σ mask·(−log π(a_teacher)) / Σ mask``: the cross-entropy of the acting
    distribution against a teacher's actions, a mean over the trained entries
    (``[T, B, N]`` both; 0 when nothing is trained)."""
    return -jnp.sum(mask * teacher_log_prob) / jnp.maximum(jnp.sum(mask), 1.0)


def teacher_label_weights(teacher_action: jax.Array, alive: jax.Array, brake_weight: float | jax.Array) -> jax.Array:
    """``[T, B, N]`` weights of the imitation term's entries: ``brake_weight`` where
    the teacher's action is not 0 (the junction's BRAKE), 1 where it is 0, and 0
    on the slots that did not act (``alive`` False); :func:`imitation_loss` with
    them as its mask is the weighted mean ``Σ w·(−log π) / Σ w``."""
    weight = jnp.where(teacher_action != 0, jnp.asarray(brake_weight, jnp.float32), jnp.float32(1.0))
    return alive.astype(jnp.float32) * weight


def reinforce_loss(
    log_prob: jax.Array,
    value: jax.Array,
    returns: jax.Array,
    mask: jax.Array,
    entropy: jax.Array,
    value_coeff: float | jax.Array,
    entropy_coeff: float | jax.Array,
    normalizer: float | jax.Array,
    *,
    policy_coeff: float | jax.Array = 1.0,
    entropy_mask: jax.Array | None = None,
    normalize_advantages: bool = False,
) -> LossTerms:
    """REINFORCE with a learned baseline.

    ``loss = [c_p·Σ mask·(−A·logπ) + c_v·Σ mask·(V − R)² − c_e·Σ emask·H] / normalizer``
    with ``A = R − stop_gradient(V)`` (or its batch-normalised version,
    :func:`normalized_advantages`, when ``normalize_advantages``).

    Args:
      log_prob: ``[T, B, N]`` log-probability of the taken action, summed over
        action heads (the IC3Net gate included).
      value: ``[T, B, N]`` baseline predictions.
      returns: ``[T, B, N]`` targets from :func:`discounted_returns`.
      mask: ``[T, B, N]`` which entries are trained (alive slots).
      entropy: ``[T, B, N]`` policy entropy (only used when ``entropy_coeff`` ≠ 0).
      value_coeff, entropy_coeff: loss weights.
      normalizer: divisor of the summed loss — the number of env steps (IC3Net)
        or the number of masked entries (mean over alive slots).
      policy_coeff: weight of the policy term (0 during a value warm-up).
      entropy_mask: ``[T, B, N]`` entries whose entropy earns the bonus
        (default: ``mask``); the pre-step alive mask keeps the bonus on the cars
        the model saw even when the loss uses the post-step mask.
      normalize_advantages: standardise ``A`` over the trained entries first.
    """
    mask, emask, adv = _trained_entries(
        mask, entropy_mask, returns - jax.lax.stop_gradient(value), normalize_advantages
    )
    policy = jnp.sum(mask * (-adv * log_prob))
    value_l = value_regression(value, returns, mask)
    ent = jnp.sum(emask * entropy)
    loss = (policy_coeff * policy + value_coeff * value_l - entropy_coeff * ent) / normalizer
    count = jnp.maximum(jnp.sum(mask), 1.0)
    return LossTerms(
        loss=loss,
        policy_loss=policy / normalizer,
        value_loss=value_l / normalizer,
        entropy=ent / jnp.maximum(jnp.sum(emask), 1.0),
        mean_advantage=jnp.sum(mask * adv) / count,
        mask_count=jnp.sum(mask),
    )


# ---------------------------------------------------------------------- PPO
@struct.dataclass
class _GAECarry:
    coop: jax.Array  # [B, N] Gc_{t+1}, the cooperative λ-return
    indiv: jax.Array  # [B, N] Gn_{t+1}, the individual λ-return
    value: jax.Array  # [B, N] V_{t+1}
    lam: jax.Array  # [B, N] λ'_{t+1}: gae_lambda where V_{t+1} is a trained estimate, else 1


def gae_advantages(
    rewards: jax.Array,
    values: jax.Array,
    episode_mask: jax.Array,
    completed: jax.Array,
    value_mask: jax.Array,
    gamma: float | jax.Array,
    gae_lambda: float | jax.Array,
    mean_ratio: float | jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """GAE(λ) advantages with the masks of :func:`discounted_returns`.

    Written as λ-returns, backwards over the two streams of
    :func:`discounted_returns`, each slot's own value ``V`` bootstrapping both:

    - cooperative ``Gc_t = r̄_t + γ·em_t·[(1−λ'_{t+1})·V_{t+1} + λ'_{t+1}·Gc_{t+1}]``
      with ``r̄_t`` the slot-mean reward;
    - individual ``Gn_t = r_t + γ·em_t·mm_t·[(1−λ'_{t+1})·V_{t+1} + λ'_{t+1}·Gn_{t+1}]``;
    - ``G_t = μ·Gc_t + (1−μ)·Gn_t`` (``μ = mean_ratio``), advantage ``A_t = G_t − V_t``;

    ``λ'_t = gae_lambda`` where ``value_mask_t`` (the value is trained there),
    else 1: an untrained value (an empty slot's) is never bootstrapped from,
    the λ-return runs on through it as a Monte-Carlo return. At ``gae_lambda
    = 1`` no value is bootstrapped, ``G = discounted_returns(...)`` and ``A =
    R − V`` (REINFORCE's advantage); for one slot without masks this is the
    usual GAE ``A_t = Σ_k (γλ)^k δ_{t+k}``.

    Args:
      rewards: ``float[T, B, N]`` per-slot rewards of each step.
      values: ``float[T, B, N]`` the value head's estimates (the rollout's).
      episode_mask: ``float|bool[T, B]``, 0 at the last step of an episode (nothing
        is bootstrapped across it), else 1.
      completed: ``float|bool[T, B, N]``, the slot's car exited in this step (cuts
        the individual stream).
      value_mask: ``float|bool[T, B, N]``, entries whose value is a trained
        estimate (the loss mask).
      gamma, gae_lambda, mean_ratio: discount, GAE λ, and μ of :func:`discounted_returns`.

    Returns:
      ``(advantages, targets)``, both ``float[T, B, N]``; ``targets = advantages
      + values`` are the value head's regression targets.
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    values = jnp.asarray(values, jnp.float32)
    em = jnp.asarray(episode_mask, jnp.float32)[..., None]  # [T, B, 1]
    mm = 1.0 - jnp.asarray(completed, jnp.float32)  # [T, B, N]
    gae_lambda = jnp.asarray(gae_lambda, jnp.float32)
    lam = jnp.where(jnp.asarray(value_mask, bool), gae_lambda, 1.0)  # [T, B, N] λ'_t
    team_reward = jnp.broadcast_to(jnp.mean(rewards, axis=-1, keepdims=True), rewards.shape)
    zeros = jnp.zeros(rewards.shape[1:], jnp.float32)
    # the carry past the last step is never used (em = 0 there): zeros, λ' = 1
    start = _GAECarry(coop=zeros, indiv=zeros, value=zeros, lam=jnp.ones_like(zeros))
    _, (coop, indiv) = jax.lax.scan(
        functools.partial(_gae_step, jnp.asarray(gamma, jnp.float32)),
        start,
        (rewards, team_reward, values, em, mm, lam),
        reverse=True,
    )
    mu = jnp.asarray(mean_ratio, jnp.float32)
    targets = mu * coop + (1.0 - mu) * indiv
    return targets - values, targets


def _gae_step(gamma: jax.Array, carry: _GAECarry, xs):
    r, team_r, value, em, mm, lam = xs
    # the bootstrap of step t: V_{t+1} mixed with the λ-return of step t+1
    coop_next = (1.0 - carry.lam) * carry.value + carry.lam * carry.coop
    indiv_next = (1.0 - carry.lam) * carry.value + carry.lam * carry.indiv
    coop = team_r + gamma * em * coop_next
    indiv = r + gamma * em * mm * indiv_next
    return _GAECarry(coop=coop, indiv=indiv, value=value, lam=lam), (coop, indiv)


@struct.dataclass
class PPOLossTerms:
    """Scalar diagnostics of one PPO minibatch loss.

    ``approx_kl`` is the mean of ``(ratio − 1) − log ratio`` (≥ 0, an estimate
    of KL(π_old ‖ π_new)); ``clip_fraction`` / ``value_clip_fraction``: the
    share of trained entries whose ratio / value left the clip range."""

    loss: jax.Array
    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    mean_advantage: jax.Array
    mask_count: jax.Array
    approx_kl: jax.Array
    clip_fraction: jax.Array
    value_clip_fraction: jax.Array


def ppo_loss(
    log_prob: jax.Array,
    old_log_prob: jax.Array,
    value: jax.Array,
    old_value: jax.Array,
    advantages: jax.Array,
    targets: jax.Array,
    mask: jax.Array,
    entropy: jax.Array,
    clip_eps: float | jax.Array,
    value_clip_eps: float | jax.Array,
    value_coeff: float | jax.Array,
    entropy_coeff: float | jax.Array,
    normalizer: float | jax.Array,
    *,
    policy_coeff: float | jax.Array = 1.0,
    entropy_mask: jax.Array | None = None,
    normalize_advantages: bool = False,
    axis_name: str | None = None,
) -> PPOLossTerms:
    """PPO's clipped surrogate, clipped value error and entropy bonus.

    With ``ρ = exp(log π − log π_old)`` and ``V_c = V_old + clip(V − V_old, ±ε_v)``:
    ``loss = [c_p·Σ mask·(−min(ρA, clip(ρ, 1±ε)A)) + c_v·Σ mask·max((V − G)², (V_c − G)²)
    − c_e·Σ emask·H] / normalizer``. The squared errors are unhalved, as in
    :func:`reinforce_loss`.

    Args:
      log_prob: ``[T, B, N]`` log π_new of the stored actions (summed over heads).
      old_log_prob: ``[T, B, N]`` log π_old from the rollout (constant).
      value, old_value: ``[T, B, N]`` the re-evaluated and the rollout's values.
      advantages: ``[T, B, N]`` from :func:`gae_advantages` (constant).
      targets: ``[T, B, N]`` value targets ``A + V_old`` (constant).
      mask: ``[T, B, N]`` trained entries; entropy: ``[T, B, N]`` of π_new.
      clip_eps, value_clip_eps: the ratio and value clip ranges.
      value_coeff, entropy_coeff, normalizer, policy_coeff, entropy_mask: as in
        :func:`reinforce_loss`.
      normalize_advantages: standardise ``A`` over this minibatch's trained
        entries first (:func:`normalized_advantages`).
      axis_name: the minibatch is split over the shards of this mapped axis
        (``env_shards``): the advantage statistics and the diagnostic means
        are over all shards; ``loss``, ``policy_loss`` and ``value_loss`` stay
        this shard's share (``normalizer`` is the whole minibatch's), so the
        whole minibatch's loss and gradient are their sums over the shards.
    """
    mask, emask, adv = _trained_entries(
        mask, entropy_mask, jax.lax.stop_gradient(advantages), normalize_advantages, axis_name
    )
    log_ratio = log_prob - jax.lax.stop_gradient(old_log_prob)
    ratio = jnp.exp(log_ratio)
    clipped_ratio = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    policy = jnp.sum(mask * -jnp.minimum(ratio * adv, clipped_ratio * adv))
    targets = jax.lax.stop_gradient(targets)
    old_value = jax.lax.stop_gradient(old_value)
    value_clipped = old_value + jnp.clip(value - old_value, -value_clip_eps, value_clip_eps)
    value_l = jnp.sum(mask * jnp.maximum(jnp.square(value - targets), jnp.square(value_clipped - targets)))
    ent = jnp.sum(emask * entropy)
    loss = (policy_coeff * policy + value_coeff * value_l - entropy_coeff * ent) / normalizer
    count = jnp.maximum(total(mask, axis_name), 1.0)
    masked_mean = lambda x: total(mask * x, axis_name) / count
    return PPOLossTerms(
        loss=loss,
        policy_loss=policy / normalizer,
        value_loss=value_l / normalizer,
        entropy=total(emask * entropy, axis_name) / jnp.maximum(total(emask, axis_name), 1.0),
        mean_advantage=masked_mean(adv),
        mask_count=total(mask, axis_name),
        approx_kl=jax.lax.stop_gradient(masked_mean((ratio - 1.0) - log_ratio)),
        clip_fraction=jax.lax.stop_gradient(masked_mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32))),
        value_clip_fraction=jax.lax.stop_gradient(
            masked_mean((jnp.abs(value - old_value) > value_clip_eps).astype(jnp.float32))
        ),
    )
