"""The environment contract (envs/base.py), checked for every registered environment:
jit, vmap over keys and params, spaces vs arrays, auto-reset and
``final_observation``, exact episode length, determinism, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_conformance import (
    ROLLOUT_STEPS,
    assert_trees_equal,
    check_spaces,
    compiled,
    tree_index,
    tree_stack,
    trees_equal,
)

import envs

NAMES = envs.registered()


def test_registry_lists_names_and_rejects_unknown():
    assert NAMES
    with pytest.raises(ValueError, match="registered environments") as e:
        envs.make("no_such_env")
    for name in NAMES:
        assert name in str(e.value)


@pytest.mark.parametrize("name", NAMES)
def test_jit_spaces_and_raw_api(name):
    c = compiled(name)
    env, params = c.env, c.params
    out = c.run(params, jax.random.key(0))
    check_spaces(env, out["obs"], out["actions"], out["rewards"])
    check_spaces(
        env,
        jax.tree.map(lambda x: x[None], out["obs0"]),
        tree_index(out["actions"], slice(0, 1)),
        tree_index(out["rewards"], slice(0, 1)),
    )
    for flag in ("terminated", "truncated"):
        assert out[flag].shape == (ROLLOUT_STEPS,) and out[flag].dtype == jnp.bool_
    assert int(out["state0"].step) == 0
    assert set(env.alive(out["state0"])) == set(env.teams)
    # the raw API (no auto-reset) has the same signatures and output structure
    a = tree_index(out["actions"], 0)
    raw = jax.eval_shape(env.step_env, jax.random.key(2), out["state0"], a, params)
    want = jax.eval_shape(env.step, jax.random.key(2), out["state0"], a, params)
    assert jax.tree.structure(raw[:5]) == jax.tree.structure(want[:5])
    for x, y in zip(jax.tree.leaves(raw[:5]), jax.tree.leaves(want[:5])):
        assert (x.shape, x.dtype) == (y.shape, y.dtype)
    assert "final_observation" in want[5]
    raw_reset = jax.eval_shape(env.reset_env, jax.random.key(0), params)
    assert jax.tree.structure(raw_reset) == jax.tree.structure((out["obs0"], out["state0"]))


@pytest.mark.parametrize("name", NAMES)
def test_vmap_params_and_keys_auto_reset_and_episode_length(name):
    c = compiled(name)
    env, params = c.env, c.params
    keys = jnp.stack([jax.random.key(1), jax.random.key(2), jax.random.key(3)])
    pb = tree_stack([params.replace(max_steps=3), params.replace(max_steps=2), params])
    out = c.vrun(pb, keys)
    # each batch row equals the unbatched run with its own params and key
    assert_trees_equal(tree_index(out, 2), c.run(params, keys[2]))
    done = np.asarray(out["terminated"] | out["truncated"])
    assert not np.any(np.asarray(out["terminated"])[:2]) or name.startswith(("tj", "traffic"))
    # exactly max_steps transitions per episode (not max_steps + 1), counter resets
    if not np.any(np.asarray(out["terminated"])[:2]):
        assert done[0].tolist() == [False, False, True, False, False, True, False]
        assert np.asarray(out["step"][0]).tolist() == [1, 2, 0, 1, 2, 0, 1]
        assert done[1].tolist() == [False, True] * 3 + [False]
        for team in env.teams:
            o, f = np.asarray(out["obs"][team][0]), np.asarray(out["final_obs"][team][0])
            np.testing.assert_array_equal(o[~done[0]], f[~done[0]])
    for team in env.teams:
        assert out["obs"][team].shape[:2] == (3, ROLLOUT_STEPS)


@pytest.mark.parametrize("name", NAMES)
def test_determinism_for_a_fixed_key(name):
    c = compiled(name)
    a = c.run(c.params, jax.random.key(6))
    b = c.run(c.params, jax.random.key(6))
    assert_trees_equal(a, b)
    assert not trees_equal(a, c.run(c.params, jax.random.key(7)))


@pytest.mark.parametrize("name", NAMES)
def test_bad_actions_raise_clear_errors_at_trace_time(name):
    c = compiled(name)
    env, params = c.env, c.params
    _, state = jax.eval_shape(env.reset, jax.random.key(0), params)
    good = env.sample_actions(jax.random.key(10))
    team = env.teams[0]
    key = jax.random.key(0)

    def trace(actions):
        return jax.eval_shape(lambda s, a: env.step(key, s, a, params), state, actions)

    with pytest.raises(ValueError, match="do not match teams"):
        trace({**good, "nobody": good[team]})
    with pytest.raises(TypeError, match="dict"):
        trace([good[t] for t in env.teams])
    with pytest.raises(ValueError, match=team):
        trace({**good, team: jnp.concatenate([good[team], good[team][:1]])})
    wrong = jnp.float32 if jnp.issubdtype(good[team].dtype, jnp.integer) else jnp.int32
    with pytest.raises(TypeError, match="dtype"):
        trace({**good, team: good[team].astype(wrong)})
