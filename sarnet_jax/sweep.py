"""Hyperparameter sweeps: points × seeds in one jit, chunked and sharded.

Any trainer works that follows the project's shape:

- a frozen, validated config dataclass (:class:`sarnet_jax.training.Config`);
- ``make_trainer(config)`` returning an object whose ``train(key, hparams)``
  is pure and returns ``(state, metrics)`` (or just ``metrics``), with every
  metric leaf stacked over training segments ``[num_segments, ...]``;
- an ``HParams`` pytree (a dataclass of traced scalars) with
  ``HParams.from_config(config)``; its fields are config fields that do not
  change shapes (learning rates, γ, τ, regularisers, temperatures, PER α/β).

Both are found next to the config class (its module or package, e.g.
``sarnet_jax.algos.td3``) unless passed explicitly.

How a sweep runs
----------------
Each point of the space is applied with ``config.replace(**point)`` (so the
values are validated like any config) and turned into its ``HParams``. A run
is (point, seed) with key ``jax.random.key(seed)``; every point uses the same
seeds (common random numbers, so points differ only in hyperparameters) and
run (p, s) is bit-for-bit the individual run
``make_trainer(config).train(jax.random.key(seeds[s]), HParams.from_config(
config.replace(**points[p])))``, up to float reassociation under ``vmap``.

Runs are grouped: a *group* is one point with a block of ``S_c`` of its seeds
(``S_c`` divides the number of seeds). One compiled program runs
``G`` groups as a nested ``vmap`` (outer: groups, each with its own
``HParams``; inner: the group's seeds sharing them), with the group axis
sharded over a 1-D device mesh (:mod:`sarnet_jax.sharding`), ``G`` a
multiple of the device count (the last call is padded with copies of a real
group, whose results are dropped). When the runs would not fit in device
memory (estimated from the compiled program's ``memory_analysis()``) or
exceed ``max_parallel`` per device, they are split into several calls of the
same compiled program.

The result (:class:`SweepResult`) keeps every metric for every run
(``[P, S, num_segments]``), scores each run by a chosen metric (mean of its
last ``last`` segments, NaN-aware), ranks points by their mean over seeds and
writes ``sweep.json``, ``sweep.md`` and one reproducible config JSON per
point.

``sarnet_jax.sweep`` is this module and is also callable as the
:func:`sweep` function: ``sarnet_jax.sweep(config, space, seeds)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import itertools
import json
import math
import sys
import time
import types
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sarnet_jax.training.config import Config, ConfigError

# ===================================================================== spaces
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
                raise ValueError(
                    f"Random.distributions[{name!r}] must be Uniform, LogUniform or Choice, got {dist!r}"
                )
        if isinstance(self.num_points, bool) or not isinstance(self.num_points, int) or self.num_points < 1:
            raise ValueError(f"Random.num_points must be an int >= 1, got {self.num_points!r}")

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
    Values are JSON literals (numbers, true/false) or strings."""
    if "=" not in text:
        raise ValueError(f"space item {text!r} must look like name=values")
    name, spec = text.split("=", 1)
    name, spec = name.strip(), spec.strip()
    if not name or not spec:
        raise ValueError(f"space item {text!r}: empty name or values")
    kind, _, rest = spec.partition(":")
    if kind in ("uniform", "loguniform"):
        bounds = rest.split(":")
        if len(bounds) != 2:
            raise ValueError(f"space item {text!r}: expected {kind}:low:high")
        low, high = (float(b) for b in bounds)
        return name, (Uniform(low, high) if kind == "uniform" else LogUniform(low, high))
    if kind == "choice":
        return name, Choice(tuple(_literal(v) for v in rest.split(",")))
    return name, [_literal(v) for v in spec.split(",")]


def _literal(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


# ============================================================ trainer target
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
    given callables, else the attributes of that name in the config class's
    module or its parent package (``sarnet_jax.algos.td3.config`` →
    ``sarnet_jax.algos.td3``)."""
    if not isinstance(config, Config):
        raise TypeError(f"sweep: config must be a sarnet_jax Config dataclass, got {type(config).__name__}")
    module_name = type(config).__module__
    candidates = [module_name]
    if "." in module_name:
        candidates.append(module_name.rsplit(".", 1)[0])
    modules = [importlib.import_module(name) for name in candidates]

    def find(attr: str) -> Any:
        for module in modules:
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


def point_configs(config: Config, points: Sequence[Mapping[str, Any]], traced_fields: Sequence[str]) -> list[Config]:
    """``config.replace(**point)`` for every point, after checking that each
    swept field is a traced hyperparameter (shapes must stay static)."""
    config_fields = {f.name for f in dataclasses.fields(config)}
    own = type(config).__name__
    for name in points[0]:
        if name not in config_fields:
            raise ConfigError(f"sweep: {own} has no field {name!r}; traced fields are {sorted(traced_fields)}")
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


# ==================================================================== planning
@dataclasses.dataclass(frozen=True)
class Plan:
    """How ``num_points × num_seeds`` runs are laid out on the devices.

    A group is one point with ``seeds_per_group`` consecutive seeds; groups are
    ordered point-major. Each call runs ``groups_per_call`` groups (a multiple
    of ``num_devices``, ``groups_per_call / num_devices`` per device) as one
    nested vmap; ``num_calls`` calls of the same compiled program cover all
    groups, the last padded with ``padding`` copies of a real group."""

    num_points: int
    num_seeds: int
    num_devices: int
    seeds_per_group: int
    groups_per_call: int

    @property
    def num_groups(self) -> int:
        return self.num_points * (self.num_seeds // self.seeds_per_group)

    @property
    def num_calls(self) -> int:
        return math.ceil(self.num_groups / self.groups_per_call)

    @property
    def padding(self) -> int:
        return self.num_calls * self.groups_per_call - self.num_groups

    @property
    def runs_per_device(self) -> int:
        """Runs vmapped together on one device in one call."""
        return self.groups_per_call // self.num_devices * self.seeds_per_group

    def group(self, index: int) -> tuple[int, int]:
        """``(point, first seed index)`` of group ``index``."""
        blocks = self.num_seeds // self.seeds_per_group
        return index // blocks, (index % blocks) * self.seeds_per_group


def make_plan(num_points: int, num_seeds: int, num_devices: int, capacity: int | None = None) -> Plan:
    """The layout with the fewest calls, then the least padding, then the
    largest seed blocks, such that at most ``capacity`` runs share one device
    in one call (``None``: unlimited)."""
    for name, value in (("num_points", num_points), ("num_seeds", num_seeds), ("num_devices", num_devices)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"make_plan: {name} must be an int >= 1, got {value!r}")
    if capacity is not None and (isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1):
        raise ValueError(f"make_plan: capacity must be an int >= 1 or None, got {capacity!r}")
    total = num_points * num_seeds
    # no device needs more than its even share of all runs
    cap = math.ceil(total / num_devices) if capacity is None else min(capacity, math.ceil(total / num_devices))
    best, best_key = None, None
    for block in (d for d in range(1, num_seeds + 1) if num_seeds % d == 0 and d <= cap):
        groups = num_points * (num_seeds // block)
        per_device = max(1, min(cap // block, math.ceil(groups / num_devices)))
        plan = Plan(num_points, num_seeds, num_devices, block, per_device * num_devices)
        key = (plan.num_calls, plan.padding * block, -block)
        if best_key is None or key < best_key:
            best, best_key = plan, key
    assert best is not None  # block 1 always qualifies (cap >= 1)
    return best


# ==================================================================== result
@dataclasses.dataclass
class SweepResult:
    """All runs of a sweep.

    - ``points[p]``: the swept values of point p; ``configs[p]``: its full
      config; ``seeds[s]``: seed s (key ``jax.random.key(seeds[s])``).
    - ``metrics[name]: [P, S, ...]`` every metric the trainer returned
      (per segment: ``[P, S, num_segments]``).
    - ``scores: [P, S]`` the ranking metric per run; ``order``: point indices
      best first (NaN scores last).
    """

    points: list[dict[str, Any]]
    configs: list[Config]
    seeds: list[int]
    metrics: dict[str, np.ndarray]
    metric: str
    mode: str
    last: int
    scores: np.ndarray
    order: list[int]
    timing: dict[str, Any]
    plan: Plan

    @property
    def mean(self) -> np.ndarray:
        """``[P]`` mean score over seeds (NaN seeds ignored)."""
        return _nan_reduce(np.nanmean, self.scores)

    @property
    def std(self) -> np.ndarray:
        """``[P]`` standard deviation over seeds (NaN seeds ignored)."""
        return _nan_reduce(np.nanstd, self.scores)

    @property
    def best(self) -> tuple[dict[str, Any], Config]:
        """The best point's values and its config."""
        return self.points[self.order[0]], self.configs[self.order[0]]

    def rows(self) -> list[dict[str, Any]]:
        """Ranked table rows: rank, point, values, mean, std, per-seed scores."""
        mean, std = self.mean, self.std
        return [
            {
                "rank": rank + 1,
                "point": p,
                "values": self.points[p],
                "mean": _jsonable(mean[p]),
                "std": _jsonable(std[p]),
                "per_seed": {str(s): _jsonable(v) for s, v in zip(self.seeds, self.scores[p])},
            }
            for rank, p in enumerate(self.order)
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary: ranking, per-seed scores, every metric's final
        value per run, the ranking metric's curve per run, configs, timing."""
        finals = {name: _last_value(v) for name, v in self.metrics.items()}
        curves = self.metrics[self.metric]
        return {
            "metric": self.metric,
            "mode": self.mode,
            "last_segments": self.last,
            "seeds": self.seeds,
            "config_class": f"{type(self.configs[0]).__module__}.{type(self.configs[0]).__qualname__}",
            "plan": {**dataclasses.asdict(self.plan), "num_calls": self.plan.num_calls, "padding": self.plan.padding},
            "timing": self.timing,
            "ranking": [
                {
                    **row,
                    "config": self.configs[row["point"]].to_dict(),
                    "final": {
                        name: {str(s): _jsonable(v) for s, v in zip(self.seeds, vals[row["point"]])}
                        for name, vals in finals.items()
                    },
                    "curve": {str(s): _jsonable(c) for s, c in zip(self.seeds, curves[row["point"]])},
                }
                for row in self.rows()
            ],
        }

    def to_markdown(self) -> str:
        names = list(self.points[0])
        lines = [
            f"# Sweep: {type(self.configs[0]).__name__}, ranked by `{self.metric}` ({self.mode}, "
            f"mean of the last {self.last} segment(s), then over seeds)",
            "",
            f"{len(self.points)} points × {len(self.seeds)} seeds (seeds {self.seeds}); "
            f"{self.plan.num_calls} call(s) of {self.plan.groups_per_call} group(s) × "
            f"{self.plan.seeds_per_group} seed(s) over {self.plan.num_devices} device(s); "
            f"compile {self.timing['compile_s']:.1f} s, run {self.timing['run_s']:.1f} s.",
            "",
            "| rank | point | " + " | ".join(names) + " | mean | std | "
            + " | ".join(f"seed {s}" for s in self.seeds) + " |",
            "|" + "---|" * (4 + len(names) + len(self.seeds)),
        ]
        for row in self.rows():
            cells = [str(row["rank"]), str(row["point"])]
            cells += [_fmt(row["values"][n]) for n in names]
            cells += [_fmt(row["mean"]), _fmt(row["std"])]
            cells += [_fmt(v) for v in row["per_seed"].values()]
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "Reproduce point `p`, seed `s`: `configs/point_<p>.json` holds its full config; run it with "
            "`make_trainer(Config.from_json(...)).train(jax.random.key(s), HParams.from_config(config))`.",
            "",
        ]
        return "\n".join(lines)

    def write(self, out_dir: str | Path) -> Path:
        """Write ``sweep.json``, ``sweep.md`` and ``configs/point_<p>.json``
        under ``out_dir`` (process 0 only on multi-host); return the directory."""
        from sarnet_jax.sharding import is_main_process

        out = Path(out_dir)
        if not is_main_process():
            return out
        (out / "configs").mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n")
        (out / "sweep.md").write_text(self.to_markdown())
        for p, cfg in enumerate(self.configs):
            (out / "configs" / f"point_{p}.json").write_text(cfg.to_json() + "\n")
        return out


def _nan_reduce(fn: Callable, x: np.ndarray) -> np.ndarray:
    out = np.full(x.shape[0], np.nan)
    finite = np.any(np.isfinite(x), axis=1)
    if finite.any():
        out[finite] = fn(x[finite], axis=1)
    return out


def _last_value(x: np.ndarray) -> np.ndarray:
    """``[P, S, T, ...]`` → ``[P, S]``: the last segment (mean over trailing axes)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim > 2:
        x = x[:, :, -1]
    return x.reshape(x.shape[0], x.shape[1], -1).mean(-1)


def _jsonable(x: Any) -> Any:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim:
        return [_jsonable(v) for v in x]
    return float(x) if np.isfinite(x) else None


def _fmt(x: Any) -> str:
    if x is None:
        return "nan"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def run_scores(values: np.ndarray, last: int) -> np.ndarray:
    """``[P, S, num_segments]`` (or ``[P, S]``) → ``[P, S]``: NaN-aware mean
    over the last ``last`` segments (NaN only if all of them are NaN, e.g. no
    episode finished)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 2:
        return values
    if values.ndim != 3:
        raise ValueError(f"sweep: the ranking metric must be [num_segments] per run, got shape {values.shape[2:]}")
    tail = values[:, :, -last:]
    finite = np.isfinite(tail)
    count = finite.sum(-1)
    total = np.where(finite, tail, 0.0).sum(-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def rank(mean: np.ndarray, mode: str) -> list[int]:
    """Point indices best first; NaN means rank last; ties keep point order."""
    if mode not in ("max", "min"):
        raise ValueError(f"sweep: mode must be 'max' or 'min', got {mode!r}")
    key = np.where(np.isnan(mean), np.inf, -mean if mode == "max" else mean)
    return [int(i) for i in np.argsort(key, kind="stable")]


# ===================================================================== sweep
def _train_metrics(trainer: Any, key: Any, hparams: Any) -> Any:
    """One run's metrics: the trainer's ``(state, metrics)`` minus the state
    (dropping it lets XLA free the final replay buffer and networks early)."""
    out = trainer.train(key, hparams)
    metrics = out[1] if isinstance(out, tuple) and len(out) == 2 else out
    return _flat(metrics) if isinstance(metrics, Mapping) else metrics


def _flat(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested metric dicts → one level with ``/``-joined names (traceable)."""
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        full = f"{prefix}/{name}" if prefix else str(name)
        if isinstance(value, Mapping):
            out.update(_flat(value, full))
        else:
            out[full] = value
    return out


def make_block_fn(trainer: Any) -> Callable[[Any, Any], Any]:
    """``(key_data [G, S_c, *key], hparams leaves [G]) -> metrics [G, S_c, ...]``:
    a nested vmap, groups outside (own hyperparameters), seeds inside."""
    import jax

    def run(key_data, hparams):
        return _train_metrics(trainer, jax.random.wrap_key_data(key_data), hparams)

    per_seed = jax.vmap(run, in_axes=(0, None))
    return jax.vmap(per_seed, in_axes=(0, 0))


def _memory_bytes(compiled: Any) -> int | None:
    """Per-device bytes a compiled program needs (arguments + outputs +
    temporaries − aliased), or None where the backend does not say."""
    try:
        stats = compiled.memory_analysis()
    except (NotImplementedError, RuntimeError, AttributeError):
        return None
    if stats is None:
        return None
    total = (
        stats.argument_size_in_bytes
        + stats.output_size_in_bytes
        + stats.temp_size_in_bytes
        + stats.generated_code_size_in_bytes
        - stats.alias_size_in_bytes
    )
    return int(total)


def sweep(
    config: Config,
    space: Space,
    seeds: int | Sequence[int] = 1,
    *,
    metric: str,
    mode: str = "max",
    last: int = 1,
    max_parallel: int | None = None,
    memory_budget: int | None = None,
    devices: Sequence[Any] | None = None,
    out_dir: str | Path | None = None,
    make_trainer: Callable[[Config], Any] | None = None,
    hparams_from_config: Callable[[Config], Any] | None = None,
    verbose: bool = False,
) -> SweepResult:
    """Run every point of ``space`` with every seed, in as few jit calls as fit.

    Args:
      config: base config; each point overrides some of its traced fields.
      space: :class:`Grid`, :class:`Random`, a mapping ``field -> values``
        (a grid) or a list of point dicts.
      seeds: a count ``n`` (seeds ``0..n-1``) or explicit ints.
      metric: the metric to rank by (a key of the trainer's metrics, e.g.
        ``"return/agents"``).
      mode: ``"max"`` or ``"min"``.
      last: score each run by the NaN-aware mean of its last ``last`` segments.
      max_parallel: at most this many runs vmapped together on one device
        (default: as many as fit ``memory_budget``).
      memory_budget: bytes one device may use (default:
        :func:`sarnet_jax.sharding.device_memory_budget`); ignored when
        ``max_parallel`` is given.
      devices: devices to shard over (default ``jax.devices()``: every device
        of every host).
      out_dir: if given, write the result there (:meth:`SweepResult.write`).
      make_trainer, hparams_from_config: override :func:`resolve_target`.
      verbose: print the plan and timings.

    Returns:
      :class:`SweepResult`.
    """
    import jax

    from sarnet_jax import sharding

    target = resolve_target(config, make_trainer, hparams_from_config)
    points = space_points(space)
    configs = point_configs(config, points, target.traced_fields)
    seed_list = _seed_list(seeds)
    if isinstance(last, bool) or not isinstance(last, int) or last < 1:
        raise ValueError(f"sweep: last must be an int >= 1, got {last!r}")
    if mode not in ("max", "min"):
        raise ValueError(f"sweep: mode must be 'max' or 'min', got {mode!r}")
    if memory_budget is not None and (isinstance(memory_budget, bool) or not isinstance(memory_budget, int)
                                      or memory_budget < 1):
        raise ValueError(f"sweep: memory_budget must be a positive int of bytes, got {memory_budget!r}")
    if max_parallel is not None and (isinstance(max_parallel, bool) or not isinstance(max_parallel, int) or max_parallel < 1):
        raise ValueError(f"sweep: max_parallel must be an int >= 1, got {max_parallel!r}")

    # Host-side inputs: one HParams per point, one key per seed (identical on every process).
    hparams = jax.tree.map(
        lambda *xs: np.stack([np.asarray(x) for x in xs]), *[target.hparams_from_config(c) for c in configs]
    )
    key_data = np.stack([np.asarray(jax.random.key_data(jax.random.key(s))) for s in seed_list])

    mesh = sharding.run_mesh(devices)
    num_devices = mesh.devices.size
    shard = sharding.run_sharding(mesh)
    if memory_budget is not None:
        budget = memory_budget
    else:
        # read on this process's own device; the smallest over hosts, so that
        # every process of a multi-host launch plans (and compiles) the same calls
        budget = sharding.min_over_processes(sharding.device_memory_budget(sharding.local_device(mesh.devices.flat)))
    say = verbose and sharding.is_main_process()

    def compile_plan(plan: Plan):
        keys_shape = jax.ShapeDtypeStruct((plan.groups_per_call, plan.seeds_per_group, *key_data.shape[1:]), key_data.dtype, sharding=shard)
        hp_shape = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct((plan.groups_per_call, *x.shape[1:]), x.dtype, sharding=shard), hparams
        )
        # A fresh trainer per compile: a trainer may cache trace-time values
        # (e.g. jitted initialisers), which must not leak between traces.
        block_fn = make_block_fn(target.make_trainer(config))
        fn = jax.jit(block_fn, in_shardings=(shard, shard), out_shardings=shard)
        with sharding.env_shards_vmapped():  # the runs hold the devices; a PPO run's env shards stay on its own
            lowered = fn.lower(keys_shape, hp_shape)
        # Check the ranking metric before paying for the compile.
        out_info = lowered.out_info
        if not isinstance(out_info, Mapping) or metric not in out_info:
            names = sorted(out_info) if isinstance(out_info, Mapping) else type(out_info).__name__
            raise ValueError(f"sweep: metric {metric!r} is not among the trainer's metrics {names}")
        return lowered.compile()

    # ---- plan: fit the memory budget (or the user's cap), one compile per try
    compile_s = 0.0
    plan = make_plan(len(points), len(seed_list), num_devices, max_parallel)
    while True:
        start = time.perf_counter()
        compiled = compile_plan(plan)
        compile_s += time.perf_counter() - start
        needed = _memory_bytes(compiled)
        if max_parallel is not None or needed is None or needed <= budget or plan.runs_per_device == 1:
            break
        # Every run of a call holds its own state: scale the capacity down.
        per_run = needed / plan.runs_per_device
        capacity = max(1, min(plan.runs_per_device - 1, int(budget // per_run)))
        if say:
            print(f"sweep: {plan.runs_per_device} runs/device need {format_bytes(needed)} > budget "
                  f"{format_bytes(budget)}; retrying with {capacity}", file=sys.stderr)
        plan = make_plan(len(points), len(seed_list), num_devices, capacity)
    # Multi-host: every process must run this very plan (else the first call hangs).
    fingerprint = json.dumps([points, seed_list, metric, type(config).__qualname__], sort_keys=True, default=str)
    sharding.check_same_on_all_processes(
        "sweep: the plan (points, seeds, seeds per group, groups per call, calls, space)",
        (plan.num_points, plan.num_seeds, plan.seeds_per_group, plan.groups_per_call, plan.num_calls,
         zlib.crc32(fingerprint.encode()) & 0x7FFFFFFF),
    )
    if needed is not None and needed > budget and max_parallel is None and sharding.is_main_process():
        print(f"sweep: warning: one run per device needs {format_bytes(needed)}, over the budget "
              f"{format_bytes(budget)}; running anyway", file=sys.stderr)
    if say:
        print(f"sweep: {plan}, {plan.num_calls} call(s), "
              f"{'?' if needed is None else format_bytes(needed)}/device", file=sys.stderr)

    # ---- run the calls
    outputs = []
    start = time.perf_counter()
    for call in range(plan.num_calls):
        groups = [min(call * plan.groups_per_call + g, plan.num_groups - 1) for g in range(plan.groups_per_call)]
        point_idx = np.array([plan.group(g)[0] for g in groups])
        seed_idx = np.array([[plan.group(g)[1] + j for j in range(plan.seeds_per_group)] for g in groups])
        block_keys = sharding.put_global(key_data[seed_idx], shard)
        block_hp = sharding.put_global(jax.tree.map(lambda x: x[point_idx], hparams), shard)
        outputs.append(sharding.gather(compiled(block_keys, block_hp)))
    run_s = time.perf_counter() - start

    # ---- reassemble [P, S, ...], dropping the padded groups
    metrics = {}
    flat = {name: np.concatenate([o[name] for o in outputs])[: plan.num_groups] for name in outputs[0]}
    for name, value in flat.items():
        per_point = value.reshape(len(points), len(seed_list), *value.shape[2:])
        metrics[name] = per_point
    scores = run_scores(metrics[metric], last)
    result = SweepResult(
        points=points,
        configs=configs,
        seeds=seed_list,
        metrics=metrics,
        metric=metric,
        mode=mode,
        last=last,
        scores=scores,
        order=rank(_nan_reduce(np.nanmean, scores), mode),
        timing={
            "compile_s": compile_s,
            "run_s": run_s,
            "memory_per_device_bytes": needed,
            "memory_budget_bytes": None if max_parallel is not None else int(budget),
            "devices": [str(d) for d in mesh.devices.flat],
            "processes": jax.process_count(),
        },
        plan=plan,
    )
    if out_dir is not None:
        result.write(out_dir)
    return result


def format_bytes(num_bytes: float) -> str:
    """``num_bytes`` in the largest binary unit that keeps it >= 1 (B, KiB,
    MiB, GiB, TiB), three significant figures: ``"6.18 KiB"``, ``"512 B"``."""
    value = float(num_bytes)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(value) < 1024:
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.3g} {unit}"
        value /= 1024
    return f"{value:.3g} TiB"


def _seed_list(seeds: int | Sequence[int]) -> list[int]:
    if isinstance(seeds, bool):
        raise ValueError(f"sweep: seeds must be a count or a list of ints, got {seeds!r}")
    if isinstance(seeds, int):
        if seeds < 1:
            raise ValueError(f"sweep: seeds must be >= 1, got {seeds}")
        return list(range(seeds))
    out = list(seeds)
    if not out or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in out):
        raise ValueError(f"sweep: seeds must be non-negative ints, got {seeds!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"sweep: seeds must be distinct, got {out}")
    return [int(s) for s in out]


# ======================================================================= CLI
def _config_class(algo: str) -> type[Config]:
    """``td3`` → the Config class exported by ``sarnet_jax.algos.td3``;
    ``package.module:Class`` → that class."""
    if ":" in algo:
        module_name, cls_name = algo.split(":", 1)
        cls = getattr(importlib.import_module(module_name), cls_name)
    else:
        try:
            module = importlib.import_module(f"sarnet_jax.algos.{algo}")
        except ModuleNotFoundError as err:
            raise ValueError(f"--algo {algo!r}: no module sarnet_jax.algos.{algo}") from err
        found = [
            getattr(module, name)
            for name in getattr(module, "__all__", dir(module))
            if name.endswith("Config") and isinstance(getattr(module, name), type)
            and issubclass(getattr(module, name), Config)
        ]
        if len(found) != 1:
            raise ValueError(f"--algo {algo!r}: expected one *Config class in sarnet_jax.algos.{algo}, found {found}")
        cls = found[0]
    if not (isinstance(cls, type) and issubclass(cls, Config)):
        raise ValueError(f"--algo {algo!r} is not a Config class")
    return cls


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``sweep`` command's arguments (shared by :func:`add_cli` and :func:`main`)."""
    parser.add_argument("--algo", default="td3", help="trainer: td3, reinforce, or package.module:ConfigClass")
    parser.add_argument("--config", type=Path, help="base config JSON (default: the trainer's defaults)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=JSON",
                        help="override a base config field, e.g. --set num_envs=64 --set 'env_kwargs={\"num_agents\": 3}'")
    parser.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                        help="grid axis, e.g. --grid actor_lr=1e-3,3e-4")
    parser.add_argument("--random", action="append", default=[], metavar="FIELD=DIST",
                        help="random axis: uniform:LO:HI, loguniform:LO:HI or choice:V1,V2")
    parser.add_argument("--num-points", type=int, default=8, help="points drawn for --random")
    parser.add_argument("--space-seed", type=int, default=0, help="seed of the --random draws")
    parser.add_argument("--seeds", default="4", help="a count (0..n-1) or a comma list of seeds")
    parser.add_argument("--metric", required=True, help="metric to rank by, e.g. return/agents")
    parser.add_argument("--mode", choices=("max", "min"), default="max")
    parser.add_argument("--last", type=int, default=1, help="score = mean of the last LAST segments")
    parser.add_argument("--max-parallel", type=int, help="most runs vmapped together on one device")
    parser.add_argument("--memory-budget-gib", type=float, help="device memory a sweep may use (GiB)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (sweep.json, sweep.md, configs/)")
    parser.add_argument("--distributed", action="store_true",
                        help="multi-host: call jax.distributed.initialize (SARNET_* env vars or auto-detection)")
    parser.set_defaults(func=_cmd_sweep)


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sweep`` on an ``argparse`` subparsers object; the parsed
    namespace's ``func(args)`` runs it."""
    parser = subparsers.add_parser("sweep", help="hyperparameter sweep: points × seeds in one jit",
                                   description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return parser


def build_space(args: argparse.Namespace) -> Space:
    if bool(args.grid) == bool(args.random):
        raise ValueError("sweep: give either --grid items or --random items (not both, not neither)")
    if args.grid:
        axes = dict(parse_space_arg(item) for item in args.grid)
        bad = [k for k, v in axes.items() if not isinstance(v, list)]
        if bad:
            raise ValueError(f"sweep: --grid {bad} must be value lists, not distributions (use --random)")
        return Grid(axes)
    dists = {}
    for item in args.random:
        name, dist = parse_space_arg(item)
        dists[name] = Choice(tuple(dist)) if isinstance(dist, list) else dist
    return Random(dists, args.num_points, args.space_seed)


def build_config(args: argparse.Namespace) -> Config:
    cls = _config_class(args.algo)
    base = cls.from_json(args.config.read_text()).to_dict() if args.config else cls().to_dict()
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set {item!r} must look like FIELD=VALUE")
        name, value = item.split("=", 1)
        base[name.strip()] = _literal(value)
    return cls.from_dict(base)


def run_cli(args: argparse.Namespace) -> SweepResult:
    from sarnet_jax import sharding

    if args.distributed:
        sharding.initialize(auto=True)
    seeds = [int(s) for s in args.seeds.split(",")] if "," in args.seeds else int(args.seeds)
    result = sweep(
        build_config(args),
        build_space(args),
        seeds,
        metric=args.metric,
        mode=args.mode,
        last=args.last,
        max_parallel=args.max_parallel,
        memory_budget=None if args.memory_budget_gib is None else int(args.memory_budget_gib * 2**30),
        out_dir=args.out,
        verbose=True,
    )
    if sharding.is_main_process():
        print(result.to_markdown())
        print(f"wrote {args.out / 'sweep.json'} and {args.out / 'sweep.md'}")
    return result


def _cmd_sweep(args: argparse.Namespace) -> int:
    """``func`` of the parsed namespace: run, exit 0; bad input exits 2 with the message."""
    try:
        run_cli(args)
    except (ConfigError, ValueError) as err:
        raise SystemExit(f"sarnet-jax sweep: error: {err}") from err
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``sarnet-jax sweep ...`` as a standalone entry point."""
    parser = argparse.ArgumentParser(prog="sarnet-jax sweep", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)


# ``sarnet_jax.sweep(config, space, seeds, ...)`` calls :func:`sweep` while
# ``sarnet_jax.sweep.add_cli`` etc. stay module attributes.
class _CallableModule(types.ModuleType):
    def __call__(self, *args: Any, **kwargs: Any) -> SweepResult:
        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule

__all__ = [
    "Choice",
    "Grid",
    "LogUniform",
    "Plan",
    "Random",
    "SweepResult",
    "Target",
    "Uniform",
    "add_cli",
    "main",
    "make_plan",
    "parse_space_arg",
    "resolve_target",
    "space_points",
    "sweep",
]

if __name__ == "__main__":  # python -m sarnet_jax.sweep ...
    sys.exit(main())
