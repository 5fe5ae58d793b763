"""Optimiser pieces shared by the trainers.

- :func:`clip_by_norm_per_variable`: the original's ``clip_by_norm(g, 0.5)``
  applied to every parameter array separately (not a global-norm clip).
- :func:`make_optimizer` / :func:`optimizer_step`: Adam behind an optional
  per-variable clip, with the learning rate supplied at every step so that it
  can be a traced hyperparameter (vmappable for sweeps, stored in checkpoints).
- :func:`polyak`: soft target update ``θ' ← (1 − τ) θ' + τ θ``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax


def clip_by_norm_per_variable(max_norm: float) -> optax.GradientTransformation:
    """Rescale each gradient leaf ``g`` to ``g · min(1, max_norm / ‖g‖₂)``.

    The norm is over all elements of that leaf, as TF's ``clip_by_norm``.
    To clip a stack of independent models (e.g. per-agent critics with a
    leading agent axis) per model, ``jax.vmap`` the optimiser's ``update``
    over the stack axis rather than passing the stack through directly.
    """
    if not max_norm > 0:
        raise ValueError(f"clip_by_norm_per_variable: max_norm must be > 0, got {max_norm}")

    def init_fn(params: Any) -> optax.EmptyState:
        del params
        return optax.EmptyState()

    def update_fn(updates: Any, state: optax.EmptyState, params: Any = None):
        del params

        def clip(g: jax.Array) -> jax.Array:
            norm = jnp.sqrt(jnp.sum(jnp.square(g)))
            # max(norm, max_norm) keeps the scale at 1 below the threshold and
            # avoids a division by zero for an all-zero gradient.
            return g * (max_norm / jnp.maximum(norm, max_norm)).astype(g.dtype)

        return jax.tree.map(clip, updates), state

    return optax.GradientTransformation(init_fn, update_fn)


def make_optimizer(
    max_grad_norm: float | None = None,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
) -> optax.GradientTransformation:
    """Adam direction (without the learning rate) after an optional
    per-variable clip; the defaults are TF1's Adam defaults."""
    adam = optax.scale_by_adam(b1=b1, b2=b2, eps=eps)
    if max_grad_norm is None:
        return adam
    return optax.chain(clip_by_norm_per_variable(max_grad_norm), adam)


def make_rmsprop(
    decay: float = 0.97,
    eps: float = 1e-6,
    max_grad_norm: float | None = None,
    bias_correction: bool = False,
) -> optax.GradientTransformation:
    """RMSprop direction (without the learning rate) as PyTorch computes it:
    ``v ← decay·v + (1 − decay)·g²`` from ``v = 0``, direction ``g / (√v + eps)``
    (eps *outside* the square root: optax's ``eps_in_sqrt=False``), no momentum,
    no centering, no bias correction; after an optional per-variable clip.
    The defaults are IC3Net's ``RMSprop(alpha=0.97, eps=1e-6)``.
    ``bias_correction``: divide ``v`` by ``1 − decay^t`` as Adam does, so the
    first steps are not ≈ ``1/√(1 − decay)`` times the learning rate (5.8× at
    decay 0.97) — a deviation from PyTorch's RMSprop."""
    rms = optax.scale_by_rms(
        decay=decay, eps=eps, initial_scale=0.0, eps_in_sqrt=False, bias_correction=bias_correction
    )
    if max_grad_norm is None:
        return rms
    return optax.chain(clip_by_norm_per_variable(max_grad_norm), rms)


def optimizer_step(
    optimizer: optax.GradientTransformation,
    params: Any,
    grads: Any,
    opt_state: Any,
    learning_rate: jax.Array | float,
) -> tuple[Any, Any]:
    """One descent step ``θ ← θ − lr · direction``; returns ``(params, opt_state)``."""
    direction, opt_state = optimizer.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, d: p - learning_rate * d, params, direction)
    return params, opt_state


def polyak(target: Any, online: Any, tau: jax.Array | float) -> Any:
    """``target ← (1 − tau) · target + tau · online``, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
