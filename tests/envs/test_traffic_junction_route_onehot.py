"""Traffic junction ``route_onehot=True``: IC3Net's observation with the route
id appended as a one-hot (a documented deviation, off by default).

The first ``ic3net_dim`` entries must equal the default observation bit for
bit, the tail must be the one-hot of ``route_id`` (zeros for dead slots), and
the compact layout with the option must expand to the same one-hot
observation, also through a model's first layer (``compact_layout``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.traffic_junction import make_traffic_junction
from sarnet_jax.models.layers import ObsLayout

STEPS = 45  # crosses a medium auto-reset (40 steps)


def _paired(first: dict, second: dict, seed: int):
    """The same medium-junction episode (keys and sampled actions) in two envs
    built with ``first`` / ``second`` keyword arguments: per step the
    observations of both and the first's ``route_id`` and ``alive``."""
    base, params = make_traffic_junction("medium", add_rate=0.5, **first)
    other, _ = make_traffic_junction("medium", add_rate=0.5, **second)

    def body(carry, key):
        s1, s2 = carry
        ka, ke = jax.random.split(key)
        actions = base.sample_actions(ka)
        o1, s1, *_ = base.step(ke, s1, actions, params)
        o2, s2, *_ = other.step(ke, s2, actions, params)
        return (s1, s2), (o1["agents"], o2["agents"], s1.route_id, s1.alive)

    @jax.jit
    def run(key):
        k0, ks = jax.random.split(key)
        _, s1 = base.reset(k0, params)
        _, s2 = other.reset(k0, params)
        return jax.lax.scan(body, (s1, s2), jax.random.split(ks, STEPS))[1]

    return base, other, [np.asarray(x) for x in run(jax.random.key(seed))]


def test_route_onehot_appends_the_route_and_keeps_ic3nets_observation():
    base, env, (o1, o2, rid, alive) = _paired({}, {"route_onehot": True}, 0)
    assert env.obs_dim == env.onehot_dim == base.obs_dim + env.npath == 61 + 12
    assert env.observation_space("agents").shape == (env.obs_dim,)
    np.testing.assert_array_equal(o2[..., : base.obs_dim], o1)
    expected = np.eye(env.npath, dtype=np.float32)[np.clip(rid, 0, None)] * alive[..., None]
    np.testing.assert_array_equal(o2[..., base.obs_dim :], expected)
    assert alive.any() and (~alive).any()


def test_route_onehot_compact_expands_to_the_route_onehot_layout():
    dense, compact, (o1, o2, _, _) = _paired({"route_onehot": True}, {"route_onehot": True, "compact_obs": True}, 1)
    assert compact.obs_dim == 2 + 2 + 1 and compact.compact_layout()["onehot_dim"] == dense.obs_dim
    layout = ObsLayout(**compact.compact_layout())
    np.testing.assert_array_equal(np.asarray(compact.expand_observation(jnp.asarray(o2))), o1)
    np.testing.assert_array_equal(np.asarray(layout.expand(jnp.asarray(o2))), o1)
    assert o2.max() <= float(np.max(compact.observation_space("agents").high))


def test_route_onehot_must_be_a_bool():
    with pytest.raises(ValueError, match="route_onehot must be True or False"):
        make_traffic_junction("medium", route_onehot="yes")
