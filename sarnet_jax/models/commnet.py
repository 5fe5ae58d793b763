"""CommNet (Sukhbaatar et al., 2016) and IC3Net (Singh et al., 2019).

Both are the recurrent CommNet of the IC3Net codebase (``traffic_junction.md``
§2.1–2.2) on the shared trunk: with ``x_i = ReLU(W o_i)``,

    c_i = (g_i / max(n_i, 1)) Σ_{j ≠ i, j alive} g_j h_j^{t-1},   n_i = #{j ≠ i alive}
    (h_i, c_i)^t = LSTM(x_i + C c_i, (h_i, c_i)^{t-1})

with logits and value linear in ``h``. Messages are the *previous* step's
hidden states of the other live **teammates**; a dead receiver gets a zero
message.

- ``foreign_senders`` (CommNet only, off by default): the original SARNet
  code's cross-team message (``sarnet_original.md`` §3 and §8, bug 4). Its
  CommNet sums the previous hidden states of *every* other agent of the
  environment, both teams, and divides by the team's size − 1:

      c_i = (Σ_{j ≠ i teammates} h_j^{t-1} + Σ_{k other teams} h_k^{t-1}) / max(n_i, 1)

  The other teams' states are inputs (``apply(..., foreign=...)``), never
  trained through. In predator-prey the prey's CommNet, with 2 prey, reads
  the other prey plus the sum of the 6 predators' states (divided by 1):
  the paper's PP numbers were made with this prey. Not reproduced: the
  original updates its teammates' states in place within a step, so agent
  i's message reads the *new* ``h_j^t`` of the teammates j < i (of the same
  step); here every sender's state is the previous step's, as the
  reference's equations read it.

- ``commnet``: ``g ≡ 1``.
- ``pool`` (both models; a labelled deviation unless ``"mean"``, the
  original): how the senders' ``g_j h_j`` are pooled into ``c_i``. ``"sum"``
  drops the ``1 / max(n_i, 1)`` (a feature of one car is not diluted by how
  many others are on the grid), ``"max"`` takes the elementwise maximum over
  the talking live senders (0 with none): whether *any* other car holds a
  feature, whatever their number.
- ``ic3net``: ``g_j`` is agent ``j``'s binary communication gate, chosen at the
  previous step by a gate head ``W_g h^{t-1}`` (2 logits, index 1 = talk) and
  kept in the carry; as in IC3Net it masks both what ``j`` sends and what it
  receives, and the divisor counts live agents, not talking ones. The gate is
  0 in the all-zero initial carry, so nobody talks at an episode's first step
  (when every ``h`` is 0 anyway). Modes:

  * ``gate="learned", gate_mode="gumbel"`` (TD3): straight-through
    Gumbel-softmax at ``gate_temperature``; the hard 0/1 gate is used forward
    and the soft sample's gradient backward. Gumbel noise is drawn while
    training and with ``apply(..., explore=True)`` (TD3's acting and target
    passes, like the actions' own noise); otherwise argmax (evaluation).
  * ``gate="learned", gate_mode="sample"`` (REINFORCE): the gate is a sampled
    action with ``gate_log_prob`` in the output; ``apply(..., gate_action=g)``
    replays recorded 0/1 decisions. Sampled with ``train=True`` or
    ``explore=True``, argmax otherwise.
  * ``gate="always"``: the gate is fixed to 1 (IC3Net's traffic-junction
    setting, ``comm_action_one``); no gate head, identical to ``commnet``.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax.models._interface import (
    build_model,
    check_choice,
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
    mean_of_senders,
    message_lstm_step,
    pair_mask,
    policy_heads,
)
from sarnet_jax.validation import check_int

#: CommNet's message pooling choices (``CommNetConfig.pool``); ``"mean"`` is the original's
POOLS = ("mean", "sum", "max")


@dataclass(frozen=True)
class CommNetConfig:
    """CommNet widths."""

    encoder_units: int = 128
    """Pre-encoder width (also the width ``C`` projects messages to)."""
    lstm_units: int = 128
    """LSTM width (messages are ``lstm_units`` wide)."""
    rounds: int = 1
    """Communication passes per environment step (IC3Net's ``comm_passes``, default
    1): the LSTM steps once per pass, each with its own ``C_k``; from the second
    pass on the messages carry this step's observations."""
    message_keep: float = 1.0
    """Dropout keep probability on each received message, train only (1: none, as
    the original; a deviation otherwise, the counterpart of SARNet's ``read_keep``)."""
    head_units: int = 0
    """A ReLU layer of this width under the logits and value heads (0: none, the
    heads linear in ``h`` as the original; a deviation otherwise, the counterpart
    of SARNet's action unit)."""
    pool: str = "mean"
    """How the received hidden states are pooled (:data:`POOLS`): ``"mean"`` (the
    original), ``"sum"`` or ``"max"`` (deviations; :func:`commnet_message`)."""
    obs_layout: ObsLayout | None = None
    """A compact observation's layout (set by the trainers from the environment's
    ``compact_layout()``); None: the observation is the one-hot/dense layout itself."""
    foreign_senders: bool = False
    """Also sum the other teams' hidden states into every message, over the
    team's own divisor (the original SARNet code's cross-team message, bug 4;
    see the module docstring). The other teams' LSTMs must be ``lstm_units``
    wide. A faithful-reproduction flag, off by default (messages between
    teammates only, as the paper describes)."""

    def __post_init__(self) -> None:
        check_positive_ints(self, "encoder_units", "lstm_units", "rounds")
        check_keep_prob(self, "message_keep")
        check_int(self.head_units, "head_units", minimum=0, owner=type(self).__name__)
        check_obs_layout(self)
        check_choice(self, "pool", POOLS)
        if not isinstance(self.foreign_senders, bool):
            raise ValueError(f"CommNetConfig.foreign_senders must be a bool, got {self.foreign_senders!r}")
        if self.foreign_senders and self.pool == "max":
            raise ValueError(
                "CommNetConfig.foreign_senders=True sums the other teams' states: it needs pool='mean' or 'sum'"
            )


@dataclass(frozen=True)
class IC3NetConfig:
    """IC3Net hyperparameters (CommNet plus a communication gate)."""

    encoder_units: int = 128
    """Pre-encoder width."""
    lstm_units: int = 128
    """LSTM width."""
    rounds: int = 1
    """Communication passes per environment step (IC3Net's ``comm_passes``, default
    1): the LSTM steps once per pass, each with its own ``C_k``; from the second
    pass on the messages carry this step's observations."""
    gate: str = "learned"
    """``"learned"``: a gate head decides per agent and step; ``"always"``: gate fixed to 1."""
    gate_mode: str = "gumbel"
    """How a learned gate is drawn: ``"gumbel"`` (straight-through, for TD3) or ``"sample"`` (REINFORCE)."""
    gate_temperature: float = 1.0
    """Gumbel-softmax temperature (``gate_mode="gumbel"`` only)."""
    message_keep: float = 1.0
    """Dropout keep probability on each received message, train only (1: none, as
    the original; a deviation otherwise, the counterpart of SARNet's ``read_keep``)."""
    head_units: int = 0
    """A ReLU layer of this width under the logits and value heads (0: none, the
    heads linear in ``h`` as the original; a deviation otherwise, the counterpart
    of SARNet's action unit)."""
    pool: str = "mean"
    """How the received hidden states are pooled (:data:`POOLS`): ``"mean"`` (the
    original), ``"sum"`` or ``"max"`` (deviations; :func:`commnet_message`)."""
    obs_layout: ObsLayout | None = None
    """A compact observation's layout (set by the trainers from the environment's
    ``compact_layout()``); None: the observation is the one-hot/dense layout itself."""

    def __post_init__(self) -> None:
        check_positive_ints(self, "encoder_units", "lstm_units", "rounds")
        check_keep_prob(self, "message_keep")
        check_int(self.head_units, "head_units", minimum=0, owner=type(self).__name__)
        check_obs_layout(self)
        check_choice(self, "pool", POOLS)
        check_choice(self, "gate", ("learned", "always"))
        check_choice(self, "gate_mode", ("gumbel", "sample"))
        if not isinstance(self.gate_temperature, (int, float)) or not self.gate_temperature > 0:
            raise ValueError(f"IC3NetConfig.gate_temperature must be > 0, got {self.gate_temperature!r}")


@struct.dataclass
class IC3NetCarry:
    """IC3Net recurrent state.

    - ``h``, ``c``: ``[*batch, N, lstm_units]`` LSTM state;
    - ``gate``: ``[*batch, N]`` the gate chosen at the previous step (0/1,
      float so the straight-through gradient can flow), applied to this step's
      messages.
    """

    h: jax.Array
    c: jax.Array
    gate: jax.Array


def commnet_message(
    h: jax.Array,
    alive: jax.Array,
    gate: jax.Array | None,
    pool: str = "mean",
    foreign: jax.Array | None = None,
) -> jax.Array:
    """The message ``c_i`` each agent receives: ``h [..., N, H] -> [..., N, H]``.

    ``pool="mean"``: ``c_i = g_i Σ_{j≠i alive} g_j h_j / max(n_i, 1)`` (the
    original); ``"sum"``: the same without the divisor; ``"max"``:
    ``c_i = g_i max_{j≠i alive, g_j > 0} g_j h_j`` elementwise, 0 where no other
    live agent talks. ``gate [..., N]`` (None: everyone talks) is 0/1 forward;
    its straight-through gradient flows through ``g_j h_j`` in every pool.
    ``foreign [..., M, H]`` (``"mean"``/``"sum"`` without a gate): other
    teams' states, summed into every live receiver's numerator (the original
    SARNet code's cross-team message; the divisor stays the team's)."""
    if foreign is not None:
        if gate is not None or pool == "max":
            raise ValueError("commnet_message: foreign states need pool 'mean' or 'sum' and no gate")
        count = pair_mask(alive, include_self=False).sum(axis=-1).astype(h.dtype)
        count = count if pool == "mean" else jnp.ones(alive.shape, h.dtype)
        numerator = commnet_message(h, alive, None, pool="sum") + jnp.where(
            alive[..., None], foreign.sum(axis=-2)[..., None, :], 0.0
        )
        return numerator / jnp.maximum(count, 1.0)[..., None]
    mask = pair_mask(alive, include_self=False)
    send = jnp.ones(alive.shape, h.dtype) if gate is None else gate
    if pool == "max":
        sent = h * send[..., :, None]  # [..., N(senders), H]
        member = mask & (send > 0)[..., None, :]  # [..., i, j]
        pooled = jnp.where(member[..., None], sent[..., None, :, :], -jnp.inf).max(axis=-2)
        message = jnp.where(member.any(axis=-1)[..., None], pooled, 0.0)
    else:
        count = mask.sum(axis=-1).astype(h.dtype) if pool == "mean" else jnp.ones(alive.shape, h.dtype)
        message = mean_of_senders(h, send, mask, count)
    return message if gate is None else message * gate[..., None]


class _GatedCommNetCell(nn.Module):
    """CommNet step with an optional IC3Net gate (``gate_config=None``: plain CommNet)."""

    encoder_units: int
    lstm_units: int
    action_dim: int
    gate_config: IC3NetConfig | None
    obs_layout: ObsLayout | None = None
    message_keep: float = 1.0
    rounds: int = 1
    head_units: int = 0
    pool: str = "mean"

    @nn.compact
    def __call__(
        self,
        carry: LSTMCarry | IC3NetCarry,
        obs: jax.Array,
        alive: jax.Array,
        train: bool,
        gate_action: jax.Array | None,
        foreign: jax.Array | None = None,
    ) -> tuple[LSTMCarry | IC3NetCarry, ModelOutput]:
        core = RecurrentCore(self.encoder_units, self.lstm_units, self.obs_layout, name="core")
        learned = self.gate_config is not None and self.gate_config.gate == "learned"
        if self.gate_config is None:
            applied_gate = None
        elif learned:
            applied_gate = carry.gate
        else:
            applied_gate = jnp.ones(alive.shape, jnp.float32)
        h, c, _ = message_lstm_step(
            core,
            lambda h: (commnet_message(h, alive, applied_gate, self.pool, foreign), None),
            # round 0's C keeps the one-pass name, so one pass has one-pass parameters
            [dense(self.encoder_units, "message_proj" + (f"_{r}" if r else "")) for r in range(self.rounds)],
            core.encode(obs),
            carry.h,
            carry.c,
            rounds=self.rounds,
            message_keep=self.message_keep,
            train=train,
        )
        logits, value = policy_heads(h, self.action_dim, self.head_units)
        if self.gate_config is None:
            return LSTMCarry(h=h, c=c), ModelOutput(logits=logits, value=value)
        if not learned:
            ones = jnp.ones(alive.shape, jnp.float32)
            return IC3NetCarry(h=h, c=c, gate=ones), ModelOutput(logits=logits, value=value, gate=ones)
        gate_logits = dense(2, "gate")(h)
        gate, log_prob = self._choose_gate(gate_logits, train, gate_action)
        out = ModelOutput(logits=logits, value=value, gate_logits=gate_logits, gate=gate, gate_log_prob=log_prob)
        return IC3NetCarry(h=h, c=c, gate=gate), out

    def _choose_gate(
        self, gate_logits: jax.Array, train: bool, gate_action: jax.Array | None
    ) -> tuple[jax.Array, jax.Array | None]:
        """The gate decided at this step ``[..., N]`` (1 = talk) and, for a sampled gate, its log-probability."""
        cfg = self.gate_config
        if cfg.gate_mode == "gumbel":
            noisy = gate_logits
            # the "gate" stream is present while training and while exploring (acting, target passes)
            if self.has_rng("gate"):
                noisy = gate_logits + jax.random.gumbel(self.make_rng("gate"), gate_logits.shape)
            soft = jax.nn.softmax(noisy / cfg.gate_temperature, axis=-1)
            hard = jax.nn.one_hot(jnp.argmax(soft, axis=-1), 2, dtype=soft.dtype)
            straight_through = hard + soft - jax.lax.stop_gradient(soft)
            # no log-probability: this gate is trained by the path derivative, not as an action
            return straight_through[..., 1], None
        if gate_action is not None:
            choice = gate_action.astype(jnp.int32)
        elif self.has_rng("gate"):
            choice = jax.random.categorical(self.make_rng("gate"), gate_logits, axis=-1)
        else:
            choice = jnp.argmax(gate_logits, axis=-1)
        log_probs = jax.nn.log_softmax(gate_logits, axis=-1)
        log_prob = jnp.take_along_axis(log_probs, choice[..., None], axis=-1)[..., 0]
        return choice.astype(jnp.float32), log_prob


def make_commnet(**config) -> Model:
    """Build CommNet; keyword arguments are :class:`CommNetConfig` fields."""
    cfg = CommNetConfig(**config)
    return build_model(
        "commnet",
        cfg,
        lambda action_dim: _GatedCommNetCell(
            cfg.encoder_units,
            cfg.lstm_units,
            action_dim,
            None,
            cfg.obs_layout,
            cfg.message_keep,
            cfg.rounds,
            cfg.head_units,
            cfg.pool,
        ),
        LSTMCarry,
        {"h": cfg.lstm_units, "c": cfg.lstm_units},
        rng_streams=dropout_streams(cfg.message_keep),
        foreign_width=cfg.lstm_units if cfg.foreign_senders else None,
    )


def make_ic3net(**config) -> Model:
    """Build IC3Net; keyword arguments are :class:`IC3NetConfig` fields."""
    cfg = IC3NetConfig(**config)
    learned = cfg.gate == "learned"
    return build_model(
        "ic3net",
        cfg,
        lambda action_dim: _GatedCommNetCell(
            cfg.encoder_units,
            cfg.lstm_units,
            action_dim,
            cfg,
            cfg.obs_layout,
            cfg.message_keep,
            cfg.rounds,
            cfg.head_units,
            cfg.pool,
        ),
        IC3NetCarry,
        {"h": cfg.lstm_units, "c": cfg.lstm_units, "gate": None},
        rng_streams=(("gate",) if learned else ()) + dropout_streams(cfg.message_keep),
        accepts_gate_action=learned and cfg.gate_mode == "sample",
        explore_streams=("gate",) if learned else (),
    )
