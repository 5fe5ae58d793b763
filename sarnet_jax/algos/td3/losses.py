"""TD3 targets and losses for one agent's minibatch (time-major ``[T, B]``).

Every function masks with ``valid: [T, B]`` (1 for the steps of a chunk up
to and including its first episode end, 0 after): a chunk that an early
termination splits is used only up to that point, so a training unroll never
crosses an episode boundary. With episodes that end only by time limit and
chunks aligned to them (the particle environments) every step is valid.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def valid_mask(terminated: jax.Array, truncated: jax.Array) -> jax.Array:
    """``float32[T, ...]``: 1 where no episode ended *before* step t of the chunk."""
    done = jnp.logical_or(terminated, truncated).astype(jnp.int32)
    ended_before = jnp.cumsum(done, axis=0) - done
    return (ended_before == 0).astype(jnp.float32)


def masked_mean(x: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of ``x`` over the entries where ``valid`` is 1 (0 if none are)."""
    return jnp.sum(x * valid) / jnp.maximum(jnp.sum(valid), 1.0)


def td_target(
    rewards: jax.Array,
    terminated: jax.Array,
    next_q1: jax.Array,
    next_q2: jax.Array,
    gamma: jax.Array | float,
) -> jax.Array:
    """``y = r + γ (1 − terminated) min(Q1', Q2')``, no gradient.

    Truncation (the time limit) bootstraps; only a true termination cuts the
    return. All inputs ``[T, B]``."""
    not_term = 1.0 - terminated.astype(rewards.dtype)
    y = rewards + gamma * not_term * jnp.minimum(next_q1, next_q2)
    return jax.lax.stop_gradient(y)


def critic_loss(
    q: jax.Array,
    target: jax.Array,
    valid: jax.Array,
    weights: jax.Array,
    q_reg: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """Twin critic loss ``Σ_k [mean(w (Q_k − y)²) + q_reg · mean(Q_k²)]``.

    ``q: [2, T, B]``, ``target, valid: [T, B]``, ``weights: [B]`` (importance
    weights, ones without prioritisation). Returns ``(loss, |δ| [2, T, B])``."""
    err = q - target[None]
    sq = weights[None, None, :] * jnp.square(err)
    per_critic = jax.vmap(masked_mean, in_axes=(0, None))(sq, valid) + q_reg * jax.vmap(masked_mean, in_axes=(0, None))(
        jnp.square(q), valid
    )
    return jnp.sum(per_critic), jnp.abs(err)


def actor_loss(q1: jax.Array, own_logits: jax.Array, valid: jax.Array, logit_reg: jax.Array | float) -> jax.Array:
    """``−mean Q1(o, a_{−p}, a_p^π) + logit_reg · mean Σ_a ℓ_p²``.

    ``q1, valid: [T, B]``, ``own_logits: [T, B, A]``."""
    return -masked_mean(q1, valid) + logit_reg * masked_mean(jnp.sum(jnp.square(own_logits), -1), valid)


def chunk_priority(abs_err: jax.Array, valid: jax.Array, eta: jax.Array | float, alpha: jax.Array | float) -> jax.Array:
    """Per-item priority ``clip(η max_t δ + (1−η) mean_t δ, 0.01, 2)^α`` with
    ``δ = min(|δ1|, |δ2|)``. ``abs_err: [2, T, B]``, ``valid: [T, B]`` → ``[B]``."""
    delta = jnp.min(abs_err, axis=0) * valid
    mean = jnp.sum(delta, 0) / jnp.maximum(jnp.sum(valid, 0), 1.0)
    prio = jnp.clip(eta * jnp.max(delta, 0) + (1.0 - eta) * mean, 0.01, 2.0)
    return prio**alpha
