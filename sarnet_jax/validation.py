"""The validators every config and model shares: each failure is a
:class:`ConfigError` (a ``ValueError``) whose message names the field, what
was expected and what was given.

This module sits below everything else in ``sarnet_jax`` (it imports nothing
from it), so the models, the trainers' configs and the CLI use the same checks.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from typing import Any

import numpy as np

#: the largest size a config may hold: sizes become int32 inside the compiled programs
INT32_MAX = 2**31 - 1


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field."""


def plain_scalar(value: Any) -> Any:
    """A numpy scalar (or 0-d array) as the Python scalar it holds
    (``np.int64(3)`` -> ``3``, ``np.float32(0.5)`` -> ``0.5``, ``np.bool_(True)``
    -> ``True``); any other value unchanged."""
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray) and value.ndim == 0):
        if value.dtype.kind in "biuf":
            return value.item()
    return value


# ---------------------------------------------------------------- validators
def _where(owner: str, field: str) -> str:
    return f"{owner}.{field}" if owner else field


def check_int(
    value: Any, field: str, *, minimum: int | None = 1, maximum: int | None = INT32_MAX, owner: str = ""
) -> int:
    """``value`` is an integer (a Python int or a numpy integer scalar, not a
    bool) in ``[minimum, maximum]`` (default: positive and at most
    :data:`INT32_MAX`, since sizes are int32 in the compiled programs).
    Returns it as a Python int."""
    name = _where(owner, field)
    value = plain_scalar(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ConfigError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{name} must be <= {maximum} (sizes are int32), got {value}")
    return value


def check_float(
    value: Any,
    field: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    owner: str = "",
) -> float:
    """``value`` is a finite real number in the given (closed by default) interval."""
    name = _where(owner, field)
    value = plain_scalar(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    try:
        value = float(value)
    except OverflowError:
        value = math.inf if value > 0 else -math.inf
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value}")
    too_low = low is not None and (value < low or (value == low and not low_inclusive))
    too_high = high is not None and (value > high or (value == high and not high_inclusive))
    if too_low or too_high:
        interval = (
            ("[" if low_inclusive else "(")
            + f"{'-inf' if low is None else low}, {'inf' if high is None else high}"
            + ("]" if high_inclusive else ")")
        )
        raise ConfigError(f"{name} must be in {interval}, got {value}")
    return value


def check_positive(value: Any, field: str, *, owner: str = "") -> float:
    """A finite number ``> 0``."""
    return check_float(value, field, low=0.0, low_inclusive=False, owner=owner)


def check_choice(value: Any, field: str, choices: Iterable[Any], *, owner: str = "") -> Any:
    """``value`` is one of ``choices``."""
    choices = list(choices)
    if value not in choices:
        raise ConfigError(f"{_where(owner, field)} must be one of {choices}, got {value!r}")
    return value


def check_divides(divisor: int, divisor_field: str, value: int, value_field: str, *, owner: str = "") -> None:
    """``divisor`` divides ``value`` exactly."""
    if value % divisor != 0:
        raise ConfigError(
            f"{_where(owner, divisor_field)}={divisor} must divide "
            f"{_where(owner, value_field)}={value} (remainder {value % divisor})"
        )
