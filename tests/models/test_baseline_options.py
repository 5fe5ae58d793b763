"""The baselines' probe options: ``message_keep`` and ``head_units`` of TarMAC, CommNet and IC3Net.

``message_keep``, train-time dropout on the messages, sits in the shared
recurrence (:func:`sarnet_jax.models.layers.message_lstm_step`), so it is
checked there on a transparent core (the message passes straight through to
``h``), then on each model: it leaves the parameters and evaluation unchanged,
adds noise only while training, and acts on the messages alone. ``head_units``
is checked against the heads written out in numpy.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.models import make
from sarnet_jax.models.layers import message_lstm_step
from sarnet_jax.validation import ConfigError

N, OBS, ACT = 4, 5, 3


class _PassThroughCore:
    """A core whose step returns its input as ``h``: ``h = x + C·message``."""

    @staticmethod
    def step(x, h, c):
        return x, c


class _Recurrence(nn.Module):
    keep: float
    rounds: int

    @nn.compact
    def __call__(self, h, train):
        return message_lstm_step(
            _PassThroughCore(),
            lambda h: (jnp.ones_like(h), None),
            lambda m: m,
            jnp.zeros_like(h),
            h,
            h,
            self.rounds,
            message_keep=self.keep,
            train=train,
        )


@pytest.mark.parametrize("keep", [0.25, 0.85])
def test_message_dropout_is_inverted_bernoulli(keep):
    h0 = jnp.zeros((64, N, 32))
    module = _Recurrence(keep, rounds=1)
    h, _, _ = module.apply({}, h0, True, rngs={"dropout": jax.random.key(3)})
    h = np.asarray(h)
    # every message entry is either dropped or scaled by 1/keep, so its mean is kept
    values = np.unique(h)
    assert len(values) == 2 and values[0] == 0.0, values
    np.testing.assert_allclose(values[1], 1.0 / keep, rtol=1e-6)
    kept = (h > 0).mean()
    assert abs(kept - keep) < 4 * np.sqrt(keep * (1 - keep) / h.size), kept
    # evaluation passes the message unchanged and needs no key
    h_eval, _, _ = module.apply({}, h0, False)
    np.testing.assert_array_equal(h_eval, np.ones(h0.shape))


def test_message_dropout_draws_a_fresh_mask_per_round_and_key():
    h0 = jnp.zeros((8, N, 16))
    (h2, _, _), (h1, _, _) = (
        _Recurrence(0.5, rounds).apply({}, h0, True, rngs={"dropout": jax.random.key(0)}) for rounds in (2, 1)
    )
    # with the pass-through core only the last round's message reaches h: a second
    # round with the same mask would repeat round 1's
    assert not np.array_equal(np.asarray(h2), np.asarray(h1))
    (other, _, _) = _Recurrence(0.5, 1).apply({}, h0, True, rngs={"dropout": jax.random.key(1)})
    assert not np.array_equal(np.asarray(other), np.asarray(h1))


def test_keep_one_adds_no_rng_stream():
    # the default (as the originals) draws nothing: no "dropout" key is needed in training
    h, _, _ = _Recurrence(1.0, 1).apply({}, jnp.zeros((2, N, 3)), True)
    np.testing.assert_array_equal(h, np.ones((2, N, 3)))


MODELS = {
    "commnet": ("commnet", {}),
    "tarmac": ("tarmac", dict(key_units=4, value_units=5, rounds=2)),
    "ic3net:sample": ("ic3net", dict(gate="learned", gate_mode="sample")),
}


@pytest.mark.parametrize("key", list(MODELS))
def test_models_message_dropout(key):
    name, extra = MODELS[key]
    widths = dict(encoder_units=6, lstm_units=7, **extra)
    plain, dropped = make(name, **widths), make(name, **widths, message_keep=0.5)
    params = plain.init(jax.random.key(0), OBS, ACT, N)
    # dropout has no parameters: the two models share one parameter tree
    assert jax.tree.structure(params) == jax.tree.structure(dropped.init(jax.random.key(0), OBS, ACT, N))
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.normal(size=(2, N, OBS)), jnp.float32)
    alive = jnp.array([[1, 1, 0, 1], [1, 1, 1, 1]], bool)
    zero = plain.initial_carry((2,), N)
    carry = jax.tree.map(lambda x: jnp.asarray(rng.integers(0, 2, x.shape), jnp.float32), zero)
    carry = carry.replace(h=jnp.asarray(0.5 * rng.normal(size=zero.h.shape), jnp.float32))

    @jax.jit
    def step(carry, key):
        train = dropped.apply(params, carry, obs, alive, key, True)[1].logits
        evaluation = dropped.apply(params, carry, obs, alive, key, False)[1].logits
        reference = plain.apply(params, carry, obs, alive, key, False)[1].logits
        return train, evaluation, reference

    a, evaluation, reference = step(carry, jax.random.key(1))
    b, _, _ = step(carry, jax.random.key(2))
    np.testing.assert_array_equal(evaluation, reference)
    assert not np.allclose(a, b), "training with message_keep < 1 must be noisy"
    if name == "commnet":
        # all-zero hidden states send all-zero messages: the noise acts on messages alone
        za, _, _ = step(zero, jax.random.key(1))
        zb, _, _ = step(zero, jax.random.key(2))
        np.testing.assert_array_equal(za, zb)


@pytest.mark.parametrize("name", ["commnet", "tarmac", "ic3net"])
@pytest.mark.parametrize("bad", [0.0, 1.5, -0.1])
def test_message_keep_rejected_outside_unit_interval(name, bad):
    with pytest.raises(ConfigError, match="message_keep"):
        make(name, message_keep=bad)


@pytest.mark.parametrize("name", ["commnet", "tarmac", "ic3net"])
def test_head_units_put_a_relu_layer_under_both_heads(name):
    model = make(name, encoder_units=6, lstm_units=7, head_units=9)
    params = model.init(jax.random.key(0), OBS, ACT, N)
    rng = np.random.default_rng(5)
    params = jax.tree.map(lambda x: jnp.asarray(np.asarray(x) + 0.3 * rng.normal(size=x.shape), jnp.float32), params)
    obs = jnp.asarray(rng.normal(size=(N, OBS)), jnp.float32)
    carry, out = model.apply(params, model.initial_carry((), N), obs, jnp.ones(N, bool), None, False)
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    z = np.maximum(np.asarray(carry.h, np.float64) @ p["head_hidden"]["kernel"] + p["head_hidden"]["bias"], 0.0)
    np.testing.assert_allclose(out.logits, z @ p["logits"]["kernel"] + p["logits"]["bias"], atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(out.value, (z @ p["value"]["kernel"] + p["value"]["bias"])[:, 0], atol=1e-5, rtol=1e-5)
    # the default keeps the original's linear heads (no extra layer)
    assert "head_hidden" not in make(name, encoder_units=6, lstm_units=7).init(jax.random.key(0), OBS, ACT, N)


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_head_units_rejected(bad):
    with pytest.raises(ConfigError, match="head_units"):
        make("tarmac", head_units=bad)
