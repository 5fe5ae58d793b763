"""Returns, advantages and the REINFORCE-with-baseline loss for traffic junction.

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


def normalized_advantages(adv: jax.Array, mask: jax.Array, eps: float = 1e-8) -> jax.Array:
    """``(A − μ) / (σ + eps)`` with the mean and standard deviation over the
    trained entries (``mask`` ≠ 0) of the whole batch; entries outside the mask
    keep the shifted value but are never trained. Constant in the parameters
    (the statistics are of ``stop_gradient`` advantages)."""
    mask = jnp.asarray(mask, jnp.float32)
    count = jnp.maximum(jnp.sum(mask), 1.0)
    mean = jnp.sum(mask * adv) / count
    var = jnp.sum(mask * jnp.square(adv - mean)) / count
    return (adv - mean) / (jnp.sqrt(var) + eps)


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
    mask = jnp.asarray(mask, jnp.float32)
    emask = mask if entropy_mask is None else jnp.asarray(entropy_mask, jnp.float32)
    adv = returns - jax.lax.stop_gradient(value)
    if normalize_advantages:
        adv = normalized_advantages(adv, mask)
    policy = jnp.sum(mask * (-adv * log_prob))
    value_l = jnp.sum(mask * jnp.square(value - returns))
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
