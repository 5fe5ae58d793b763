"""The step fingerprint ignores where code lives and sees what it computes."""

import jax.numpy as jnp

from experiments.step_hlo import compiled_hlo, step_hlo


def _scale_then_add(x):
    return x * 2.0 + 1.0


def _scale_then_add_elsewhere(x):
    # the same computation, defined at other lines under another name
    y = x * 2.0
    return y + 1.0


def _scale_then_subtract(x):
    return x * 2.0 - 1.0


def test_fingerprint_ignores_source_locations_and_sees_the_computation():
    x = jnp.ones(4)
    a = compiled_hlo(_scale_then_add, x)
    assert a == compiled_hlo(_scale_then_add_elsewhere, x)
    assert a != compiled_hlo(_scale_then_subtract, x)
    assert "metadata=" not in a and "HloModule m" in a


def test_an_environment_step_fingerprint_is_stable_across_compiles():
    assert step_hlo("simple_spread", {}, num_envs=2) == step_hlo("simple_spread", {}, num_envs=2)
