"""SARNet: structured attentive reasoning (Rangwala & Williams, NeurIPS 2020).

The cell as the original code computes it (``sarnet_original.md`` §2.2), for
agent ``i`` of a team of ``N`` at step ``t``; every step below is computed for
all agents jointly on the agent axis:

1. Thought unit: ``x_i = ReLU(W_pre o_i + b)``, ``(h_i, c_i) = LSTM(x_i, (h_i, c_i)^{t-1})``,
   ``q_i = W_q h_i + b_q``, ``k_i = W_k h_i + b_k``, ``v_i = W_v h_i + b_v`` from the
   *current* ``h`` (messages are same-step).
2. Question unit: ``s_ij = w·(q_i ⊙ k_j) + b`` (``attention="lin"``) or
   ``q_i·k_j`` (``attention="dot"``, TarMAC-style ablation);
   ``α_ij = softmax_j(s_ij / sqrt(d_q))`` over live teammates including self.
3. Memory unit: ``m̃ = dropout(m_i^{t-1})``, ``u_ij = W_r(m̃ ⊙ v_j + v_j) + b_r``
   (``feed_interactions=True``) or ``W_r(m̃ ⊙ v_j) + b_r + v_j``;
   ``r_i = Σ_j α_ij u_ij``; ``m_i^t = W_m dropout(r_i) + b_m``.
4. Action unit: ``z_i = ReLU(W_1 [h_i; m_i^t] + b_1)``; ``logits = W_2 z_i + b_2``;
   ``value = w_v z_i + b_v``.

Because ``W_r`` is linear, ``r_i = W_r((1 + m̃_i) ⊙ Σ_j α_ij v_j) + (Σ_j α_ij) b_r``:
the pairwise ``u_ij`` are never materialised (``[..., N, N, d]`` would cost N×
the memory); the test checks this against the pairwise formula.

Masks: dead senders are excluded before the softmax, dead receivers get
``α_i· = 0``, so their read vector is 0 (and their memory ``b_m``).
Dropout (inverted, keep 0.85 by default) is active only with ``train=True``.
``memory=False`` (the no-memory ablation) reads with ``m^{t-1} = 0``, so no
information persists through the memory path.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax.models._interface import (
    attention_scale,
    build_model,
    check_choice,
    check_keep_prob,
    check_obs_layout,
    check_positive_ints,
    dropout_streams,
)
from sarnet_jax.models.base import Model, ModelOutput
from sarnet_jax.models.layers import (
    ObsLayout,
    RecurrentCore,
    dense,
    glorot,
    masked_softmax,
    pair_mask,
    policy_heads,
    vector_glorot,
    zeros,
)
from sarnet_jax.validation import check_float


@dataclass(frozen=True)
class SARNetConfig:
    """SARNet hyperparameters (defaults: the original code's, §1.3)."""

    encoder_units: int = 128
    """Pre-encoder width."""
    lstm_units: int = 128
    """Thought-unit LSTM width."""
    query_units: int = 32
    """Query/key width ``d_q = d_k``; the attention logits are scaled by ``1/sqrt(d_q)``."""
    value_units: int = 32
    """Value width, which is also the memory width ``d_m``."""
    action_units: int = 128
    """Hidden width of the two-layer action unit on ``[h; m]``."""
    memory_keep: float = 0.85
    """Dropout keep probability on the previous memory (train only)."""
    read_keep: float = 0.85
    """Dropout keep probability on the read vector (train only)."""
    attention: str = "lin"
    """``"lin"``: ``w·(q ⊙ k) + b`` (original default); ``"dot"``: ``q·k`` (``--tar-attn`` ablation)."""
    memory: bool = True
    """False: the no-memory ablation, the memory unit reads with ``m^{t-1} = 0``."""
    feed_interactions: bool = True
    """True: ``u = W_r(m ⊙ v + v) + b_r`` (original default); False: ``W_r(m ⊙ v) + b_r + v``."""
    memory_clip: float | None = None
    """Bound on the new memory, ``m^t ← clip(m^t, −c, c)`` elementwise (None: unbounded, the
    original). The memory update is multiplicative in ``m^{t−1}`` (``m ⊙ v``), so once its gain
    exceeds one the memory grows geometrically along an episode; under PPO that produced value
    losses up to 8e27 and a NaN (``experiments.configs.fast_ppo_config``)."""
    obs_layout: ObsLayout | None = None
    """A compact observation's layout (set by the trainers from the environment's
    ``compact_layout()``); None: the observation is the one-hot/dense layout itself."""

    def __post_init__(self) -> None:
        check_obs_layout(self)
        check_positive_ints(self, "encoder_units", "lstm_units", "query_units", "value_units", "action_units")
        check_keep_prob(self, "memory_keep", "read_keep")
        check_choice(self, "attention", ("lin", "dot"))
        if self.memory_clip is not None:
            check_float(self.memory_clip, "memory_clip", low=0.0, low_inclusive=False, owner="SARNetConfig")
        for name in ("memory", "feed_interactions"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SARNetConfig.{name} must be a bool, got {getattr(self, name)!r}")


@struct.dataclass
class SARNetCarry:
    """SARNet recurrent state.

    - ``h``, ``c``: ``[*batch, N, lstm_units]`` thought-unit LSTM state;
    - ``memory``: ``[*batch, N, value_units]`` each agent's memory ``m^{t-1}``.
    """

    h: jax.Array
    c: jax.Array
    memory: jax.Array


class ThoughtProjections(nn.Module):
    """Query, key and value projections of the thought unit: ``h [..., N, H] -> q, k, v``."""

    query_units: int
    value_units: int

    @nn.compact
    def __call__(self, h: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        q = dense(self.query_units, "query")(h)
        k = dense(self.query_units, "key")(h)
        v = dense(self.value_units, "value")(h)
        return q, k, v


class QuestionUnit(nn.Module):
    """Attention of every receiver over its live teammates: ``α [..., N, N]`` (rows sum to 1 or 0)."""

    query_units: int
    mode: str

    @nn.compact
    def __call__(self, q: jax.Array, k: jax.Array, mask: jax.Array) -> jax.Array:
        if self.mode == "lin":
            w = self.param("w", vector_glorot, (self.query_units,))
            b = self.param("b", zeros, ())
            logits = jnp.einsum("...id,...jd,d->...ij", q, k, w) + b
        else:
            logits = jnp.einsum("...id,...jd->...ij", q, k)
        return masked_softmax(logits * attention_scale(self.query_units), mask)


class MemoryUnit(nn.Module):
    """Integrates the attended values into the memory: ``m^t [..., N, d_m]``."""

    value_units: int
    memory_keep: float
    read_keep: float
    feed_interactions: bool
    use_memory: bool
    memory_clip: float | None = None

    @nn.compact
    def __call__(self, prev_memory: jax.Array, v: jax.Array, attention: jax.Array, train: bool) -> jax.Array:
        d = self.value_units
        w_r = self.param("interact_kernel", glorot, (d, d))
        b_r = self.param("interact_bias", zeros, (d,))
        if self.use_memory:
            m_prev = nn.Dropout(1.0 - self.memory_keep, deterministic=not train, name="memory_dropout")(prev_memory)
        else:
            m_prev = jnp.zeros_like(prev_memory)
        attended = jnp.einsum("...ij,...jd->...id", attention, v)  # Σ_j α_ij v_j
        mass = attention.sum(axis=-1, keepdims=True)  # Σ_j α_ij: 1, or 0 without live senders
        if self.feed_interactions:
            read = ((1.0 + m_prev) * attended) @ w_r + mass * b_r
        else:
            read = (m_prev * attended) @ w_r + mass * b_r + attended
        read = nn.Dropout(1.0 - self.read_keep, deterministic=not train, name="read_dropout")(read)
        memory = dense(d, "final")(read)
        if self.memory_clip is not None:  # SARNetConfig.memory_clip: keeps the multiplicative recurrence bounded
            memory = jnp.clip(memory, -self.memory_clip, self.memory_clip)
        return memory


class ActionUnit(nn.Module):
    """``z = ReLU(W [h; m] + b)``: the features the logits and value heads read."""

    units: int

    @nn.compact
    def __call__(self, h: jax.Array, memory: jax.Array) -> jax.Array:
        return nn.relu(dense(self.units, "hidden")(jnp.concatenate([h, memory], axis=-1)))


class SARNetCell(nn.Module):
    """One SARNet step for all agents; see the module docstring."""

    config: SARNetConfig
    action_dim: int

    @nn.compact
    def __call__(
        self, carry: SARNetCarry, obs: jax.Array, alive: jax.Array, train: bool, gate_action: jax.Array | None
    ) -> tuple[SARNetCarry, ModelOutput]:
        cfg = self.config
        core = RecurrentCore(cfg.encoder_units, cfg.lstm_units, cfg.obs_layout, name="core")
        h, c = core.step(core.encode(obs), carry.h, carry.c)
        q, k, v = ThoughtProjections(cfg.query_units, cfg.value_units, name="thought")(h)
        attention = QuestionUnit(cfg.query_units, cfg.attention, name="question")(
            q, k, pair_mask(alive, include_self=True)
        )
        memory = MemoryUnit(
            cfg.value_units,
            cfg.memory_keep,
            cfg.read_keep,
            cfg.feed_interactions,
            cfg.memory,
            cfg.memory_clip,
            name="memory",
        )(carry.memory, v, attention, train)
        z = ActionUnit(cfg.action_units, name="action")(h, memory)
        logits, value = policy_heads(z, self.action_dim)
        out = ModelOutput(logits=logits, value=value, attention=attention, memory=memory)
        return SARNetCarry(h=h, c=c, memory=memory), out


def make_sarnet(**config) -> Model:
    """Build SARNet; keyword arguments are :class:`SARNetConfig` fields."""
    cfg = SARNetConfig(**config)
    return build_model(
        "sarnet",
        cfg,
        lambda action_dim: SARNetCell(cfg, action_dim),
        SARNetCarry,
        {"h": cfg.lstm_units, "c": cfg.lstm_units, "memory": cfg.value_units},
        rng_streams=dropout_streams(cfg.memory_keep, cfg.read_keep),
    )
