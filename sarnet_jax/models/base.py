"""The functional interface every communication architecture implements.

A model is a bundle of pure functions (no hidden state, parameters are plain
pytrees, randomness is explicit keys), so any architecture plugs into any
trainer:

- ``init(key, obs_dim, action_dim, num_agents) -> params``: one parameter set
  shared by all agents of a team.
- ``initial_carry(batch_shape, num_agents) -> carry``: the recurrent state (a
  ``flax.struct`` dataclass) of shape ``[*batch_shape, N, ...]``, all zeros.
- ``apply(params, carry, obs, alive, key, train) -> (carry, ModelOutput)`` for
  one time step, with ``obs: [..., N, obs_dim]`` and ``alive: bool[..., N]``.
  ``train=True`` enables dropout (and the gate's sampling noise); ``train=False``
  is deterministic and ``key`` may then be None; ``apply(..., explore=True)``
  with ``train=False`` draws only the policy's exploration noise (IC3Net's
  gate) from ``key``, without dropout. A learned, sampled IC3Net gate
  also accepts ``apply(..., gate_action=g)`` (``[..., N]``) to replay recorded
  gate decisions; every other model rejects it. Such a model also has
  ``set_gate(carry, g) -> carry``: the carry with the gate that the next step
  applies replaced by ``g``, for a trainer that decides the gate outside the
  model from ``ModelOutput.gate_logits`` (Monte-Carlo control's behaviour
  policy on the gate's action values); ``set_gate`` is None for every other model.
- A model with ``foreign_width`` set (CommNet with ``foreign_senders``, the
  original SARNet code's cross-team message) also reads the other teams'
  hidden states: ``apply(..., foreign=f)`` with ``f: [..., M, foreign_width]``
  (:func:`foreign_states` builds it from every team's carry), and refuses to
  run without it; every other model rejects ``foreign``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ModelOutput:
    """Per-step outputs. Leading axes ``[..., N]`` follow the input ``obs``.

    - ``logits``: ``[..., N, A]`` action logits.
    - ``value``: ``[..., N]`` state-value head (REINFORCE baseline), or None.
    - ``attention``: ``[..., N, N]`` receiver-by-sender weights (SARNet, TarMAC), or None.
    - ``gate_logits``: ``[..., N, 2]`` communication-gate logits (IC3Net), or None;
      ``gate``: ``[..., N]`` the gate chosen at this step (0/1; index 1 of the
      logits = talk), which gates the *next* step's messages, or None;
      ``gate_log_prob``: ``[..., N]`` log-probability of the sampled gate
      (``gate_mode="sample"`` only), or None.
    - ``memory``: ``[..., N, d_m]`` SARNet's memory vector, or None.
    """

    logits: jax.Array
    value: jax.Array | None = None
    attention: jax.Array | None = None
    gate_logits: jax.Array | None = None
    gate: jax.Array | None = None
    gate_log_prob: jax.Array | None = None
    memory: jax.Array | None = None


@dataclass(frozen=True)
class Model:
    """A communication architecture as pure functions (see module docstring)."""

    name: str
    init: Callable[..., Any]
    initial_carry: Callable[..., Any]
    apply: Callable[..., tuple[Any, ModelOutput]]
    config: Any = None
    #: ``(carry, gate [..., N]) -> carry`` for a learned, sampled gate (see the module docstring), else None
    set_gate: Callable[[Any, jax.Array], Any] | None = None
    #: width of the other teams' hidden states ``apply(..., foreign=...)`` reads, or None (reads none)
    foreign_width: int | None = None


def foreign_states(models: Mapping[str, Model], carry: Mapping[str, Any], team: str) -> jax.Array | None:
    """What ``models[team]`` reads from the other teams, or None when it reads nothing.

    ``carry[t]``: every team's carry, leaves ``[..., n_t, ...]`` on common
    leading axes. Returns the other teams' LSTM hidden states ``h`` (every
    model's carry has one) concatenated along the agent axis in team order,
    ``[..., M, H]``, M the other teams' agents. As in the original code, these
    are data the reader cannot change: no gradient flows back to their team."""
    if models[team].foreign_width is None:
        return None
    others = [jax.lax.stop_gradient(carry[t].h) for t in models if t != team]
    if not others:
        raise ValueError(f"{models[team].name} of team {team!r} reads the other teams' hidden states; there are none")
    return jnp.concatenate(others, axis=-2)


def foreign_kwargs(foreign: jax.Array | None) -> dict[str, jax.Array]:
    """``apply``'s keyword for :func:`foreign_states`' result: ``{}`` when None,
    so models that read no other team (a user's own included) are called as before."""
    return {} if foreign is None else {"foreign": foreign}
