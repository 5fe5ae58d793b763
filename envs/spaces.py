"""Minimal, jittable observation and action spaces.

Spaces describe one agent of a team: ``shape`` excludes the leading agent axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Box:
    """A box ``[low, high]`` of a fixed shape and dtype."""

    low: float
    high: float
    shape: tuple[int, ...]
    dtype: jnp.dtype = jnp.float32

    def sample(self, key: jax.Array, batch_shape: tuple[int, ...] = ()) -> jax.Array:
        """Uniform draws of shape ``[*batch_shape, *shape]`` (infinite bounds
        clipped to ±1), one random call for the whole batch."""
        low = jnp.maximum(self.low, -1.0) if np.isinf(self.low) else self.low
        high = jnp.minimum(self.high, 1.0) if np.isinf(self.high) else self.high
        return jax.random.uniform(key, (*batch_shape, *self.shape), self.dtype, low, high)

    def contains(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        ok_shape = x.shape == self.shape
        return jnp.logical_and(ok_shape, jnp.all((x >= self.low) & (x <= self.high)))


@dataclass(frozen=True)
class Discrete:
    """Integers ``0 .. n-1``."""

    n: int
    shape: tuple[int, ...] = ()
    dtype: jnp.dtype = jnp.int32

    def sample(self, key: jax.Array, batch_shape: tuple[int, ...] = ()) -> jax.Array:
        """Uniform integers of shape ``[*batch_shape, *shape]``, one random
        call for the whole batch."""
        return jax.random.randint(key, (*batch_shape, *self.shape), 0, self.n, self.dtype)

    def contains(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        ok_shape = x.shape == self.shape
        return jnp.logical_and(ok_shape, jnp.all((x >= 0) & (x < self.n)))
