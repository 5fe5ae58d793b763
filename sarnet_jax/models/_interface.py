"""Turns a Flax ``linen`` cell into the functional :class:`~sarnet_jax.models.base.Model`.

Every architecture is written as a ``linen`` module ("cell") with the call
signature ``cell(carry, obs, alive, train, gate_action) -> (carry, ModelOutput)``
for one time step. This module wraps it into pure ``init`` / ``initial_carry``
/ ``apply`` functions with input validation, so the trainers only see plain
parameter pytrees and ``flax.struct`` carries.

Conventions every cell follows (the wrapper relies on them):
- the shared trunk is a submodule named ``core`` whose encoder kernel is
  ``params["core"]["encoder"]["dense"]["kernel"]: [obs_dim, encoder_units]``;
- the action head is a top-level dense layer named ``logits`` and the value
  head one named ``value``.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import fields
from typing import Any, Callable, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from sarnet_jax.models.base import Model, ModelOutput
from sarnet_jax.validation import ConfigError, check_float, check_int
from sarnet_jax.validation import check_choice as validate_choice


def _as_int(value: Any) -> int | None:
    """``value`` as a Python int if it is an integer (numpy integers included, bools not), else None."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        return None
    return int(value)


def _positive_int(value: Any, name: str) -> int:
    return check_int(value, name, minimum=1, maximum=None)


def check_positive_ints(config: Any, *names: str) -> None:
    """Raise :class:`~sarnet_jax.validation.ConfigError` naming the config field unless each is a positive int."""
    for name in names:
        check_int(getattr(config, name), name, minimum=1, maximum=None, owner=type(config).__name__)


def check_keep_prob(config: Any, *names: str) -> None:
    """Raise :class:`~sarnet_jax.validation.ConfigError` unless each named field is a keep probability in (0, 1]."""
    for name in names:
        check_float(getattr(config, name), name, low=0.0, high=1.0, low_inclusive=False, owner=type(config).__name__)


def dropout_streams(*keeps: float) -> tuple[str, ...]:
    """``("dropout",)`` when any keep probability is below 1 (the cell draws dropout masks), else ``()``."""
    return ("dropout",) if any(k < 1.0 for k in keeps) else ()


def check_choice(config: Any, name: str, choices: tuple[str, ...]) -> None:
    """Raise :class:`~sarnet_jax.validation.ConfigError` unless the named field is one of ``choices``."""
    validate_choice(getattr(config, name), name, choices, owner=type(config).__name__)


def check_obs_layout(config: Any) -> None:
    """A config's ``obs_layout`` as an :class:`~sarnet_jax.models.layers.ObsLayout`
    (a mapping of its fields is converted in place), or a
    :class:`~sarnet_jax.validation.ConfigError` naming the field."""
    from sarnet_jax.models.layers import ObsLayout

    layout, owner = config.obs_layout, type(config).__name__
    if layout is None or isinstance(layout, ObsLayout):
        return
    if not isinstance(layout, Mapping):
        raise ConfigError(f"{owner}.obs_layout must be an ObsLayout, its fields as a mapping, or None, got {layout!r}")
    try:
        object.__setattr__(config, "obs_layout", ObsLayout(**layout))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{owner}.obs_layout={dict(layout)} is not a valid ObsLayout: {err}") from err


def obs_dim_of(params: Any) -> int:
    """Observation width the parameters were initialised for (the one-hot
    width when the model reads a compact layout: the kernel is the same)."""
    return params["core"]["encoder"]["dense"]["kernel"].shape[0]


def action_dim_of(params: Any) -> int:
    """Number of action logits the parameters produce."""
    return params["logits"]["kernel"].shape[-1]


def build_model(
    name: str,
    config: Any,
    make_cell: Callable[[int], nn.Module],
    carry_cls: type,
    carry_widths: dict[str, int | None],
    rng_streams: tuple[str, ...] = (),
    accepts_gate_action: bool = False,
    explore_streams: tuple[str, ...] = (),
    foreign_width: int | None = None,
) -> Model:
    """Wrap a cell into a :class:`Model`.

    Args:
      name: registered model name (used in error messages).
      config: the validated frozen config dataclass.
      make_cell: ``action_dim -> linen module`` built from ``config``.
      carry_cls: the model's ``flax.struct`` carry dataclass.
      carry_widths: feature width of each carry field; ``None`` means a
        per-agent scalar (leaf ``[*batch, N]``), otherwise ``[*batch, N, width]``.
      rng_streams: linen rng names the cell draws from when ``train=True``
        (each gets an independent subkey of ``key``).
      accepts_gate_action: whether ``apply(..., gate_action=...)`` is meaningful
        (a learned, sampled gate; the carry then has a ``gate`` field, which
        the model's ``set_gate`` replaces).
      explore_streams: the subset of ``rng_streams`` that is exploration noise
        of the acting policy (IC3Net's gate), drawn by ``apply(..., explore=True)``
        even when ``train=False`` (no dropout).
      foreign_width: the width of the other teams' hidden states the cell reads
        (``apply(..., foreign=f)``, passed on to the cell as ``foreign=f``), or
        None: the cell reads none and ``foreign`` is rejected.
    """
    if not set(explore_streams) <= set(rng_streams):
        raise ValueError(f"explore_streams {explore_streams} must be a subset of rng_streams {rng_streams}")
    if {f.name for f in fields(carry_cls)} != set(carry_widths):
        raise ValueError(f"carry_widths {sorted(carry_widths)} do not match the fields of {carry_cls.__name__}")

    def initial_carry(batch_shape: int | tuple[int, ...], num_agents: int) -> Any:
        """All-zero carry; every leaf is ``[*batch_shape, num_agents, ...]``."""
        shape = (batch_shape,) if _as_int(batch_shape) is not None else tuple(batch_shape)
        if any(_as_int(s) is None or s < 0 for s in shape):
            raise ValueError(f"{name}.initial_carry: batch_shape must be ints >= 0, got {batch_shape!r}")
        shape = tuple(int(s) for s in shape)
        num_agents = _positive_int(num_agents, f"{name}.initial_carry: num_agents")
        leaves = {
            field: jnp.zeros(shape + (num_agents,) + (() if width is None else (width,)), jnp.float32)
            for field, width in carry_widths.items()
        }
        return carry_cls(**leaves)

    layout = getattr(config, "obs_layout", None)

    def input_width(params: Any) -> int:
        """The observation width ``apply`` takes: the compact width with a layout."""
        return layout.width if layout is not None else obs_dim_of(params)

    @functools.cache
    def jitted_init(obs_dim: int, action_dim: int, num_agents: int) -> Callable[[jax.Array], Any]:
        # one compiled initialiser per shape: eager linen init dispatches (and
        # compiles) every op separately, which is several times slower
        cell = make_cell(action_dim)

        def init_params(key: jax.Array) -> Any:
            # the dummy inputs are built inside the jitted function: built
            # outside, a first call under an outer trace (e.g. a jitted
            # trainer init) would cache its tracers and leak them later
            obs = jnp.zeros((num_agents, obs_dim), jnp.float32)
            alive = jnp.ones((num_agents,), bool)
            return cell.init({"params": key}, initial_carry((), num_agents), obs, alive, False, None)["params"]

        return jax.jit(init_params)

    def init(key: jax.Array, obs_dim: int, action_dim: int, num_agents: int) -> Any:
        """One parameter pytree shared by all ``num_agents`` agents of a team.

        ``obs_dim``: the observation width ``apply`` will take (with an
        ``obs_layout``, its compact ``width``; the parameters are the one-hot
        layout's, ``layout.onehot_dim`` kernel rows)."""
        obs_dim = _positive_int(obs_dim, f"{name}.init: obs_dim")
        if layout is not None and obs_dim != layout.width:
            raise ValueError(
                f"{name}.init: obs_dim={obs_dim}, but the model reads a compact layout of width {layout.width} "
                f"(obs_layout; its one-hot width is {layout.onehot_dim})"
            )
        action_dim = _positive_int(action_dim, f"{name}.init: action_dim")
        num_agents = _positive_int(num_agents, f"{name}.init: num_agents")
        return jitted_init(obs_dim, action_dim, num_agents)(key)

    def apply(
        params: Any,
        carry: Any,
        obs: jax.Array,
        alive: jax.Array,
        key: jax.Array | None,
        train: bool,
        *,
        gate_action: jax.Array | None = None,
        explore: bool = False,
        foreign: jax.Array | None = None,
    ) -> tuple[Any, ModelOutput]:
        """One time step for every agent (see :mod:`sarnet_jax.models.base`).

        ``obs: [..., N, obs_dim]``, ``alive: bool[..., N]``, ``carry`` leaves
        ``[..., N, ...]``. ``train`` must be a Python bool (it selects dropout
        and gate noise at trace time). ``key`` may be None when ``train=False``.
        ``gate_action: [..., N]`` (IC3Net only) replays given gate decisions
        instead of sampling them, and returns their log-probabilities.
        ``explore=True`` (static) draws the policy's exploration noise (IC3Net's
        gate is sampled, not argmax) from ``key`` without train-time noise
        (no dropout): the acting and target passes of an off-policy trainer.
        ``foreign: [..., M, foreign_width]`` (a model with ``foreign_width``
        only, and required there): the other teams' hidden states at the
        previous step (:func:`~sarnet_jax.models.base.foreign_states`).
        """
        if not isinstance(train, bool):
            raise TypeError(f"{name}.apply: train must be a Python bool (static), got {type(train).__name__}")
        if not isinstance(carry, carry_cls):
            raise TypeError(f"{name}.apply: carry must be a {carry_cls.__name__}, got {type(carry).__name__}")
        obs = jnp.asarray(obs)
        alive = jnp.asarray(alive)
        expected_obs = input_width(params)
        if layout is not None and obs_dim_of(params) != layout.onehot_dim:
            raise ValueError(
                f"{name}.apply: params were initialised for {obs_dim_of(params)} observation entries, but "
                f"obs_layout stands for {layout.onehot_dim}"
            )
        if obs.ndim < 2 or obs.shape[-1] != expected_obs:
            raise ValueError(f"{name}.apply: obs must be [..., N, {expected_obs}], got shape {obs.shape}")
        if alive.shape != obs.shape[:-1]:
            raise ValueError(f"{name}.apply: alive must be obs.shape[:-1] = {obs.shape[:-1]}, got {alive.shape}")
        for field, width in carry_widths.items():
            leaf = getattr(carry, field)
            want = obs.shape[:-1] + (() if width is None else (width,))
            if leaf.shape != want:
                raise ValueError(f"{name}.apply: carry.{field} must have shape {want}, got {leaf.shape}")
        if gate_action is not None:
            if not accepts_gate_action:
                raise ValueError(f"{name}.apply: gate_action is only meaningful for a learned IC3Net gate")
            gate_action = jnp.asarray(gate_action)
            if gate_action.shape != obs.shape[:-1]:
                raise ValueError(
                    f"{name}.apply: gate_action must be obs.shape[:-1] = {obs.shape[:-1]}, got {gate_action.shape}"
                )
        if not isinstance(explore, bool):
            raise TypeError(f"{name}.apply: explore must be a Python bool (static), got {type(explore).__name__}")
        extra = {}
        if foreign_width is None and foreign is not None:
            raise ValueError(f"{name}.apply: foreign is only meaningful for a model that reads other teams' states")
        if foreign_width is not None:
            if foreign is None:
                raise ValueError(
                    f"{name}.apply: this model reads the other teams' hidden states (foreign_senders); pass "
                    "foreign=[..., M, H] (sarnet_jax.models.foreign_states)"
                )
            foreign = jnp.asarray(foreign, jnp.float32)
            if foreign.ndim != obs.ndim or foreign.shape[:-2] != obs.shape[:-2] or foreign.shape[-1] != foreign_width:
                raise ValueError(
                    f"{name}.apply: foreign must have shape obs.shape[:-2] + (M, {foreign_width}) = "
                    f"{obs.shape[:-2]} + (M, {foreign_width}), got {foreign.shape}"
                )
            extra["foreign"] = foreign
        rngs = {}
        streams = rng_streams if train else (explore_streams if explore else ())
        if streams:
            if key is None:
                why = "train=True" if train else "explore=True"
                raise ValueError(f"{name}.apply: key is required when {why} (streams {streams})")
            # split over every stream so a stream's key does not depend on the mode
            keys = dict(zip(rng_streams, jax.random.split(key, len(rng_streams))))
            rngs = {s: keys[s] for s in streams}
        cell = make_cell(action_dim_of(params))
        return cell.apply(
            {"params": params},
            carry,
            obs.astype(jnp.float32),
            alive.astype(bool),
            train,
            gate_action,
            rngs=rngs,
            **extra,
        )

    def set_gate(carry: Any, gate: jax.Array) -> Any:
        """``carry`` with the gate the next step applies replaced by ``gate: [..., N]``
        (0/1): as if this step had decided ``gate`` (``apply(..., gate_action=gate)``
        gives the same carry)."""
        if not isinstance(carry, carry_cls):
            raise TypeError(f"{name}.set_gate: carry must be a {carry_cls.__name__}, got {type(carry).__name__}")
        gate = jnp.asarray(gate)
        if gate.shape != carry.gate.shape:
            raise ValueError(f"{name}.set_gate: gate must have the carry's shape {carry.gate.shape}, got {gate.shape}")
        return carry.replace(gate=gate.astype(carry.gate.dtype))

    return Model(
        name=name,
        init=init,
        initial_carry=initial_carry,
        apply=apply,
        config=config,
        set_gate=set_gate if accepts_gate_action else None,
        foreign_width=foreign_width,
    )


def attention_scale(dim: int) -> float:
    """``1/sqrt(d)`` scale of the attention logits."""
    return 1.0 / math.sqrt(dim)
