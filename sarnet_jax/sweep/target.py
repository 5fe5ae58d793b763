"""The trainer a sweep runs: its ``make_trainer`` and traced hyperparameters,
and the configs of the points."""

from __future__ import annotations

import dataclasses
import importlib
import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from sarnet_jax.algos import registry
from sarnet_jax.training.config import Config, ConfigError


@dataclasses.dataclass(frozen=True)
class Target:
    """How to build and run one configured trainer (found by :func:`resolve_target`)."""

    make_trainer: Callable[[Config], Any]
    hparams_from_config: Callable[[Config], Any]
    #: field names of the HParams pytree (the only sweepable config fields)
    traced_fields: tuple[str, ...]


def resolve_target(
    config: Config,
    make_trainer: Callable[[Config], Any] | None = None,
    hparams_from_config: Callable[[Config], Any] | None = None,
) -> Target:
    """Find ``make_trainer`` and ``HParams.from_config`` for ``config``: the
    given callables, else the registered algorithm's
    (:mod:`sarnet_jax.algos.registry`) for a TD3 or on-policy config, else —
    a trainer of the user's own — the attributes of that name in the config
    class's module or its parent package (``mypkg.config`` → ``mypkg``)."""
    if not isinstance(config, Config):
        raise TypeError(f"sweep: config must be a sarnet_jax Config dataclass, got {type(config).__name__}")
    if make_trainer is None or hparams_from_config is None:
        try:
            spec = registry.algo_of(config)
        except TypeError:
            spec = None
        if spec is not None:
            make_trainer = make_trainer or spec.make_trainer
            hparams_from_config = hparams_from_config or spec.hparams_cls.from_config
    module_name = type(config).__module__
    candidates = [module_name]
    if "." in module_name:
        candidates.append(module_name.rsplit(".", 1)[0])

    def find(attr: str) -> Any:
        for module in (importlib.import_module(name) for name in candidates):
            if hasattr(module, attr):
                return getattr(module, attr)
        raise ValueError(
            f"sweep: found no {attr!r} for {type(config).__name__} in {candidates}; pass "
            f"{'make_trainer' if attr == 'make_trainer' else 'hparams_from_config'}= explicitly"
        )

    make_trainer = make_trainer or find("make_trainer")
    if hparams_from_config is None:
        hparams_from_config = find("HParams").from_config
    probe = hparams_from_config(config)
    if not dataclasses.is_dataclass(probe):
        raise TypeError(f"sweep: hparams_from_config must return a dataclass pytree, got {type(probe).__name__}")
    return Target(make_trainer, hparams_from_config, tuple(f.name for f in dataclasses.fields(probe)))


def _check_known_fields(config: Config, points: Sequence[Mapping[str, Any]], traced_fields: Sequence[str]) -> None:
    """Every swept field is a field of ``config`` (rejected naming it otherwise)."""
    config_fields = {f.name for f in dataclasses.fields(config)}
    for name in points[0]:
        if name not in config_fields:
            raise ConfigError(
                f"sweep: {type(config).__name__} has no field {name!r}; traced fields are {sorted(traced_fields)}"
            )


def point_configs(config: Config, points: Sequence[Mapping[str, Any]], traced_fields: Sequence[str]) -> list[Config]:
    """``config.replace(**point)`` for every point, after checking that each
    swept field is a traced hyperparameter (shapes must stay static)."""
    _check_known_fields(config, points, traced_fields)
    own = type(config).__name__
    for name in points[0]:
        if name not in traced_fields:
            raise ConfigError(
                f"sweep: {own}.{name} is static (it sets shapes or the compiled program) and cannot be "
                f"swept inside one jit; run one sweep per value. Traced fields: {sorted(traced_fields)}"
            )
    out = []
    for i, point in enumerate(points):
        try:
            out.append(config.replace(**point))
        except ConfigError as err:
            raise ConfigError(f"sweep: point {i} {dict(point)} is invalid: {err}") from err
    return out


@dataclasses.dataclass(frozen=True)
class StaticGroup:
    """The points of a sweep that share their values of the swept static
    fields (one compiled program runs them): ``values`` those fields' values
    (empty when every swept field is traced), ``points`` the points' indices."""

    values: dict[str, Any]
    points: tuple[int, ...]


def static_groups(
    config: Config, points: Sequence[Mapping[str, Any]], traced_fields: Sequence[str]
) -> list[StaticGroup]:
    """Split ``points`` by their values of the swept fields that are *not*
    traced (widths, batch sizes, ``shared_batch``, ``env_kwargs``, ...), in order
    of first appearance; unknown fields are rejected naming them."""
    _check_known_fields(config, points, traced_fields)
    static = [name for name in points[0] if name not in traced_fields]
    groups: dict[str, tuple[dict[str, Any], list[int]]] = {}
    for i, point in enumerate(points):
        values = {name: point[name] for name in static}
        key = json.dumps(values, sort_keys=True, default=repr)
        groups.setdefault(key, (values, []))[1].append(i)
    return [StaticGroup(values, tuple(idx)) for values, idx in groups.values()]
