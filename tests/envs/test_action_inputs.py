"""The environments' contract for actions outside their action spaces.

- Particle environments, continuous actions: a non-finite entry (NaN, ±inf)
  counts as 0 (no force), finite values are used as given; the state, the
  observations and the rewards stay finite.
- Particle environments, discrete actions: an index outside ``0..4`` is a no-op.
- Traffic junction: any action other than GAS (0) is BRAKE (1), including
  negative values and values >= 2.

Valid actions are untouched (the bit-exact parity tests under ``tests/envs``
keep passing); here each out-of-space step is compared bit for bit with the
same step given the defined action.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

BAD = np.array([np.nan, np.inf, -np.inf], np.float32)


def _step_fn(env, params):
    return jax.jit(lambda key, state, actions: env.step_env(key, state, actions, params))


def _same(a, b):
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)), a, b)


@pytest.mark.parametrize(
    "name, kwargs",
    [
        ("cooperative_navigation", {"num_agents": 3}),  # the SARNet scenarios
        ("predator_prey", {}),  # two teams
        ("simple_spread", {"continuous_actions": True}),  # the mpe2 scenarios
    ],
)
def test_non_finite_particle_actions_count_as_zero(name, kwargs):
    env, params = envs.make(name, **kwargs)
    step = _step_fn(env, params)
    key = jax.random.key(0)
    _, state = env.reset(key, params)
    actions = env.sample_actions(jax.random.key(1))
    # poison one entry of every agent of every team (a different kind per agent)
    bad, zeroed = {}, {}
    for t, a in actions.items():
        a = np.array(a)
        poisoned, clean = a.copy(), a.copy()
        for i in range(a.shape[0]):
            poisoned[i, 1 + i % 4] = BAD[i % 3]
            clean[i, 1 + i % 4] = 0.0
        bad[t], zeroed[t] = jnp.asarray(poisoned), jnp.asarray(clean)
    out_bad = step(key, state, bad)
    out_zero = step(key, state, zeroed)
    _same(out_bad, out_zero)
    obs, new_state, rewards = out_bad[:3]
    for leaf in jax.tree.leaves((obs, new_state.p_pos, new_state.p_vel, rewards)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # every entry non-finite: no action force at all, exactly as all-zero actions
    all_bad = {t: jnp.full_like(a, jnp.nan) for t, a in actions.items()}
    all_zero = {t: jnp.zeros_like(a) for t, a in actions.items()}
    _same(step(key, state, all_bad), step(key, state, all_zero))


def test_out_of_range_discrete_particle_actions_are_no_ops():
    env, params = envs.make("simple_spread")  # discrete by default
    step = _step_fn(env, params)
    key = jax.random.key(0)
    _, state = env.reset(key, params)
    # drive one step so that velocities are non-zero (a no-op still integrates them)
    _, state, *_ = step(key, state, {"agents": jnp.array([2, 4, 1], jnp.int32)})
    odd = {"agents": jnp.array([-1, 5, 2**31 - 1], jnp.int32)}
    noop = {"agents": jnp.zeros(3, jnp.int32)}
    _same(step(key, state, odd), step(key, state, noop))


def test_traffic_junction_actions_other_than_gas_brake():
    env, params = envs.make("tj6")
    step = _step_fn(env, params)
    n = env.num_agents("agents")
    key = jax.random.key(3)
    _, state = env.reset(key, params)
    for t in range(6):  # fill the grid with cars (all GAS)
        key, sub = jax.random.split(key)
        _, state, *_ = step(sub, state, {"agents": jnp.zeros(n, jnp.int32)})
    assert int(state.alive.sum()) >= 2
    odd = jnp.array([2, -1, 7, -(2**31), 2**31 - 1, 3][:n] + [2] * max(0, n - 6), jnp.int32)
    out_odd = step(key, state, {"agents": odd})
    out_brake = step(key, state, {"agents": jnp.ones(n, jnp.int32)})
    _same(out_odd, out_brake)
    new = out_odd[1]
    alive = np.asarray(state.alive)
    # braking cars stay put and record BRAKE as their last action
    np.testing.assert_array_equal(np.asarray(new.route_pos)[alive], np.asarray(state.route_pos)[alive])
    assert np.all(np.asarray(new.last_act)[alive] == 1)
    # GAS among out-of-range actions still moves exactly those cars
    mixed = odd.at[0].set(0)
    out_mixed = step(key, state, {"agents": mixed})
    expect = step(key, state, {"agents": jnp.ones(n, jnp.int32).at[0].set(0)})
    _same(out_mixed, expect)
