"""Recurrent MADDPG actor without communication (registered as ``rmaddpg``, alias ``none``).

The original ``ddpg`` baseline (``sarnet_original.md`` §3): the shared
pre-encoder (Dense ReLU) and LSTM of every model, then a single linear action
head on ``h``. Parameters are shared by the team; agents only see their own
observation history.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.linen as nn
import jax

from sarnet_jax.models._interface import build_model, check_obs_layout, check_positive_ints
from sarnet_jax.models.base import Model, ModelOutput
from sarnet_jax.models.layers import LSTMCarry, ObsLayout, RecurrentCore, policy_heads


@dataclass(frozen=True)
class RMADDPGConfig:
    """Widths of the communication-free recurrent actor."""

    encoder_units: int = 128
    """Pre-encoder width (Dense + ReLU on the observation)."""
    lstm_units: int = 128
    """LSTM hidden/cell width (``--gru-units`` in the original)."""
    obs_layout: ObsLayout | None = None
    """A compact observation's layout (set by the trainers from the environment's
    ``compact_layout()``); None: the observation is the one-hot/dense layout itself."""

    def __post_init__(self) -> None:
        check_positive_ints(self, "encoder_units", "lstm_units")
        check_obs_layout(self)


class RMADDPGCell(nn.Module):
    """One step: ``h, c = LSTM(ReLU(W o), (h, c))``; ``logits = W_a h``; ``value = w_v h``."""

    config: RMADDPGConfig
    action_dim: int

    @nn.compact
    def __call__(
        self, carry: LSTMCarry, obs: jax.Array, alive: jax.Array, train: bool, gate_action: jax.Array | None
    ) -> tuple[LSTMCarry, ModelOutput]:
        core = RecurrentCore(self.config.encoder_units, self.config.lstm_units, self.config.obs_layout, name="core")
        h, c = core.step(core.encode(obs), carry.h, carry.c)
        logits, value = policy_heads(h, self.action_dim)
        return LSTMCarry(h=h, c=c), ModelOutput(logits=logits, value=value)


def make_rmaddpg(**config) -> Model:
    """Build the no-communication model; keyword arguments are :class:`RMADDPGConfig` fields."""
    cfg = RMADDPGConfig(**config)
    return build_model(
        "rmaddpg",
        cfg,
        lambda action_dim: RMADDPGCell(cfg, action_dim),
        LSTMCarry,
        {"h": cfg.lstm_units, "c": cfg.lstm_units},
    )
