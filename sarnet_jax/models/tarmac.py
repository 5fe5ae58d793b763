"""TarMAC: targeted multi-agent communication (Das et al., ICML 2019).

Per step, for every round ``r = 1..rounds`` (``traffic_junction.md`` §3):
each sender ``j`` emits a signature ``k_j = W_k h_j`` (``key_units``, 32) and a
value ``v_j = W_v h_j`` (``value_units``, 32) from its hidden state before the
round (the previous step's ``h`` in round 1); each receiver forms a query
``q_i = W_q h_i``; ``α_ij = softmax_j(q_i·k_j / sqrt(d_k))`` over live senders,
self included; ``msg_i = Σ_j α_ij v_j``; then ``(h, c) = LSTM(x + C·msg, (h, c))``
with ``x = ReLU(W o)``. Logits and value are linear maps of the final ``h``.

The LSTM input ``x + C·msg`` follows the IC3Net/MAGIC TarMAC lineage (the
same form as CommNet), so the baselines differ only in how the message is
formed. Dead senders are masked before the softmax and a dead receiver gets a
zero message. ``attention`` in the output is the last round's.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp

from sarnet_jax.models._interface import (
    attention_scale,
    build_model,
    check_keep_prob,
    check_obs_layout,
    check_positive_ints,
    dropout_streams,
)
from sarnet_jax.models.base import Model, ModelOutput
from sarnet_jax.models.layers import (
    LSTMCarry,
    ObsLayout,
    RecurrentCore,
    dense,
    masked_softmax,
    message_lstm_step,
    pair_mask,
    policy_heads,
)
from sarnet_jax.validation import check_int


@dataclass(frozen=True)
class TarMACConfig:
    """TarMAC hyperparameters."""

    encoder_units: int = 128
    """Pre-encoder width (also the width ``C`` projects messages to)."""
    lstm_units: int = 128
    """LSTM width."""
    key_units: int = 32
    """Signature/query width ``d_k``; logits are scaled by ``1/sqrt(d_k)``. 32 as the
    original SARNet code's TarMAC (``tarmac_query``/``tarmac_keyval``, 128→32, scale
    1/√32), whose numbers the paper reports; the TarMAC paper's own traffic-junction
    setting uses 16 (``key_units=16``)."""
    value_units: int = 32
    """Message value width."""
    rounds: int = 1
    """Communication rounds per environment step (the LSTM steps once per round)."""
    message_keep: float = 1.0
    """Dropout keep probability on each received message, train only (1: none, as
    the original; a deviation otherwise, the counterpart of SARNet's ``read_keep``)."""
    head_units: int = 0
    """A ReLU layer of this width under the logits and value heads (0: none, the
    heads linear in ``h`` as the original; a deviation otherwise, the counterpart
    of SARNet's action unit)."""
    obs_layout: ObsLayout | None = None
    """A compact observation's layout (set by the trainers from the environment's
    ``compact_layout()``); None: the observation is the one-hot/dense layout itself."""

    def __post_init__(self) -> None:
        check_positive_ints(self, "encoder_units", "lstm_units", "key_units", "value_units", "rounds")
        check_keep_prob(self, "message_keep")
        check_int(self.head_units, "head_units", minimum=0, owner=type(self).__name__)
        check_obs_layout(self)


class TarMACMessage(nn.Module):
    """Soft targeted attention: ``h [..., N, H]`` -> ``(msg [..., N, d_v], α [..., N, N])``."""

    key_units: int
    value_units: int

    @nn.compact
    def __call__(self, h: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
        q = dense(self.key_units, "query")(h)
        k = dense(self.key_units, "signature")(h)
        v = dense(self.value_units, "value")(h)
        attention = masked_softmax(jnp.einsum("...id,...jd->...ij", q, k) * attention_scale(self.key_units), mask)
        return jnp.einsum("...ij,...jd->...id", attention, v), attention


class TarMACCell(nn.Module):
    """One TarMAC step for all agents; see the module docstring."""

    config: TarMACConfig
    action_dim: int

    @nn.compact
    def __call__(
        self, carry: LSTMCarry, obs: jax.Array, alive: jax.Array, train: bool, gate_action: jax.Array | None
    ) -> tuple[LSTMCarry, ModelOutput]:
        cfg = self.config
        core = RecurrentCore(cfg.encoder_units, cfg.lstm_units, cfg.obs_layout, name="core")
        message = TarMACMessage(cfg.key_units, cfg.value_units, name="message")
        mask = pair_mask(alive, include_self=True)
        h, c, attention = message_lstm_step(
            core,
            lambda h: message(h, mask),
            dense(cfg.encoder_units, "message_proj"),
            core.encode(obs),
            carry.h,
            carry.c,
            cfg.rounds,
            message_keep=cfg.message_keep,
            train=train,
        )
        logits, value = policy_heads(h, self.action_dim, cfg.head_units)
        return LSTMCarry(h=h, c=c), ModelOutput(logits=logits, value=value, attention=attention)


def make_tarmac(**config) -> Model:
    """Build TarMAC; keyword arguments are :class:`TarMACConfig` fields."""
    cfg = TarMACConfig(**config)
    return build_model(
        "tarmac",
        cfg,
        lambda action_dim: TarMACCell(cfg, action_dim),
        LSTMCarry,
        {"h": cfg.lstm_units, "c": cfg.lstm_units},
        rng_streams=dropout_streams(cfg.message_keep),
    )
