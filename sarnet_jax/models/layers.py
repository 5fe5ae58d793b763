"""Building blocks shared by every communication architecture.

All blocks work on arrays with arbitrary leading axes ``[..., N, ·]`` where
``N`` is the agent axis; the agent axis is never looped over in Python.
Initialisers follow the original TF code (``sarnet_original.md`` §2.1):
Glorot-uniform weights, zero biases, LSTM forget bias 1.0 added to the
forget-gate pre-activation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

glorot = nn.initializers.glorot_uniform()
zeros = nn.initializers.zeros

# Masked logits are replaced by this before the softmax; it is finite so a
# fully masked row gives uniform (then zeroed) weights instead of NaNs.
_MASKED_LOGIT = -1e30


@struct.dataclass
class LSTMCarry:
    """Recurrent state of the models whose only memory is the LSTM.

    - ``h``: ``[*batch, N, lstm_units]`` hidden state (the LSTM output);
    - ``c``: ``[*batch, N, lstm_units]`` cell state.
    """

    h: jax.Array
    c: jax.Array


def dense(features: int, name: str) -> nn.Dense:
    """Glorot-uniform / zero-bias dense layer (TF ``fully_connected`` and ``ops.linear``)."""
    return nn.Dense(features, kernel_init=glorot, bias_init=zeros, name=name)


def vector_glorot(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> jax.Array:
    """Glorot-uniform for a 1-output linear map stored as a vector ``[d]``.

    TF ``ops.linear`` with one output keeps the weight as ``(d,)``; its Xavier
    limit is that of a ``(d, 1)`` matrix, ``sqrt(6 / (d + 1))``.
    """
    (d,) = shape
    limit = jnp.sqrt(6.0 / (d + 1))
    return jax.random.uniform(key, shape, dtype, -limit, limit)


def policy_heads(features: jax.Array, action_dim: int, hidden_units: int = 0) -> tuple[jax.Array, jax.Array]:
    """The linear action and value heads every model ends with.

    ``features: [..., N, d]`` -> ``(logits [..., N, action_dim], value [..., N])``.
    ``hidden_units > 0``: both heads read ``ReLU(W features + b)`` (a layer
    ``head_hidden`` of that width) instead of ``features``. Must be called
    inside a compact module: it creates the top-level ``logits`` and ``value``
    layers the interface reads ``action_dim`` from.
    """
    if hidden_units:
        features = nn.relu(dense(hidden_units, "head_hidden")(features))
    return dense(action_dim, "logits")(features), dense(1, "value")(features)[..., 0]


@dataclass(frozen=True)
class ObsLayout:
    """How a compact observation ``[..., M]`` stands for a one-hot one
    ``[..., onehot_dim]`` (the traffic junction's ``compact_obs=True``, see
    ``TrafficJunction.compact_layout``).

    - ``scaled``: ``(column, row)`` pairs: one-hot entry ``row`` holds the
      compact ``column``'s value (a scalar, or a car count added to a fixed row);
    - ``indexed``: ``(column, offset, size)`` triples: the compact ``column``
      holds an index ``v`` in ``[0, size)``, a one at one-hot entry
      ``offset + v``; ``v < 0`` (a dead slot) sets nothing.

    Every compact column is named once; one-hot rows may be named by several
    entries (their values add), as a car count adds to a cell's one-hot."""

    width: int
    onehot_dim: int
    scaled: tuple[tuple[int, int], ...]
    indexed: tuple[tuple[int, int, int], ...]

    def __post_init__(self) -> None:
        # lists (a JSON round trip) become tuples: the layout is a static, hashable module field
        object.__setattr__(self, "scaled", tuple(tuple(int(x) for x in e) for e in self.scaled))
        object.__setattr__(self, "indexed", tuple(tuple(int(x) for x in e) for e in self.indexed))
        if any(len(e) != 2 for e in self.scaled) or any(len(e) != 3 for e in self.indexed):
            raise ValueError("ObsLayout: scaled holds (column, row) pairs and indexed (column, offset, size) triples")
        for field in ("width", "onehot_dim"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ObsLayout.{field} must be a positive int, got {value!r}")
        cols = [c for c, _ in self.scaled] + [c for c, _, _ in self.indexed]
        if sorted(cols) != list(range(self.width)):
            raise ValueError(f"ObsLayout: the columns {sorted(cols)} must name each of 0..{self.width - 1} once")
        if any(size < 1 for _, _, size in self.indexed):
            raise ValueError(f"ObsLayout: every indexed size must be >= 1, got {self.indexed}")
        spans = [(row, row + 1) for _, row in self.scaled] + [(o, o + size) for _, o, size in self.indexed]
        if any(lo < 0 or hi > self.onehot_dim for lo, hi in spans):
            raise ValueError(f"ObsLayout: every one-hot row must lie in [0, {self.onehot_dim})")

    def expand(self, obs: jax.Array) -> jax.Array:
        """``[..., width] -> [..., onehot_dim]``: the one-hot layout this compact one stands for."""
        out = jnp.zeros(obs.shape[:-1] + (self.onehot_dim,), obs.dtype)
        for col, row in self.scaled:
            out = out.at[..., row].add(obs[..., col])
        for col, offset, size in self.indexed:
            v = obs[..., col].astype(jnp.int32)
            # one_hot(-1) is all zeros: a negative (dead) or out-of-range index sets nothing
            row = jnp.where((v >= 0) & (v < size), offset + v, -1)
            out = out + jax.nn.one_hot(row, self.onehot_dim, dtype=obs.dtype)
        return out


class IndexedDense(nn.Module):
    """``W expand(o) + b`` for a compact observation ``o`` (:class:`ObsLayout`),
    without building the one-hot vector: the scaled columns are a small matmul
    with their kernel rows, the indexed ones a gather of the row they select.

    Its parameters are those of :func:`dense` over the one-hot width
    (``kernel: [onehot_dim, features]``, ``bias: [features]``, the same
    initialisers and draw order), so one parameter pytree serves both layouts."""

    features: int
    layout: ObsLayout

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        layout = self.layout
        kernel = self.param("kernel", glorot, (layout.onehot_dim, self.features))
        bias = self.param("bias", zeros, (self.features,))
        out = bias
        if layout.scaled:
            cols, rows = (np.asarray(x) for x in zip(*layout.scaled))
            out = out + obs[..., cols] @ kernel[rows]
        if layout.indexed:
            cols, offsets, sizes = (np.asarray(x) for x in zip(*layout.indexed))
            value = obs[..., cols]  # [..., I]
            index = value.astype(jnp.int32)
            # as in expand: a negative (dead) or out-of-range index selects no row
            valid = (index >= 0) & (index < sizes)
            rows = offsets + jnp.clip(index, 0, sizes - 1)
            picked = jnp.where(valid[..., None], kernel[rows], 0.0)  # [..., I, features]
            out = out + jnp.sum(picked, axis=-2)
        return out


class PreEncoder(nn.Module):
    """``x = ReLU(W_pre o + b_pre)``: ``[..., N, obs_dim] -> [..., N, units]``.

    With ``layout`` the observation is compact (``[..., N, layout.width]``)
    and ``W_pre`` is read through :class:`IndexedDense`: the same function of
    the same parameters as the one-hot layout, fewer operations."""

    units: int
    layout: ObsLayout | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        if self.layout is None:
            return nn.relu(dense(self.units, "dense")(obs))
        return nn.relu(IndexedDense(self.units, self.layout, name="dense")(obs))


class LSTMCell(nn.Module):
    """TF1 ``LSTMCell`` semantics: one kernel over ``[x; h]``, gate order
    (i, j, f, o), ``forget_bias`` added to the forget pre-activation, tanh.

    ``x: [..., in]``, ``h, c: [..., units]`` -> ``(h', c')``, each ``[..., units]``.
    """

    units: int
    forget_bias: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array, h: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array]:
        z = dense(4 * self.units, "gates")(jnp.concatenate([x, h], axis=-1))
        i, j, f, o = jnp.split(z, 4, axis=-1)
        c_new = nn.sigmoid(f + self.forget_bias) * c + nn.sigmoid(i) * jnp.tanh(j)
        h_new = nn.sigmoid(o) * jnp.tanh(c_new)
        return h_new, c_new


class RecurrentCore(nn.Module):
    """The thought-unit trunk every model shares: pre-encoder then LSTM.

    ``extra`` (optional, ``[..., N, encoder_units]``) is added to the encoding
    before the LSTM: this is how CommNet/IC3Net/TarMAC feed ``C·message``.
    """

    encoder_units: int
    lstm_units: int
    #: a compact observation's layout (:class:`ObsLayout`), or None for the one-hot layout
    obs_layout: ObsLayout | None = None

    def setup(self) -> None:
        self.encoder = PreEncoder(self.encoder_units, self.obs_layout)
        self.lstm = LSTMCell(self.lstm_units)

    def encode(self, obs: jax.Array) -> jax.Array:
        return self.encoder(obs)

    def step(self, x: jax.Array, h: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array]:
        return self.lstm(x, h, c)


def pair_mask(alive: jax.Array, include_self: bool) -> jax.Array:
    """Receiver-by-sender mask ``bool[..., N, N]``: both alive (and ``i != j``
    unless ``include_self``). Dead agents neither send nor receive."""
    mask = alive[..., :, None] & alive[..., None, :]
    if not include_self:
        n = alive.shape[-1]
        mask = mask & ~jnp.eye(n, dtype=bool)
    return mask


def masked_softmax(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Softmax over the last (sender) axis restricted to ``mask``.

    Masked entries get weight exactly 0, and a row with no unmasked entry is all
    zeros (a receiver without live senders gets a zero message).
    """
    weights = jax.nn.softmax(jnp.where(mask, logits, _MASKED_LOGIT), axis=-1)
    return jnp.where(mask, weights, 0.0)


def mean_of_senders(values: jax.Array, send: jax.Array, mask: jax.Array, count: jax.Array) -> jax.Array:
    """``m_i = Σ_j mask_ij send_j v_j / max(count_i, 1)``.

    ``values: [..., N, d]``, ``send: [..., N]`` (sender weight, e.g. a gate),
    ``mask: bool[..., N, N]``, ``count: [..., N]`` the divisor per receiver.
    """
    weights = mask.astype(values.dtype) * send[..., None, :]
    summed = jnp.einsum("...ij,...jd->...id", weights, values)
    return summed / jnp.maximum(count, 1.0)[..., None]


def message_lstm_step(
    core: RecurrentCore,
    message_fn: Callable[[jax.Array], tuple[jax.Array, jax.Array | None]],
    project: nn.Module | Sequence[nn.Module],
    x: jax.Array,
    h: jax.Array,
    c: jax.Array,
    rounds: int,
    message_keep: float = 1.0,
    train: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array | None]:
    """The IC3Net-lineage recurrence shared by TarMAC, CommNet and IC3Net.

    Each round forms messages from the hidden states *before* it (so at the
    first round, the previous step's ``h``: a one-step message delay), then
    steps the LSTM on ``x + C·message`` from the running ``(h, c)``. With
    ``rounds > 1`` the LSTM is stepped once per round with the same encoding.

    ``message_fn(h) -> (message [..., N, d], attention [..., N, N] | None)``;
    ``project`` is the learned map ``C`` from ``d`` to the encoder width: one
    module shared by every round (TarMAC), or a sequence of ``rounds``, one per
    round (IC3Net's ``C_k`` per communication pass).
    ``message_keep < 1`` with ``train=True``: inverted dropout on each received
    message before ``C`` (linen stream ``"dropout"``, a fresh mask per round),
    the counterpart of SARNet's dropout on its read vector; a deviation from
    the baselines' originals, which have none. Returns the final ``(h, c)``
    and the last round's attention.
    """
    attention = None
    drop = (
        nn.Dropout(1.0 - message_keep, deterministic=not train, name="message_dropout") if message_keep < 1.0 else None
    )
    projections = list(project) if isinstance(project, Sequence) else [project] * rounds
    if len(projections) != rounds:
        raise ValueError(f"message_lstm_step: {len(projections)} projections for {rounds} rounds")
    for proj in projections:
        message, attention = message_fn(h)
        if drop is not None:
            message = drop(message)
        h, c = core.step(x + proj(message), h, c)
    return h, c, attention
