"""The models read the traffic junction's compact observation as the one-hot one.

``ObsLayout`` describes how a compact observation stands for a one-hot one;
``IndexedDense`` (the first layer under a layout) must be the dense layer over
the expanded observation, values and gradients, with the same parameters; every
model built with a layout must initialise the same parameters as its one-hot
twin and compute the same outputs; a trainer on ``compact_obs=True`` must train
the same run as on the one-hot layout.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.traffic_junction import make_traffic_junction
from sarnet_jax import models
from sarnet_jax.models.layers import IndexedDense, ObsLayout, dense
from sarnet_jax.training import ConfigError

# a layout with every kind of entry: two scalars, two indexed blocks (sizes 3
# and 4), and a count added onto a row an index also selects
LAYOUT = ObsLayout(width=5, onehot_dim=9, scaled=((0, 0), (1, 1), (4, 2 + 1)), indexed=((2, 2, 3), (3, 5, 4)))


def _compact_batch(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Random compact observations for :data:`LAYOUT`, dead slots (index -1) included."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    scalars = jax.random.uniform(k1, shape + (2,))
    first = jax.random.randint(k2, shape + (1,), -1, 3).astype(jnp.float32)
    second = jax.random.randint(k3, shape + (1,), -1, 4).astype(jnp.float32)
    count = jax.random.randint(k4, shape + (1,), 0, 3).astype(jnp.float32)
    return jnp.concatenate([scalars, first, second, count], axis=-1)


def test_layout_expand_by_hand():
    obs = jnp.asarray([[0.5, 0.25, 2.0, -1.0, 2.0], [0.0, 1.0, -1.0, 3.0, 0.0]])
    want = np.zeros((2, 9), np.float32)
    want[0, [0, 1, 4]] = [0.5, 0.25, 1.0]
    want[0, 3] = 2.0  # the count's row
    want[1, [1, 8]] = [1.0, 1.0]
    np.testing.assert_array_equal(LAYOUT.expand(obs), want)


def test_indexed_dense_is_the_dense_layer_over_the_expanded_observation():
    obs = _compact_batch(jax.random.key(0), (6, 3))
    layer = IndexedDense(7, LAYOUT)
    params = layer.init(jax.random.key(1), obs)
    twin = dense(7, "dense")
    twin_params = twin.init(jax.random.key(1), LAYOUT.expand(obs))
    # the same initialisers and draw order: the same parameters
    jax.tree.map(np.testing.assert_array_equal, params, twin_params)
    params = jax.tree.map(lambda x: x + jax.random.normal(jax.random.key(2), x.shape), params)  # a non-zero bias

    def loss(p, apply, x):
        return jnp.sum(jnp.sin(apply(p, x)))

    got, got_grad = jax.value_and_grad(loss)(params, layer.apply, obs)
    want, want_grad = jax.value_and_grad(loss)(params, twin.apply, LAYOUT.expand(obs))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5), got_grad, want_grad)
    np.testing.assert_allclose(layer.apply(params, obs), twin.apply(params, LAYOUT.expand(obs)), rtol=1e-5, atol=1e-6)
    # an index past its block's size selects nothing, in the layer as in expand
    past = obs.at[..., 2].set(3.0)
    np.testing.assert_array_equal(LAYOUT.expand(past), LAYOUT.expand(obs.at[..., 2].set(-1.0)))
    np.testing.assert_allclose(layer.apply(params, past), twin.apply(params, LAYOUT.expand(past)), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "fields, match",
    [
        (dict(width=3, onehot_dim=4, scaled=((0, 0), (1, 1)), indexed=()), r"columns \[0, 1\] must name each of 0..2"),
        (dict(width=1, onehot_dim=4, scaled=(), indexed=((0, 2, 3),)), r"must lie in \[0, 4\)"),
        (dict(width=1, onehot_dim=4, scaled=(), indexed=((0, 0, 0),)), "indexed size must be >= 1"),
        (dict(width=0, onehot_dim=4, scaled=(), indexed=()), "width must be a positive int"),
        (dict(width=1, onehot_dim=4, scaled=((0,),), indexed=()), r"\(column, row\) pairs"),
    ],
)
def test_invalid_layouts_are_named(fields, match):
    with pytest.raises(ValueError, match=match):
        ObsLayout(**fields)


def test_a_layout_from_json_lists_is_hashable_and_equal():
    listed = ObsLayout(width=5, onehot_dim=9, scaled=[[0, 0], [1, 1], [4, 3]], indexed=[[2, 2, 3], [3, 5, 4]])
    assert listed == LAYOUT and hash(listed) == hash(LAYOUT)


@pytest.mark.parametrize("difficulty, vision", [("easy", 0), ("medium", 1)])
def test_the_junctions_layout_expands_as_its_expand_observation(difficulty, vision):
    env, params = make_traffic_junction(difficulty, vision=vision, add_rate=0.5, compact_obs=True)
    layout = ObsLayout(**env.compact_layout())
    assert (layout.width, layout.onehot_dim) == (env.obs_dim, env.onehot_dim)
    obs, state = env.reset(jax.random.key(0), params)
    batch = [obs["agents"]]
    for i in range(12):
        obs, state, *_ = env.step(jax.random.key(i + 1), state, env.sample_actions(jax.random.key(i)), params)
        batch.append(obs["agents"])
    batch = jnp.stack(batch)  # dead slots and several cars included
    assert bool((batch[..., 2] < 0).any()) and bool((batch[..., 2] >= 0).any())
    np.testing.assert_array_equal(layout.expand(batch), env.expand_observation(batch))
    one_hot, _ = make_traffic_junction(difficulty, vision=vision, compact_obs=False)
    assert one_hot.compact_layout() is None


MODEL_CONFIGS = {
    "sarnet": dict(encoder_units=6, lstm_units=7, query_units=4, value_units=5, action_units=8),
    "tarmac": dict(encoder_units=6, lstm_units=7, key_units=4, value_units=5),
    "commnet": dict(encoder_units=6, lstm_units=7),
    "ic3net": dict(encoder_units=6, lstm_units=7, gate="always"),
    "rmaddpg": dict(encoder_units=6, lstm_units=7),
}


@functools.lru_cache(maxsize=None)
def _junction():
    env, _ = make_traffic_junction("easy", num_cars=4, compact_obs=True)
    return env, ObsLayout(**env.compact_layout())


@pytest.mark.parametrize("name", list(MODEL_CONFIGS))
def test_every_model_reads_the_compact_layout_as_the_onehot_one(name):
    env, layout = _junction()
    one_hot = models.make(name, **MODEL_CONFIGS[name])
    compact = models.make(name, **MODEL_CONFIGS[name], obs_layout=env.compact_layout())
    assert compact.config.obs_layout == layout
    n = env.num_cars
    params = compact.init(jax.random.key(3), layout.width, 2, n)
    jax.tree.map(np.testing.assert_array_equal, params, one_hot.init(jax.random.key(3), layout.onehot_dim, 2, n))
    obs = _junction_obs(env, layout)
    alive = obs[..., 2] >= 0
    carry = compact.initial_carry(obs.shape[:1], n)
    got_carry, got = jax.jit(lambda p, c, o, a: compact.apply(p, c, o, a, None, False))(params, carry, obs, alive)
    want_carry, want = jax.jit(lambda p, c, o, a: one_hot.apply(p, c, o, a, None, False))(
        params, carry, layout.expand(obs), alive
    )
    close = functools.partial(np.testing.assert_allclose, rtol=1e-5, atol=1e-6)
    close(got.logits, want.logits)
    close(got.value, want.value)
    jax.tree.map(close, got_carry, want_carry)


def _junction_obs(env, layout: ObsLayout) -> jax.Array:
    """``[8, N, width]`` compact observations: random labels and counts, a dead slot in each row."""
    k = (layout.width - 2) // 2
    key_s, key_l, key_c = jax.random.split(jax.random.key(5), 3)
    scalars = jax.random.uniform(key_s, (8, env.num_cars, 2)).at[:, 0].set(0.0)
    labels = jax.random.randint(key_l, (8, env.num_cars, k), 0, env.vocab_size).at[:, 0].set(-1)
    counts = jax.random.randint(key_c, (8, env.num_cars, k), 0, 3).at[:, 0].set(0)
    return jnp.concatenate([scalars, labels.astype(jnp.float32), counts.astype(jnp.float32)], axis=-1)


def test_a_compact_model_names_a_wrong_width_or_layout():
    env, layout = _junction()
    compact = models.make("commnet", **MODEL_CONFIGS["commnet"], obs_layout=layout)
    with pytest.raises(ValueError, match="reads a compact layout of width 4"):
        compact.init(jax.random.key(0), layout.onehot_dim, 2, env.num_cars)
    params = models.make("commnet", encoder_units=6, lstm_units=7).init(jax.random.key(0), 5, 2, env.num_cars)
    obs = jnp.zeros((env.num_cars, layout.width))
    with pytest.raises(ValueError, match="initialised for 5 observation entries, but obs_layout stands for 17"):
        compact.apply(params, compact.initial_carry((), env.num_cars), obs, jnp.ones(env.num_cars, bool), None, False)
    with pytest.raises(ConfigError, match=r"CommNetConfig\.obs_layout=.* is not a valid ObsLayout"):
        models.make("commnet", obs_layout={"width": 2})
    with pytest.raises(ConfigError, match=r"CommNetConfig\.obs_layout must be an ObsLayout"):
        models.make("commnet", obs_layout=3)
