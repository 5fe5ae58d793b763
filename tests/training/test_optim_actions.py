"""Per-variable clipping, Polyak averaging, action modes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sarnet_jax.training import (
    clip_by_norm_per_variable,
    env_action,
    gumbel_softmax,
    make_optimizer,
    optimizer_step,
    policy_action,
    polyak,
)


def test_clip_is_per_variable_not_global():
    grads = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([0.1, 0.0])}  # norms 5 and 0.1
    clipped, _ = clip_by_norm_per_variable(0.5).update(grads, optax.EmptyState())
    np.testing.assert_allclose(clipped["a"], [0.3, 0.4], rtol=1e-6)
    np.testing.assert_allclose(clipped["b"], [0.1, 0.0])  # below threshold: untouched
    zero, _ = clip_by_norm_per_variable(0.5).update({"z": jnp.zeros(3)}, optax.EmptyState())
    assert np.all(np.isfinite(zero["z"]))


def test_vmapped_update_clips_each_stacked_model_separately():
    opt = clip_by_norm_per_variable(1.0)
    grads = jnp.array([[3.0, 4.0], [0.3, 0.4]])  # two stacked models
    out, _ = jax.vmap(opt.update, in_axes=(0, None))(grads, optax.EmptyState())
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.3, 0.4]], rtol=1e-6)


def test_optimizer_step_matches_optax_adam():
    params = {"w": jnp.array([1.0, -2.0])}
    grads = {"w": jnp.array([0.2, 0.1])}
    opt = make_optimizer(None)
    p1, _ = optimizer_step(opt, params, grads, opt.init(params), 1e-3)
    ref = optax.adam(1e-3)
    upd, _ = ref.update(grads, ref.init(params), params)
    np.testing.assert_allclose(p1["w"], optax.apply_updates(params, upd)["w"], rtol=1e-6)


def test_polyak():
    out = polyak({"w": jnp.array(1.0)}, {"w": jnp.array(3.0)}, 0.05)
    np.testing.assert_allclose(out["w"], 0.95 * 1.0 + 0.05 * 3.0)


def test_action_modes():
    key = jax.random.key(0)
    logits = jnp.array([[2.0, -1.0, 0.0, 0.5, 1.0]])
    soft = gumbel_softmax(key, logits)
    np.testing.assert_allclose(soft.sum(-1), 1.0, rtol=1e-6)
    assert np.all(soft >= 0)
    np.testing.assert_allclose(policy_action(key, logits, "discrete", explore=False), jax.nn.softmax(logits))
    a = policy_action(key, logits, "continuous", noise=0.2, noise_clip=0.5)
    assert np.all(np.abs(a - jnp.tanh(logits)) <= 0.5 + 1e-6) and np.all(np.abs(a) <= 1)
    np.testing.assert_allclose(env_action(jnp.array([-1.0, 0.0, 1.0]), "continuous"), [0.0, 0.5, 1.0])
    # the sample is differentiable in the logits (reparameterised)
    g = jax.grad(lambda z: gumbel_softmax(key, z)[0, 0])(logits)
    assert np.any(g != 0)
