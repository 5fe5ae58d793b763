"""Reusable conformance helpers for any ``envs.MultiAgentEnv``.

``test_conformance.py`` applies them to every registered environment; other
environment test files can import them too (``from env_conformance import ...``).
Actions always come from ``env.sample_actions`` so each environment's own
action spaces (Box or Discrete) are respected. Compilation dominates the cost
on CPU, so each environment gets exactly two jitted functions (``compiled``)."""

from __future__ import annotations

from functools import lru_cache
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import envs

#: steps of the random rollout used by the conformance checks
ROLLOUT_STEPS = 7


def tree_stack(trees: list[Any]) -> Any:
    """Stack pytrees with identical structure along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def tree_index(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


def random_episode(env, params, key, num_steps: int = ROLLOUT_STEPS) -> dict[str, Any]:
    """``reset`` then a ``lax.scan`` of ``num_steps`` auto-resetting ``step`` calls
    with ``env.sample_actions``.

    Returns a dict: ``obs0``, ``state0`` (the reset), and per step stacked on a
    leading ``[T]``: ``actions``, ``obs``, ``rewards``, ``terminated``,
    ``truncated``, ``final_obs`` (``info["final_observation"]``), ``step``
    (``state.step`` after the call)."""
    k_reset, k_run = jax.random.split(key)
    obs0, state0 = env.reset(k_reset, params)

    def body(s, k):
        k_act, k_step = jax.random.split(k)
        a = env.sample_actions(k_act)
        obs, s, r, term, trunc, info = env.step(k_step, s, a, params)
        out = dict(
            actions=a,
            obs=obs,
            rewards=r,
            terminated=term,
            truncated=trunc,
            final_obs=info["final_observation"],
            step=s.step,
        )
        return s, out

    _, out = jax.lax.scan(body, state0, jax.random.split(k_run, num_steps))
    return dict(obs0=obs0, state0=state0, **out)


@lru_cache(maxsize=None)
def compiled(name: str) -> SimpleNamespace:
    """``env``, ``params`` and two jitted functions of ``envs.make(name)``, shared
    by the tests: ``run(params, key)`` = ``random_episode`` and ``vrun`` = the
    same vmapped over a batch of params *and* keys."""
    env, params = envs.make(name)
    run = jax.jit(lambda p, k: random_episode(env, p, k))
    vrun = jax.jit(jax.vmap(lambda p, k: random_episode(env, p, k)))
    return SimpleNamespace(env=env, params=params, run=run, vrun=vrun)


def check_spaces(env, obs, actions, rewards) -> None:
    """Per-step ``obs``/``actions``/``rewards`` (leading ``[T]`` axis) agree with
    the declared teams and spaces."""
    assert set(obs) == set(env.teams) and set(rewards) == set(env.teams) and set(actions) == set(env.teams)
    for team in env.teams:
        n = env.num_agents(team)
        space, a_space = env.observation_space(team), env.action_space(team)
        t = obs[team].shape[0]
        assert obs[team].shape == (t, n, *space.shape), (team, obs[team].shape)
        assert obs[team].dtype == space.dtype
        assert bool(jnp.all(jnp.isfinite(obs[team])))
        assert actions[team].shape == (t, n, *a_space.shape)
        assert actions[team].dtype == a_space.dtype
        flat = actions[team].reshape(t * n, *a_space.shape)
        assert bool(jax.vmap(a_space.contains)(flat).all())
        assert rewards[team].shape == (t, n) and rewards[team].dtype == jnp.float32


def trees_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def assert_trees_equal(a, b) -> None:
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
