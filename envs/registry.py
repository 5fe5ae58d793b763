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


#: the longest episode an environment may have (step counters are int32)
MAX_EPISODE_STEPS = 2**31 - 1


def make(name: str, **kwargs: Any) -> tuple[Any, Any]:
    """Build a registered environment and its default params.

    Every environment's episode length ``params.max_steps`` must be an int in
    ``[1, 2**31 - 1]``; anything else (``max_steps=0`` trains on empty
    episodes) is a ``ValueError`` naming ``max_steps``."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown environment {name!r}; registered environments: {', '.join(registered())}")
    if "max_steps" in kwargs:
        _check_max_steps(name, kwargs["max_steps"])
    env, params = _REGISTRY[name](**kwargs)
    if hasattr(params, "max_steps"):
        _check_max_steps(name, params.max_steps)
    return env, params


def _check_max_steps(name: str, value: Any) -> None:
    steps = None
    if not isinstance(value, bool) and getattr(value, "shape", ()) == ():
        kind = getattr(getattr(value, "dtype", None), "kind", "i" if isinstance(value, int) else None)
        if kind in ("i", "u"):
            steps = int(value)
    if steps is None or not 1 <= steps <= MAX_EPISODE_STEPS:
        raise ValueError(
            f"{name}: max_steps (the episode length) must be an int in [1, {MAX_EPISODE_STEPS}], got {value!r}"
        )
