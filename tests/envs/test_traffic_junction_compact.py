"""Traffic junction: the compact observation layout and the sort-free slot order.

``compact_obs=True`` must carry exactly the information of IC3Net's one-hot
layout: expanded back (``expand_observation``) it equals the one-hot
observation bit for bit, on every difficulty and vision, across auto-resets.
``stable_argsort`` must give ``argsort``'s stable permutation, ties included.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.traffic_junction import make_traffic_junction
from envs.traffic_junction.env import stable_argsort
from sarnet_jax.training.config import make_env_checked

STEPS = 90  # more than one easy and medium episode (20 / 40 steps): crosses auto-resets


@functools.lru_cache(maxsize=None)
def _paired_rollout(difficulty: str, vision: int):
    """One jitted rollout of the one-hot and the compact env from the same keys
    and actions: ``(onehot obs [T, N, D], compact obs [T, N, 2+2K], final obs
    of both, rewards of both, alive [T, N])``."""
    dense, params = make_traffic_junction(difficulty, vision=vision, add_rate=0.5)
    compact, _ = make_traffic_junction(difficulty, vision=vision, add_rate=0.5, compact_obs=True)

    def body(carry, key):
        s1, s2 = carry
        key_act, key_env = jax.random.split(key)
        actions = dense.sample_actions(key_act)
        o1, s1, r1, _, _, i1 = dense.step(key_env, s1, actions, params)
        o2, s2, r2, _, _, i2 = compact.step(key_env, s2, actions, params)
        out = (
            o1["agents"],
            o2["agents"],
            i1["final_observation"]["agents"],
            i2["final_observation"]["agents"],
            r1["agents"],
            r2["agents"],
            s1.alive,
        )
        return (s1, s2), out

    @jax.jit
    def run(key):
        key_reset, key_steps = jax.random.split(key)
        o1, s1 = dense.reset(key_reset, params)
        o2, s2 = compact.reset(key_reset, params)
        _, outs = jax.lax.scan(body, (s1, s2), jax.random.split(key_steps, STEPS))
        return (o1["agents"], o2["agents"]), outs

    return dense, compact, run


@pytest.mark.parametrize("difficulty,vision", [("easy", 0), ("medium", 0), ("hard", 0), ("easy", 1)])
def test_compact_observation_expands_to_the_onehot_one_bit_for_bit(difficulty, vision):
    dense, compact, run = _paired_rollout(difficulty, vision)
    (reset1, reset2), (o1, o2, f1, f2, r1, r2, alive) = jax.device_get(run(jax.random.key(3)))
    k = (2 * vision + 1) ** 2
    assert o2.shape[-1] == compact.obs_dim == 2 + 2 * k
    assert o1.shape[-1] == dense.obs_dim == compact.onehot_dim
    expand = jax.jit(compact.expand_observation)
    for a, b in ((reset1, reset2), (o1, o2), (f1, f2)):
        np.testing.assert_array_equal(np.asarray(expand(b)), a)
    np.testing.assert_array_equal(r1, r2)  # the dynamics do not depend on the layout
    assert alive.any() and not alive.all()  # cars entered, and some slots were dead
    space = compact.observation_space("agents")
    assert o2.min() >= space.low and o2.max() <= space.high


def test_a_dead_slot_observes_minus_one_labels_and_a_live_one_its_cell_label():
    compact, params = make_traffic_junction("easy", num_cars=3, compact_obs=True)
    obs, state = compact.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(np.asarray(obs["agents"]), np.tile([0.0, 0.0, -1.0, 0.0], (3, 1)))
    # slot 1 alive on a road cell, braking last step, on the last route
    cell = compact.route_cells[1, 2]
    state = state.replace(
        alive=jnp.array([False, True, False]),
        car_loc=state.car_loc.at[1].set(jnp.asarray(cell)),
        route_id=state.route_id.at[1].set(compact.npath - 1),
        last_act=state.last_act.at[1].set(1),
    )
    got = np.asarray(compact.observe(state))
    want = [1.0, 1.0, float(compact.label_grid[cell[0], cell[1]]), 1.0]
    np.testing.assert_array_equal(got[1], want)
    np.testing.assert_array_equal(got[0], [0.0, 0.0, -1.0, 0.0])


def test_expand_observation_rejects_a_onehot_width():
    compact, _ = make_traffic_junction("easy", compact_obs=True)
    with pytest.raises(ValueError, match="compact observation has 4 entries"):
        compact.expand_observation(jnp.zeros((5, compact.onehot_dim)))


def test_compact_obs_must_be_a_bool_and_presets_take_it():
    with pytest.raises(ValueError, match="compact_obs must be True or False"):
        make_traffic_junction("easy", compact_obs=1)
    env, _ = envs.make("tj20", compact_obs=True)
    assert (env.obs_dim, env.onehot_dim) == (4, 149)


def test_training_configs_take_the_compact_layout():
    env, _ = make_env_checked("tj6", {"compact_obs": True}, owner="ReinforceConfig")
    assert env.compact_obs and env.compact_layout()["onehot_dim"] == env.onehot_dim


def test_stable_argsort_is_argsorts_stable_permutation_ties_included():
    rng = np.random.default_rng(0)
    sort = jax.jit(jax.vmap(stable_argsort))
    for n in (1, 2, 5, 20):
        # few distinct values, so ties are frequent (as the alive slots' 2.0 are)
        x = rng.choice(np.float32([0.25, 0.5, 2.0]), size=(64, n))
        x[::2] = rng.random((32, n), dtype=np.float32)
        got = np.asarray(sort(jnp.asarray(x)))
        np.testing.assert_array_equal(got, np.argsort(x, axis=-1, kind="stable"))
        assert got.dtype == np.int32
