"""Hyperparameter sweeps: points × seeds in one jit, chunked and sharded.

Any trainer works that follows the project's shape:

- a frozen, validated config dataclass (:class:`sarnet_jax.training.Config`);
- ``make_trainer(config)`` returning an object whose ``train(key, hparams)``
  is pure and returns ``(state, metrics)`` (or just ``metrics``), with every
  metric leaf stacked over training segments ``[num_segments, ...]``;
- an ``HParams`` pytree (a dataclass of traced scalars) with
  ``HParams.from_config(config)``; its fields are config fields that do not
  change shapes (learning rates, γ, τ, regularisers, temperatures, PER α/β).
  Both trainers generate it from the fields their config declares with
  :func:`sarnet_jax.training.hparams.traced`
  (:func:`~sarnet_jax.training.hparams.hparams_class`); a trainer of your own
  can do the same.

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
same compiled program. A trainer with the segment interface (``init``,
``warmup``, ``train_segment``: both of the project's) runs each call one
segment at a time, so the host reports progress and a killed sweep keeps the
segments it finished (``progress.json``, ``runs/point_<p>/metrics.csv``).

The result (:class:`SweepResult`) keeps every metric for every run
(``[P, S, num_segments]``), scores each run by a chosen metric (mean of its
last ``last`` segments, NaN-aware), ranks points by their mean over seeds and
writes ``sweep.json``, ``sweep.md``, one reproducible config JSON per
point and, for per-segment metrics, ``curves.png`` and each point's
``runs/point_<p>/metrics.csv``.

Static fields (widths, batch sizes, ``shared_batch``, ``env_kwargs``, ...)
can be swept in the same space: the points are split by their static
values, each group is one sweep of its own compiled program, the groups run
one after another and their results are merged in the space's order (the
result's ``static_groups`` record each group's plan and timing).

Modules: :mod:`~.space` (grids, random draws), :mod:`~.target` (the trainer
and its traced fields), :mod:`~.plan` (the device layout), :mod:`~.execute`
(:func:`sweep`), :mod:`~.result` (:class:`SweepResult`), :mod:`~.cli` (the
``sarnet-jax sweep`` command). Call it as ``from sarnet_jax.sweep import
sweep; sweep(config, space, seeds, metric=...)``.
"""

from sarnet_jax.sweep.cli import add_cli, build_config, build_space, main
from sarnet_jax.sweep.execute import make_block_fn, sweep
from sarnet_jax.sweep.plan import Plan, format_bytes, make_plan
from sarnet_jax.sweep.result import SweepResult, rank, run_scores
from sarnet_jax.sweep.space import Choice, Grid, LogUniform, Random, Uniform, parse_space_arg, space_points
from sarnet_jax.sweep.target import Target, point_configs, resolve_target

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
    "build_config",
    "build_space",
    "format_bytes",
    "main",
    "make_block_fn",
    "make_plan",
    "parse_space_arg",
    "point_configs",
    "rank",
    "resolve_target",
    "run_scores",
    "space_points",
    "sweep",
]
