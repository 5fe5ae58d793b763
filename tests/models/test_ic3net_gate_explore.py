"""IC3Net's learned gate under TD3: sampled while exploring (acting, target
passes), argmax only in evaluation, and a gate that starts closed opens when
communication pays."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from sarnet_jax import models

N, OBS, ACT = 2, 2, 2
W = {"encoder_units": 16, "lstm_units": 16}


def _closed(params, bias: float):
    """Gate head biased to "silent" (index 0) by ``bias`` logits, weights zero:
    P(talk) = sigmoid(-2 bias) whatever the hidden state."""
    gate = {"kernel": jnp.zeros_like(params["gate"]["kernel"]), "bias": jnp.array([bias, -bias])}
    return {**params, "gate": gate}


def test_explore_samples_the_gate_and_evaluation_takes_the_argmax():
    model = models.make("ic3net", **W)
    params = _closed(model.init(jax.random.key(0), OBS, ACT, N), 1.0)  # P(talk) = sigmoid(-2) = 0.119
    batch = 20_000
    carry = model.initial_carry((batch,), N)
    obs = jax.random.normal(jax.random.key(1), (batch, N, OBS))
    alive = jnp.ones((batch, N), bool)
    _, greedy = model.apply(params, carry, obs, alive, None, False)
    np.testing.assert_array_equal(np.asarray(greedy.gate), 0.0)
    _, explored = model.apply(params, carry, obs, alive, jax.random.key(2), False, explore=True)
    talk = float(jnp.mean(explored.gate))
    assert abs(talk - 1 / (1 + np.exp(2.0))) < 0.01, talk
    # the same key draws the same gates; exploring without a key is an error
    _, again = model.apply(params, carry, obs, alive, jax.random.key(2), False, explore=True)
    np.testing.assert_array_equal(np.asarray(again.gate), np.asarray(explored.gate))
    try:
        model.apply(params, carry, obs, alive, None, False, explore=True)
    except ValueError as err:
        assert "explore=True" in str(err)
    else:  # pragma: no cover
        raise AssertionError("explore=True without a key must raise")


def test_explore_leaves_models_without_exploration_noise_deterministic():
    """SARNet's dropout is train-time noise, not exploration: explore=True does not draw it."""
    model = models.make("sarnet", encoder_units=8, lstm_units=8, query_units=4, value_units=4, action_units=8)
    params = model.init(jax.random.key(0), OBS, ACT, N)
    carry = model.initial_carry((3,), N)
    obs = jax.random.normal(jax.random.key(1), (3, N, OBS))
    alive = jnp.ones((3, N), bool)
    _, plain = model.apply(params, carry, obs, alive, None, False)
    _, explored = model.apply(params, carry, obs, alive, jax.random.key(5), False, explore=True)
    np.testing.assert_array_equal(np.asarray(plain.logits), np.asarray(explored.logits))


def test_a_closed_gate_opens_when_communication_pays():
    """Agent 1 must report a bit only agent 0 sees (episode of 2 steps: the
    gate chosen at step 0 lets agent 0's step-0 state reach agent 1 at step 1).
    Trained by the path derivative through the straight-through Gumbel gate
    with exploration noise on (as TD3's actor loss), the gate starts at
    P(talk) = 0.12 and ends open."""
    model = models.make("ic3net", **W)
    params = _closed(model.init(jax.random.key(0), OBS, ACT, N), 1.0)
    batch = 256

    def loss_fn(p, key):
        k_bit, k0, k1 = jax.random.split(key, 3)
        bit = jax.random.bernoulli(k_bit, 0.5, (batch,)).astype(jnp.float32)
        obs = jnp.stack(
            [jnp.stack([2 * bit - 1, jnp.ones(batch)], -1), jnp.stack([jnp.zeros(batch), jnp.ones(batch)], -1)], 1
        )
        alive = jnp.ones((batch, N), bool)
        carry = model.initial_carry((batch,), N)
        carry, _ = model.apply(p, carry, obs, alive, k0, True)
        _, out = model.apply(p, carry, obs, alive, k1, True)
        # agent 1's logits must name the bit
        return jnp.mean(optax.softmax_cross_entropy_with_integer_labels(out.logits[:, 1], bit.astype(jnp.int32)))

    def p_talk(p):
        return float(jax.nn.softmax(p["gate"]["bias"])[1])

    opt = optax.adam(1e-2)
    state = opt.init(params)

    @jax.jit
    def step(p, s, key):
        loss, g = jax.value_and_grad(loss_fn)(p, key)
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, loss

    before = p_talk(params)
    first = None
    for i, key in enumerate(jax.random.split(jax.random.key(3), 400)):
        params, state, loss = step(params, state, key)
        first = float(loss) if first is None else first
    # gates of trained agents at step 0 of a fresh episode (hidden state of the first step)
    obs = jnp.array([[[1.0, 1.0], [0.0, 1.0]]])
    carry, out = model.apply(params, model.initial_carry((1,), N), obs, jnp.ones((1, N), bool), None, False)
    assert before < 0.15
    assert np.all(np.asarray(out.gate) == 1.0), (out.gate_logits, before)
    assert float(loss) < 0.5 * first, (first, float(loss))
