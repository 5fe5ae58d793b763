"""Name -> environment factory registry: ``make(name, **kwargs) -> (env, params)``."""

from __future__ import annotations

from typing import Any, Callable

_REGISTRY: dict[str, Callable[..., tuple[Any, Any]]] = {}


def register(name: str, factory: Callable[..., tuple[Any, Any]]) -> None:
    """Register ``factory(**kwargs) -> (env, params)`` under ``name``."""
    if name in _REGISTRY:
        raise ValueError(f"environment {name!r} is already registered")
    _REGISTRY[name] = factory


def registered() -> list[str]:
    """Sorted list of registered environment names."""
    return sorted(_REGISTRY)


def make(name: str, **kwargs: Any) -> tuple[Any, Any]:
    """Build a registered environment and its default params."""
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown environment {name!r}; registered environments: {', '.join(registered())}"
        )
    return _REGISTRY[name](**kwargs)
