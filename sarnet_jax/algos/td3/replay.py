"""Pure-JAX FIFO replay of trajectory chunks, with optional prioritisation.

An *item* is one environment's ``chunk_len``-step chunk together with the
actor and critic recurrent states before its first step and after it (the
stored-state scheme of the original, no burn-in). Items are any pytree whose
leaves have a leading item axis; the buffer holds them as ``[capacity, ...]``.

Prioritised replay keeps one priority array per agent, ``[N, capacity]``
(each agent samples its own minibatch, as the original's per-agent trees).
Sampling is ``jax.random.choice`` with probabilities ``p_i / Σ p``, O(capacity)
per draw batch, which is cheap next to the update itself. Empty slots have
priority 0 and are never drawn; new items get the running maximum priority.
Importance weights are ``w_i = (size · P(i))^(−β) / max_j w_j`` with the
maximum over the filled slots.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayState:
    """Buffer contents and bookkeeping.

    - ``data``: item pytree, leaves ``[capacity, ...]``.
    - ``size``: int32, filled slots (≤ capacity); ``ptr``: int32, next write slot.
    - ``priorities``: ``float32[N, capacity]`` per-agent priorities (already
      raised to α), 0 for empty slots; ``max_priority``: ``float32[N]``.
    """

    data: Any
    size: jax.Array
    ptr: jax.Array
    priorities: jax.Array
    max_priority: jax.Array

    @property
    def capacity(self) -> int:
        return self.priorities.shape[-1]


def replay_init(item: Any, capacity: int, num_agents: int) -> ReplayState:
    """Empty buffer for items shaped like ``item`` (one item, no leading axis)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), item)
    return ReplayState(
        data=data,
        size=jnp.int32(0),
        ptr=jnp.int32(0),
        priorities=jnp.zeros((num_agents, capacity), jnp.float32),
        max_priority=jnp.ones((num_agents,), jnp.float32),
    )


def replay_add(buffer: ReplayState, items: Any) -> ReplayState:
    """Write a batch of items (leaves ``[M, ...]``, M ≤ capacity) FIFO.

    The oldest items are overwritten once the buffer is full; new items get
    every agent's current maximum priority."""
    num = jax.tree.leaves(items)[0].shape[0]
    capacity = buffer.capacity
    slots = (buffer.ptr + jnp.arange(num, dtype=jnp.int32)) % capacity
    data = jax.tree.map(lambda d, x: d.at[slots].set(x.astype(d.dtype)), buffer.data, items)
    priorities = buffer.priorities.at[:, slots].set(buffer.max_priority[:, None])
    return buffer.replace(
        data=data,
        size=jnp.minimum(buffer.size + num, capacity),
        ptr=(buffer.ptr + num) % capacity,
        priorities=priorities,
    )


def sample_probabilities(buffer: ReplayState) -> jax.Array:
    """``float32[N, capacity]`` prioritised sampling probabilities per agent."""
    return buffer.priorities / jnp.sum(buffer.priorities, axis=-1, keepdims=True)


def importance_weights(buffer: ReplayState, indices: jax.Array, beta: jax.Array | float) -> jax.Array:
    """``float32[N, B]`` IS weights ``(size·P(i))^(−β) / max_j (size·P(j))^(−β)``
    for per-agent ``indices: int32[N, B]``."""
    probs = sample_probabilities(buffer)
    size = buffer.size.astype(jnp.float32)
    filled = jnp.arange(buffer.capacity) < buffer.size
    min_prob = jnp.min(jnp.where(filled[None, :], probs, jnp.inf), axis=-1, keepdims=True)
    picked = jnp.take_along_axis(probs, indices, axis=-1)
    return (size * picked) ** (-beta) / (size * min_prob) ** (-beta)


def replay_sample_indices(buffer: ReplayState, key: jax.Array, batch_size: int, prioritized: bool) -> jax.Array:
    """``int32[N, batch_size]``: each agent's own minibatch, with replacement.

    Uniform over the filled slots, or proportional to the priorities."""
    num_agents = buffer.priorities.shape[0]
    keys = jax.random.split(key, num_agents)
    if prioritized:
        probs = sample_probabilities(buffer)
        draw = lambda k, p: jax.random.choice(k, buffer.capacity, (batch_size,), replace=True, p=p)
        return jax.vmap(draw)(keys, probs).astype(jnp.int32)
    draw = lambda k: jax.random.randint(k, (batch_size,), 0, buffer.size, jnp.int32)
    return jax.vmap(draw)(keys)


def replay_gather(buffer: ReplayState, indices: jax.Array) -> Any:
    """Items at ``indices`` (any integer shape S): leaves ``[*S, ...]``."""
    return jax.tree.map(lambda d: d[indices], buffer.data)


def replay_update_priorities(buffer: ReplayState, indices: jax.Array, priorities: jax.Array) -> ReplayState:
    """Set agent ``p``'s priority of ``indices[p]`` to ``priorities[p]``
    (both ``[N, B]``, already raised to α); tracks the running maximum."""
    rows = jnp.arange(indices.shape[0])[:, None]
    new = buffer.priorities.at[rows, indices].set(priorities)
    return buffer.replace(priorities=new, max_priority=jnp.maximum(buffer.max_priority, jnp.max(priorities, axis=-1)))
