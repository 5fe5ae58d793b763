"""Typed, frozen, validated configs shared by every trainer.

A trainer config subclasses :class:`Config` (a frozen dataclass) and
implements :meth:`Config.validate`, which is called from ``__post_init__`` so an
invalid config can never be constructed, let alone compiled. Every failure is a
:class:`ConfigError` whose message names the offending field, what was expected
and what was given.

Configs round-trip through JSON (:meth:`Config.to_dict` /
:meth:`Config.from_dict`), which is what checkpoints store next to the runner
state so that a run can be rebuilt from its directory alone.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
import types
import typing
from collections.abc import Iterator, Mapping
from typing import Any, TypeVar

# the shared validators, also importable from here (every trainer config uses them)
from sarnet_jax.validation import INT32_MAX as INT32_MAX
from sarnet_jax.validation import ConfigError as ConfigError
from sarnet_jax.validation import check_choice as check_choice
from sarnet_jax.validation import check_divides as check_divides
from sarnet_jax.validation import check_float as check_float
from sarnet_jax.validation import check_int as check_int
from sarnet_jax.validation import check_positive as check_positive
from sarnet_jax.validation import plain_scalar as plain_scalar

C = TypeVar("C", bound="Config")


def _plain_field(value: Any) -> Any:
    """:func:`plain_scalar` on a field value and on the items of a tuple or
    plain dict field (so configs stay JSON-able); the same object if nothing
    changes."""
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        items = tuple(plain_scalar(v) for v in value)
        return value if all(a is b for a, b in zip(items, value)) else items
    if type(value) is dict:
        items = {k: plain_scalar(v) for k, v in value.items()}
        return value if all(items[k] is value[k] for k in value) else items
    return plain_scalar(value)


# ------------------------------------------------------- deferred validation
_DEFERRED: contextvars.ContextVar[bool] = contextvars.ContextVar("sarnet_jax_defer_validation", default=False)


@contextlib.contextmanager
def deferred_validation() -> Iterator[None]:
    """Within this context, constructing (or :meth:`Config.replace`-ing) a
    config does not validate it.

    For building a config in steps (a preset, then the user's overrides) whose
    intermediate states need not be valid; validate the result once with
    :func:`validate_all` after the context."""
    token = _DEFERRED.set(True)
    try:
        yield
    finally:
        _DEFERRED.reset(token)


def validate_all(config: C) -> C:
    """Validate ``config`` and every :class:`Config` nested in its fields
    (innermost first; mappings and tuples of configs included); returns it."""
    if _DEFERRED.get():
        raise RuntimeError("validate_all inside deferred_validation() validates nothing")
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        nested = value.values() if isinstance(value, Mapping) else value if isinstance(value, tuple) else (value,)
        for item in nested:
            if isinstance(item, Config):
                validate_all(item)
    config.validate()
    return config


# ---------------------------------------------------------------- base class
@dataclasses.dataclass(frozen=True)
class Config:
    """Base for typed frozen configs: validated on construction, JSON-able.

    Subclasses are ``@dataclasses.dataclass(frozen=True)`` and override
    :meth:`validate`; fields may be scalars, strings, tuples, mappings with
    string keys, or nested :class:`Config` dataclasses.
    """

    def __post_init__(self) -> None:
        # numpy scalars (np.int64(3), np.float32(0.5)) become Python scalars, so
        # they validate like any int/float and the config stays JSON-able
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            plain = _plain_field(value)
            if plain is not value:
                object.__setattr__(self, f.name, plain)
        if not _DEFERRED.get():
            self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the field of any invalid value."""

    def replace(self: C, **changes: Any) -> C:
        """A validated copy with ``changes`` applied."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(f"{type(self).__name__} has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    # --------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (nested configs become dicts)."""
        return {f.name: _to_plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls: type[C], data: Mapping[str, Any]) -> C:
        """Inverse of :meth:`to_dict`; unknown keys are a :class:`ConfigError`."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields)
        if unknown:
            raise ConfigError(f"{cls.__name__}: unknown field(s) {sorted(unknown)}; known: {sorted(fields)}")
        hints = typing.get_type_hints(cls)
        kwargs = {name: from_plain(hints[name], value) for name, value in data.items()}
        return cls(**kwargs)

    @classmethod
    def from_json(cls: type[C], text: str) -> C:
        return cls.from_dict(json.loads(text))


def _to_plain(value: Any) -> Any:
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, Mapping):
        return {str(k): _to_plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_to_plain(v) for v in value]
    return value


def from_plain(hint: Any, value: Any) -> Any:
    """Rebuild ``value`` (parsed JSON) according to the annotation ``hint``."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            return from_plain(arg, value)
    if isinstance(hint, type) and issubclass(hint, Config) and isinstance(value, Mapping):
        return hint.from_dict(value)
    if origin in (dict, Mapping, typing.Mapping) or hint in (dict, Mapping):
        value_hint = args[1] if len(args) == 2 else Any
        return {k: from_plain(value_hint, v) for k, v in value.items()}
    if origin is tuple or hint is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(from_plain(args[0], v) for v in value)
        if args:
            return tuple(from_plain(a, v) for a, v in zip(args, value))
        return tuple(value)
    return value


@dataclasses.dataclass(frozen=True)
class TeamModel(Config):
    """One team's actor: a registered model name and its config fields."""

    #: name accepted by ``sarnet_jax.models.make`` (``sarnet``, ``commnet``, ...)
    name: str = "sarnet"
    #: keyword arguments of that model's config dataclass
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def validate(self) -> None:
        if not isinstance(self.name, str):
            raise ConfigError(f"TeamModel.name must be a str, got {self.name!r}")
        if not isinstance(self.kwargs, Mapping):
            raise ConfigError(f"TeamModel.kwargs must be a mapping, got {type(self.kwargs).__name__}")


def make_env_checked(env: str, env_kwargs: Mapping[str, Any], *, owner: str) -> tuple[Any, Any]:
    """``envs.make(env, **env_kwargs)``, with unknown names and rejected
    arguments reported as :class:`ConfigError` naming ``owner.env``/``owner.env_kwargs``."""
    import envs

    if env not in envs.registered():
        raise ConfigError(f"{owner}.env={env!r} is not registered; known: {envs.registered()}")
    try:
        made = envs.make(env, **dict(env_kwargs))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{owner}.env_kwargs={dict(env_kwargs)} rejected by {env!r}: {err}") from err
    return made


def make_model_checked(spec: TeamModel, *, where: str) -> Any:
    """``sarnet_jax.models.make`` for ``spec``; errors are :class:`ConfigError`
    naming ``where`` (e.g. ``"TD3Config.team_models['prey']"``)."""
    from sarnet_jax import models

    if not isinstance(spec, TeamModel):
        raise ConfigError(f"{where} must be a TeamModel, got {type(spec).__name__}")
    if spec.name not in models.registered():
        raise ConfigError(f"{where}.name={spec.name!r} is not a registered model; known: {models.registered()}")
    try:
        return models.make(spec.name, **dict(spec.kwargs))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}.kwargs={dict(spec.kwargs)} rejected by model {spec.name!r}: {err}") from err


def freeze_mapping(mapping: Mapping[str, Any] | None) -> types.MappingProxyType:
    """A read-only view of a copy of ``mapping`` for use as a frozen config field."""
    return types.MappingProxyType(dict(mapping or {}))
