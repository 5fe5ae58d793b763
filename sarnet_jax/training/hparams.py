"""Traced hyperparameters, marked on the config fields themselves.

A trainer config declares each hyperparameter that can change without
recompiling (a learning rate, γ, a noise scale) with :func:`traced` instead of
a plain default::

    gamma: float = traced(0.96)

and the trainer's ``HParams`` pytree is generated from those fields
(:func:`hparams_class`): one traced ``float32`` scalar per marked field, in
the config's field order, with ``HParams.from_config(config)``. Everything else
on the config is static (it sets shapes or the compiled program). Sweeps
``vmap`` over ``HParams``; checkpoints store it inside the runner state.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

#: the field-metadata key marking a traced hyperparameter
TRACED = "sarnet_jax.traced"


def traced(default: float) -> Any:
    """A config field holding a traced hyperparameter (a float; the default
    is ``default``)."""
    if isinstance(default, bool) or not isinstance(default, (int, float)):
        raise TypeError(f"traced: a traced hyperparameter's default must be a float, got {default!r}")
    return dataclasses.field(default=float(default), metadata={TRACED: True})


def is_traced(field: dataclasses.Field) -> bool:
    """``field`` was declared with :func:`traced`."""
    return bool(field.metadata.get(TRACED, False))


def traced_fields(config_cls: type) -> tuple[str, ...]:
    """The names of ``config_cls``'s traced fields, in field order."""
    return tuple(f.name for f in dataclasses.fields(config_cls) if is_traced(f))


def traced_from_config(cls: type, config: Any) -> Any:
    """``cls(**{field: float32(config.field)})`` for every field of the
    traced-hyperparameter dataclass ``cls`` (an algorithm's ``HParams``): the
    config's values as traced scalars, vmappable for sweeps."""
    return cls(**{f.name: jnp.float32(getattr(config, f.name)) for f in dataclasses.fields(cls)})


def hparams_class(config_cls: type, *, module: str, name: str = "HParams", doc: str = "") -> type:
    """The ``flax.struct`` dataclass of ``config_cls``'s traced fields (each a
    ``float32`` scalar ``jax.Array``), with ``from_config(config)``.

    ``module`` is the module the class is bound in (its ``__module__``, so it
    prints and pickles under that name)."""
    names = traced_fields(config_cls)
    if not names:
        raise TypeError(f"hparams_class: {config_cls.__name__} marks no field with traced()")

    def from_config(cls: type, config: Any) -> Any:
        if not isinstance(config, config_cls):
            raise TypeError(f"{name}.from_config: expected a {config_cls.__name__}, got {type(config).__name__}")
        return traced_from_config(cls, config)

    fields_doc = ", ".join(f"``{n}``" for n in names)
    namespace = {
        "__annotations__": {n: jax.Array for n in names},
        "__module__": module,
        "__qualname__": name,
        "__doc__": (doc or f"Traced hyperparameters of :class:`{config_cls.__name__}`.")
        + f"\n\nGenerated from the config's :func:`traced` fields: {fields_doc} (scalars; vmappable for sweeps).",
        "from_config": classmethod(from_config),
        "config_cls": config_cls,
    }
    return struct.dataclass(type(name, (), namespace))


__all__ = ["TRACED", "hparams_class", "is_traced", "traced", "traced_fields", "traced_from_config"]
