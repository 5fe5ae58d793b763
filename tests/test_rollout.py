"""The shared acting-and-stepping layer (``sarnet_jax.rollout``): the vmapped
environment, the key discipline, the episode statistics across auto-resets,
and the policy-carry restart."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from _counting_env import CountingEnv

from sarnet_jax import rollout

ENV = CountingEnv()
PARAMS = ENV.default_params  # 5-step episodes
E = 3


def _act_ones(params, carry, obs, alive, key):
    """Every agent takes action 1 and counts its steps in the carry; aux is the act key."""
    return carry + 1, {"agents": jnp.ones(obs["agents"].shape[:-1], jnp.int32)}, key


def test_step_envs_is_the_vmapped_env_step_with_one_key_per_env():
    key = jax.random.key(0)
    obs, state = rollout.reset_envs(ENV, PARAMS, key, E)
    ref_obs, ref_state = jax.vmap(ENV.reset, in_axes=(0, None))(jax.random.split(key, E), PARAMS)
    np.testing.assert_array_equal(obs["agents"], ref_obs["agents"])
    actions = {"agents": jnp.zeros((E, 2), jnp.int32)}
    step = rollout.step_envs(ENV, PARAMS, state, actions, jax.random.key(1))
    ref = jax.vmap(ENV.step, in_axes=(0, 0, 0, None))(jax.random.split(jax.random.key(1), E), state, actions, PARAMS)
    np.testing.assert_array_equal(step.obs["agents"], ref[0]["agents"])
    np.testing.assert_array_equal(step.rewards["agents"], ref[2]["agents"])
    assert step.done.shape == (E,) and not bool(jnp.any(step.done))
    assert rollout.num_envs_of(state) == E


def test_act_and_step_gives_act_the_first_half_of_the_step_key():
    obs, state = rollout.reset_envs(ENV, PARAMS, jax.random.key(0), E)
    key = jax.random.key(7)
    carry, tr = rollout.act_and_step(ENV, PARAMS, _act_ones, None, obs, state, jnp.zeros(E), key)
    key_act, _ = jax.random.split(key)
    np.testing.assert_array_equal(jax.random.key_data(tr.aux), jax.random.key_data(key_act))
    np.testing.assert_array_equal(carry, np.ones(E))
    assert tr.alive["agents"].shape == (E, 2) and bool(jnp.all(tr.alive["agents"]))
    np.testing.assert_array_equal(tr.obs["agents"], obs["agents"])


def test_episode_stats_complete_at_each_auto_reset_and_restart_from_zero():
    # 12 steps of 5-step episodes: episodes end after steps 5 and 10; 2 steps of a third run
    carry = rollout.start(ENV, PARAMS, jax.random.key(0), E, jnp.zeros(E), truncate=True)
    final, trs = rollout.unroll(ENV, PARAMS, _act_ones, None, carry, jax.random.key(1), 12)
    x_t = lambda t: t + 0.25 + 0.5 * np.arange(2)  # the benchmark value after step t of an episode
    episode = sum(x_t(t) for t in range(1, 6))
    np.testing.assert_allclose(final.stats.completed.benchmark["agents"]["x"], np.broadcast_to(episode, (E, 2)))
    np.testing.assert_allclose(final.stats.completed.returns["agents"], -np.broadcast_to(episode, (E, 2)))
    np.testing.assert_allclose(final.stats.completed.team_return("agents"), -np.full(E, episode.sum()), rtol=1e-6)
    np.testing.assert_allclose(
        final.stats.completed.benchmark_int["agents"]["x"],
        np.broadcast_to(sum(np.trunc(x_t(t)) for t in range(1, 6)), (E, 2)),
    )
    np.testing.assert_allclose(final.stats.current.benchmark["agents"]["x"], np.broadcast_to(x_t(1) + x_t(2), (E, 2)))
    # action 1 from step 3 on crashes every episode: success is 0 at the end, 2 steps before the crash
    np.testing.assert_array_equal(final.stats.completed.success, np.zeros(E))
    np.testing.assert_array_equal(final.stats.completed.success_steps, np.full(E, 2.0))
    np.testing.assert_array_equal(np.asarray(trs.step.done[:, 0]), np.arange(1, 13) % 5 == 0)
    # without an initial carry the policy carry is never restarted
    np.testing.assert_array_equal(final.policy_carry, np.full(E, 12.0))


def test_unroll_restarts_the_policy_carry_where_an_episode_ends():
    carry = rollout.start(ENV, PARAMS, jax.random.key(0), E, jnp.zeros(E))
    final, _ = rollout.unroll(ENV, PARAMS, _act_ones, None, carry, jax.random.key(1), 12, initial_carry=jnp.zeros(E))
    np.testing.assert_array_equal(final.policy_carry, np.full(E, 2.0))  # restarted after steps 5 and 10


def test_stats_without_benchmark_or_success_stay_empty():
    sums = rollout.EpisodeSums.zeros(E, {"agents": 2}, {"agents": ()})
    assert sums.benchmark == {} and sums.benchmark_int == {} and sums.success is None
    after = sums.add({"agents": jnp.ones((E, 2))}, {})
    np.testing.assert_array_equal(after.returns["agents"], np.ones((E, 2)))
