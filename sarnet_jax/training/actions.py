"""Action utilities for soft-vector (particle-environment) policies.

Two action modes map a policy's per-agent logits ``ℓ: [..., A]`` to the
vector the critic sees (the *policy action*) and the vector sent to the
environment (the *env action*, the particle environments' ``Box(0, 1)`` soft
vector):

- ``"discrete"`` (the paper): policy action = Gumbel-softmax sample
  ``softmax((ℓ + G) / τ)`` with ``G ~ Gumbel(0, 1)``; it already lies on the
  simplex ⊂ [0, 1]^A, so the env action is the same vector. Evaluation uses
  ``softmax(ℓ)`` (no noise), as the original's benchmark mode.
- ``"continuous"`` (TD3): policy action = ``tanh(ℓ) ∈ [-1, 1]^A`` plus optional
  clipped Gaussian noise; env action = ``(a + 1) / 2 ∈ [0, 1]^A``, the affine
  map of the tanh box onto the environment's box.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

ACTION_MODES = ("discrete", "continuous")


def gumbel_softmax(key: jax.Array, logits: jax.Array, temperature: float | jax.Array = 1.0) -> jax.Array:
    """A reparameterised (soft, not straight-through) Gumbel-softmax sample
    over the last axis; differentiable in ``logits``."""
    gumbel = jax.random.gumbel(key, logits.shape, logits.dtype)
    return jax.nn.softmax((logits + gumbel) / temperature, axis=-1)


def clipped_gaussian(
    key: jax.Array, shape: tuple[int, ...], sigma: float | jax.Array, clip: float | jax.Array
) -> jax.Array:
    """``clip(N(0, σ²), -clip, clip)`` noise of ``shape`` (TD3 target smoothing)."""
    return jnp.clip(sigma * jax.random.normal(key, shape), -clip, clip)


def policy_action(
    key: jax.Array,
    logits: jax.Array,
    mode: str,
    *,
    temperature: float | jax.Array = 1.0,
    noise: float | jax.Array = 0.0,
    noise_clip: float | jax.Array = jnp.inf,
    explore: bool = True,
) -> jax.Array:
    """The policy action for ``logits: [..., A]``.

    ``discrete``: Gumbel-softmax at ``temperature`` if ``explore`` else
    ``softmax(logits)``. ``continuous``: ``tanh(logits)`` plus, if ``explore``,
    ``clip(N(0, noise²), ±noise_clip)``, then clipped to [-1, 1].
    """
    if mode == "discrete":
        if explore:
            return gumbel_softmax(key, logits, temperature)
        return jax.nn.softmax(logits, axis=-1)
    if mode == "continuous":
        action = jnp.tanh(logits)
        if explore:
            action = jnp.clip(action + clipped_gaussian(key, logits.shape, noise, noise_clip), -1.0, 1.0)
        return action
    raise ValueError(f"unknown action mode {mode!r}; expected one of {ACTION_MODES}")


def env_action(action: jax.Array, mode: str) -> jax.Array:
    """Map a policy action to the environment's ``Box(0, 1)`` soft vector."""
    if mode == "discrete":
        return action
    if mode == "continuous":
        return 0.5 * (action + 1.0)
    raise ValueError(f"unknown action mode {mode!r}; expected one of {ACTION_MODES}")
