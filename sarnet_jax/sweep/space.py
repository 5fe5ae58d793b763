"""Search spaces: grids, random draws and their distributions, and the CLI's space items."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sarnet_jax.validation import check_int


@dataclasses.dataclass(frozen=True)
class Uniform:
    """Uniform on ``[low, high]``."""

    low: float
    high: float

    def __post_init__(self) -> None:
        _check_interval(self, positive=False)

    def sample(self, rng: np.random.Generator, size: int) -> list[float]:
        return [float(x) for x in rng.uniform(self.low, self.high, size)]


@dataclasses.dataclass(frozen=True)
class LogUniform:
    """Log-uniform on ``[low, high]`` (both > 0): for learning rates and weights."""

    low: float
    high: float

    def __post_init__(self) -> None:
        _check_interval(self, positive=True)

    def sample(self, rng: np.random.Generator, size: int) -> list[float]:
        return [float(x) for x in np.exp(rng.uniform(math.log(self.low), math.log(self.high), size))]


@dataclasses.dataclass(frozen=True)
class Choice:
    """Uniform over a finite list of values."""

    values: tuple[Any, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.values, (tuple, list)) or len(self.values) == 0:
            raise ValueError(f"Choice.values must be a non-empty sequence, got {self.values!r}")
        object.__setattr__(self, "values", tuple(self.values))

    def sample(self, rng: np.random.Generator, size: int) -> list[Any]:
        return [self.values[i] for i in rng.integers(0, len(self.values), size)]


Distribution = Uniform | LogUniform | Choice


def _check_interval(dist: Uniform | LogUniform, positive: bool) -> None:
    name = type(dist).__name__
    for field in ("low", "high"):
        value = getattr(dist, field)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name}.{field} must be a finite number, got {value!r}")
    if positive and dist.low <= 0:
        raise ValueError(f"{name}.low must be > 0, got {dist.low}")
    if dist.low > dist.high:
        raise ValueError(f"{name}: low={dist.low} must not exceed high={dist.high}")


@dataclasses.dataclass(frozen=True)
class Grid:
    """Cartesian product of per-field value lists, in the given field order
    (the last field varies fastest)."""

    values: Mapping[str, Sequence[Any]]

    def __post_init__(self) -> None:
        if not isinstance(self.values, Mapping) or not self.values:
            raise ValueError(f"Grid.values must be a non-empty mapping field -> values, got {self.values!r}")
        for name, vals in self.values.items():
            if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or len(vals) == 0:
                raise ValueError(f"Grid.values[{name!r}] must be a non-empty list of values, got {vals!r}")
        object.__setattr__(self, "values", {k: tuple(v) for k, v in self.values.items()})

    def points(self) -> list[dict[str, Any]]:
        names = list(self.values)
        return [dict(zip(names, combo)) for combo in itertools.product(*self.values.values())]


@dataclasses.dataclass(frozen=True)
class Random:
    """``num_points`` independent draws of every field from its distribution
    (numpy ``default_rng(seed)``: the same seed gives the same points)."""

    distributions: Mapping[str, Distribution]
    num_points: int
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.distributions, Mapping) or not self.distributions:
            raise ValueError("Random.distributions must be a non-empty mapping field -> distribution")
        for name, dist in self.distributions.items():
            if not isinstance(dist, (Uniform, LogUniform, Choice)):
                raise ValueError(f"Random.distributions[{name!r}] must be Uniform, LogUniform or Choice, got {dist!r}")
        check_int(self.num_points, "num_points", maximum=None, owner="Random")

    def points(self) -> list[dict[str, Any]]:
        rng = np.random.default_rng(self.seed)
        columns = {name: dist.sample(rng, self.num_points) for name, dist in self.distributions.items()}
        return [{name: columns[name][i] for name in columns} for i in range(self.num_points)]


Space = Grid | Random | Mapping[str, Sequence[Any]] | Sequence[Mapping[str, Any]]


def space_points(space: Space) -> list[dict[str, Any]]:
    """The points of ``space``: a :class:`Grid`, a :class:`Random`, a plain
    mapping (read as a grid) or an explicit list of point dicts."""
    if isinstance(space, (Grid, Random)):
        return space.points()
    if isinstance(space, Mapping):
        return Grid(space).points()
    if isinstance(space, Sequence) and not isinstance(space, (str, bytes)):
        points = [dict(p) for p in space]
        if not points or not all(isinstance(p, dict) and p for p in points):
            raise ValueError("space: an explicit list of points must be non-empty dicts field -> value")
        names = set(points[0])
        if any(set(p) != names for p in points):
            raise ValueError(f"space: every point must set the same fields; got {[sorted(p) for p in points]}")
        return points
    raise ValueError(f"space must be a Grid, Random, mapping or list of points, got {type(space).__name__}")


def parse_space_arg(text: str) -> tuple[str, list[Any] | Distribution]:
    """Parse one CLI space item.

    ``name=v1,v2,...`` is a grid axis; ``name=uniform:lo:hi``,
    ``name=loguniform:lo:hi`` and ``name=choice:v1,v2`` are distributions.
    Values are JSON literals (numbers, true/false) or strings; ``name=[...]``
    is a JSON array of values, for values that hold commas themselves
    (mappings such as ``env_kwargs=[{"num_agents": 3}, {"num_agents": 6}]``)."""
    if "=" not in text:
        raise ValueError(f"space item {text!r} must look like name=values")
    name, spec = text.split("=", 1)
    name, spec = name.strip(), spec.strip()
    if not name or not spec:
        raise ValueError(f"space item {text!r}: empty name or values")
    if spec.startswith("["):
        try:
            values = json.loads(spec)
        except json.JSONDecodeError as err:
            raise ValueError(
                f"space item {text!r}: a value list starting with '[' must be a JSON array: {err}"
            ) from err
        if not isinstance(values, list) or not values:
            raise ValueError(f"space item {text!r}: the JSON array of values is empty")
        return name, values
    kind, _, rest = spec.partition(":")
    if kind in ("uniform", "loguniform"):
        bounds = rest.split(":")
        if len(bounds) != 2:
            raise ValueError(f"space item {text!r}: expected {kind}:low:high")
        low, high = (float(b) for b in bounds)
        return name, (Uniform(low, high) if kind == "uniform" else LogUniform(low, high))
    if kind == "choice":
        return name, Choice(tuple(literal(v) for v in rest.split(",")))
    return name, [literal(v) for v in spec.split(",")]


def literal(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text
