"""Communication architectures behind one functional interface.

``make(name, **config) -> Model`` builds a registered architecture; the
keyword arguments are the fields of that model's frozen config dataclass
(validated on construction). See :mod:`sarnet_jax.models.base` for the
``init`` / ``initial_carry`` / ``apply`` contract.

Registered names: ``sarnet``, ``tarmac``, ``commnet``, ``ic3net``,
``rmaddpg`` (alias ``none``).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Callable

from sarnet_jax.models.base import Model, ModelOutput, foreign_kwargs, foreign_states
from sarnet_jax.models.commnet import CommNetConfig, IC3NetCarry, IC3NetConfig, make_commnet, make_ic3net
from sarnet_jax.models.layers import LSTMCarry
from sarnet_jax.models.rmaddpg import RMADDPGConfig, make_rmaddpg
from sarnet_jax.models.sarnet import SARNetCarry, SARNetConfig, make_sarnet
from sarnet_jax.models.tarmac import TarMACConfig, make_tarmac

_REGISTRY: dict[str, tuple[Callable[..., Model], type]] = {
    "sarnet": (make_sarnet, SARNetConfig),
    "tarmac": (make_tarmac, TarMACConfig),
    "commnet": (make_commnet, CommNetConfig),
    "ic3net": (make_ic3net, IC3NetConfig),
    "rmaddpg": (make_rmaddpg, RMADDPGConfig),
    "none": (make_rmaddpg, RMADDPGConfig),
}


def registered() -> list[str]:
    """Sorted names accepted by :func:`make` (aliases included)."""
    return sorted(_REGISTRY)


def config_class(name: str) -> type:
    """The frozen config dataclass of a registered model."""
    _check_name(name)
    return _REGISTRY[name][1]


def make(name: str, **config: Any) -> Model:
    """Build the registered model ``name`` with config fields ``config``."""
    _check_name(name)
    factory, cfg_cls = _REGISTRY[name]
    valid = {f.name for f in fields(cfg_cls)}
    unknown = sorted(set(config) - valid)
    if unknown:
        raise TypeError(f"model {name!r} has no config field(s) {unknown}; valid fields: {sorted(valid)}")
    return factory(**config)


def _check_name(name: str) -> None:
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; registered models: {', '.join(registered())}")


__all__ = [
    "CommNetConfig",
    "IC3NetCarry",
    "IC3NetConfig",
    "LSTMCarry",
    "Model",
    "ModelOutput",
    "RMADDPGConfig",
    "SARNetCarry",
    "SARNetConfig",
    "TarMACConfig",
    "config_class",
    "foreign_kwargs",
    "foreign_states",
    "make",
    "registered",
]
