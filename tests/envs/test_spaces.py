"""Spaces draw a whole batch in one random call, and ``sample_actions`` of the
base class (the traffic junction's) draws one per team."""

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.spaces import Box, Discrete


def test_batched_samples_have_the_batch_shape_and_the_space_range():
    key = jax.random.key(0)
    d = Discrete(3, shape=(2,))
    x = np.asarray(d.sample(key, (5000,)))
    assert x.shape == (5000, 2) and x.dtype == np.int32
    counts = np.bincount(x.ravel(), minlength=3) / x.size
    np.testing.assert_allclose(counts, 1 / 3, atol=0.02)
    assert d.sample(key).shape == (2,)  # no batch: one agent's action
    b = Box(-np.inf, 2.0, (4,))
    y = np.asarray(b.sample(key, (3, 1000)))
    assert y.shape == (3, 1000, 4) and y.min() >= -1.0 and y.max() <= 2.0
    assert abs(y.mean() - 0.5) < 0.05  # uniform on the clipped [-1, 2]


def test_base_sample_actions_is_one_uniform_draw_per_team():
    env, _ = envs.make("tj6")
    acts = jax.jit(jax.vmap(env.sample_actions))(jax.random.split(jax.random.key(1), 4000))["agents"]
    acts = np.asarray(acts)
    assert acts.shape == (4000, env.num_cars) and acts.dtype == np.int32
    assert set(np.unique(acts)) == {0, 1}
    # independent across agents: the pair frequencies are those of fair coins
    both = np.mean((acts[:, 0] == 1) & (acts[:, 1] == 1))
    assert abs(acts.mean() - 0.5) < 0.01 and abs(both - 0.25) < 0.02
    # one draw for the team: the same as sampling the space with the team's batch shape
    key = jax.random.key(7)
    (k_team,) = jax.random.split(key, 1)
    expected = env.action_space("agents").sample(k_team, (env.num_cars,))
    np.testing.assert_array_equal(np.asarray(env.sample_actions(key)["agents"]), np.asarray(expected))
    assert jnp.asarray(expected).shape == (env.num_cars,)
