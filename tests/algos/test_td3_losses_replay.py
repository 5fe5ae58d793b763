"""TD3 losses, targets and the replay buffer against hand computations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.td3.losses import (
    actor_loss,
    chunk_priority,
    critic_loss,
    td_target,
    valid_mask,
)
from sarnet_jax.algos.td3.replay import (
    importance_weights,
    replay_add,
    replay_gather,
    replay_init,
    replay_sample_indices,
    replay_update_priorities,
    sample_probabilities,
)
from sarnet_jax.algos.td3.update import _next_obs


def test_td_target_bootstraps_through_truncation_only():
    r = jnp.array([[1.0, 2.0]])
    terminated = jnp.array([[False, True]])
    y = td_target(r, terminated, jnp.array([[3.0, 1.0]]), jnp.array([[2.0, 5.0]]), 0.5)
    np.testing.assert_allclose(y, [[1.0 + 0.5 * 2.0, 2.0]])


def test_critic_loss_hand_computed():
    q = jnp.array([[[1.0, 2.0]], [[0.0, 1.0]]])  # [2 critics, T=1, B=2]
    y = jnp.array([[1.0, 1.0]])
    loss, abs_err = critic_loss(q, y, jnp.ones((1, 2)), jnp.array([1.0, 2.0]), 0.1)
    # critic 1: mean(w δ²) = (0 + 2·1)/2 = 1,  0.1·mean(Q²) = 0.1·2.5
    # critic 2: (1·1 + 0)/2 = 0.5,             0.1·0.5
    np.testing.assert_allclose(loss, 1.0 + 0.25 + 0.5 + 0.05, rtol=1e-6)
    np.testing.assert_allclose(abs_err, [[[0.0, 1.0]], [[1.0, 0.0]]])


def test_losses_ignore_masked_steps():
    q = jnp.array([[[1.0], [100.0]], [[1.0], [100.0]]])  # [2, T=2, B=1]
    y = jnp.array([[0.0], [0.0]])
    valid = jnp.array([[1.0], [0.0]])
    loss, _ = critic_loss(q, y, valid, jnp.ones(1), 0.0)
    np.testing.assert_allclose(loss, 2.0)
    a = actor_loss(jnp.array([[3.0], [-50.0]]), jnp.ones((2, 1, 2)), valid, 0.0)
    np.testing.assert_allclose(a, -3.0)


def test_actor_loss_hand_computed():
    q1 = jnp.array([[1.0, 3.0]])  # [T=1, B=2]
    logits = jnp.array([[[1.0, 0.0], [0.0, 2.0]]])  # [1, 2, A=2]
    np.testing.assert_allclose(actor_loss(q1, logits, jnp.ones((1, 2)), 0.1), -2.0 + 0.1 * 2.5, rtol=1e-6)


def test_valid_mask_stops_after_first_episode_end():
    term = jnp.array([False, False, False, False])
    trunc = jnp.array([False, True, False, True])
    np.testing.assert_array_equal(valid_mask(term, trunc), [1, 1, 0, 0])
    np.testing.assert_array_equal(valid_mask(term, jnp.array([False, False, False, True])), [1, 1, 1, 1])


def test_next_obs_uses_bootstrap_observation_at_the_last_valid_step():
    obs = jnp.arange(4.0)[:, None]  # [T=4, 1]
    final = jnp.array([9.0])
    np.testing.assert_array_equal(_next_obs(obs, final, jnp.ones(4))[:, 0], [1, 2, 3, 9])
    # episode ended at step 1: step 1's next observation is the final one
    np.testing.assert_array_equal(_next_obs(obs, final, jnp.array([1.0, 1, 0, 0]))[:2, 0], [1, 9])


def test_chunk_priority_hand_computed():
    abs_err = jnp.array([[[0.5], [1.0]], [[0.2], [3.0]]])  # [2, T=2, B=1]
    prio = chunk_priority(abs_err, jnp.ones((2, 1)), 0.8, 0.5)
    # δ = min = [0.2, 1.0]; 0.8·1.0 + 0.2·0.6 = 0.92; ^0.5
    np.testing.assert_allclose(prio, [0.92**0.5], rtol=1e-6)
    floor = chunk_priority(jnp.zeros((2, 2, 1)), jnp.ones((2, 1)), 0.8, 1.0)
    np.testing.assert_allclose(floor, [0.01])


# ------------------------------------------------------------------ replay
def _items(start: int, num: int) -> dict[str, jax.Array]:
    v = jnp.arange(start, start + num, dtype=jnp.float32)
    return {"x": v, "y": jnp.stack([v, -v], -1)}


def test_fifo_add_wraps_around():
    buf = replay_init({"x": jnp.float32(0), "y": jnp.zeros(2)}, capacity=5, num_agents=2)
    buf = replay_add(buf, _items(0, 3))
    assert int(buf.size) == 3 and int(buf.ptr) == 3
    buf = replay_add(buf, _items(3, 3))
    assert int(buf.size) == 5 and int(buf.ptr) == 1
    np.testing.assert_array_equal(buf.data["x"], [5, 1, 2, 3, 4])
    np.testing.assert_array_equal(replay_gather(buf, jnp.array([[0, 4]]))["y"], [[[5, -5], [4, -4]]])


def test_uniform_sampling_stays_in_filled_slots():
    buf = replay_add(replay_init({"x": jnp.float32(0)}, 100, 3), {"x": jnp.arange(7.0)})
    idx = replay_sample_indices(buf, jax.random.key(0), 500, prioritized=False)
    assert idx.shape == (3, 500) and int(idx.min()) >= 0 and int(idx.max()) == 6
    assert not np.array_equal(idx[0], idx[1])  # each agent draws its own minibatch


def test_prioritized_probabilities_and_weights():
    buf = replay_add(replay_init({"x": jnp.float32(0)}, 8, 2), {"x": jnp.arange(4.0)})
    # new items get max priority (1); then agent 0 sets its own priorities
    np.testing.assert_array_equal(buf.priorities[:, :4], 1.0)
    prio = jnp.array([[1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0]])
    buf = replay_update_priorities(buf, jnp.array([[0, 1, 2, 3], [0, 1, 2, 3]]), prio)
    probs = sample_probabilities(buf)
    np.testing.assert_allclose(probs[0, :4], [0.1, 0.2, 0.3, 0.4], rtol=1e-6)
    np.testing.assert_array_equal(probs[:, 4:], 0.0)  # empty slots are never drawn
    np.testing.assert_allclose(buf.max_priority, [4.0, 1.0])
    # IS weights: (size·P)^-β / max, max at the smallest probability
    idx = jnp.array([[0, 3], [1, 2]])
    w = importance_weights(buf, idx, 0.6)
    expected0 = (4 * np.array([0.1, 0.4])) ** -0.6 / (4 * 0.1) ** -0.6
    np.testing.assert_allclose(w[0], expected0, rtol=1e-5)
    np.testing.assert_allclose(w[1], [1.0, 1.0], rtol=1e-6)
    # empirical frequencies follow the probabilities
    draws = replay_sample_indices(buf, jax.random.key(3), 20000, prioritized=True)
    freq = np.bincount(np.asarray(draws[0]), minlength=8) / 20000
    np.testing.assert_allclose(freq[:4], [0.1, 0.2, 0.3, 0.4], atol=0.015)
    assert freq[4:].sum() == 0
    # a later add gives the new item the running maximum priority of each agent
    buf = replay_add(buf, {"x": jnp.array([9.0])})
    np.testing.assert_allclose(buf.priorities[:, 4], [4.0, 1.0])


def test_more_envs_than_capacity_is_rejected_by_config():
    from sarnet_jax.algos.td3 import TD3Config
    from sarnet_jax.training import ConfigError

    with pytest.raises(ConfigError, match="num_envs"):
        TD3Config(num_envs=8, buffer_capacity=4, learning_starts=4, batch_size=2)
