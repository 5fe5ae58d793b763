"""A toy runner state for the checkpoint and host-loop tests (test-only)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Toy:
    x: jax.Array
    key: jax.Array
    count: jax.Array


def fresh(size: int) -> Toy:
    """A fresh toy state with ``x: [size]`` zeros."""
    return Toy(jnp.zeros(size), jax.random.key(1), jnp.int32(0))
