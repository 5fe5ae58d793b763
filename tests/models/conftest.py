"""Shared fixtures for the model tests: tiny configs and one cached harness per model.

Tests that take a ``model_key`` argument are run once per entry of
:data:`CONFIGS`. Compiling is what costs time on CPU, so every model's
parameters and jitted step are built once per session and reused.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.models import make

N, OBS, ACT = 4, 5, 3
# distinct widths everywhere, so a transposed weight or a swapped axis cannot go unnoticed
W = dict(encoder_units=6, lstm_units=7)

CONFIGS: dict[str, tuple[str, dict]] = {
    "sarnet": ("sarnet", dict(W, query_units=4, value_units=5, action_units=8)),
    "tarmac": ("tarmac", dict(W, key_units=4, value_units=5, rounds=2)),
    "commnet": ("commnet", W),
    "ic3net:gumbel": ("ic3net", dict(W, gate="learned", gate_mode="gumbel")),
    "ic3net:sample": ("ic3net", dict(W, gate="learned", gate_mode="sample")),
    "ic3net:always": ("ic3net", dict(W, gate="always")),
    "rmaddpg": ("rmaddpg", W),
}

# Variants whose parameter trees equal another's reuse its initialised parameters
# (each compiled initialiser costs seconds of CPU).
SAME_PARAMS = {"ic3net:sample": "ic3net:gumbel", "ic3net:always": "commnet"}


def pytest_generate_tests(metafunc):
    if "model_key" in metafunc.fixturenames:
        metafunc.parametrize("model_key", list(CONFIGS))


@functools.cache
def _initial_params(key: str):
    name, config = CONFIGS[key]
    model = make(name, **config)
    if key in SAME_PARAMS:
        params = _initial_params(SAME_PARAMS[key])
        expected = jax.eval_shape(lambda k: model.init(k, OBS, ACT, N), jax.random.key(0))
        assert jax.tree.map(lambda x: (x.shape, x.dtype), params) == jax.tree.map(
            lambda x: (x.shape, x.dtype), expected
        )
        return params
    return model.init(jax.random.key(0), OBS, ACT, N)


class Harness:
    """A model with fixed, perturbed parameters and a jitted step that counts its traces."""

    def __init__(self, key: str):
        name, config = CONFIGS[key]
        self.model = make(name, **config)
        self.communicates = name not in ("rmaddpg", "none")
        # perturb the parameters so that biases are non-zero and attention is not uniform
        # (in numpy: eager jax ops would each compile once per leaf shape)
        rng = np.random.default_rng(1)
        self.params = jax.tree.map(
            lambda x: jnp.asarray(np.asarray(x) + 0.3 * rng.normal(size=x.shape), jnp.float32), _initial_params(key)
        )
        self.traces = 0

        def step(params, carry, obs, alive, key, train):
            self.traces += 1
            return self.model.apply(params, carry, obs, alive, key, train)

        self.step = jax.jit(step, static_argnames="train")

    def random_carry(self, batch_shape, seed):
        """A non-zero carry: gate leaves are 0/1 decisions, the rest continuous states."""
        zero = self.model.initial_carry(batch_shape, N)
        rng = np.random.default_rng(seed)
        return jax.tree_util.tree_map_with_path(
            lambda path, x: jnp.asarray(
                rng.integers(0, 2, x.shape) if "gate" in jax.tree_util.keystr(path) else 0.5 * rng.normal(size=x.shape),
                jnp.float32,
            ),
            zero,
        )


@functools.cache
def _harness(key: str) -> Harness:
    return Harness(key)


@pytest.fixture(scope="session")
def harness():
    """``harness(key) -> Harness``, cached for the whole session."""
    return _harness


@pytest.fixture(scope="session")
def model_configs():
    return CONFIGS
