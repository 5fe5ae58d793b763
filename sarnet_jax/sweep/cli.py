"""Hyperparameter sweeps from the command line: points × seeds in one jit,
chunked and sharded (``sarnet-jax sweep``, ``python -m sarnet_jax.sweep``)."""

from __future__ import annotations

import argparse
import functools
import importlib
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sarnet_jax.algos import registry
from sarnet_jax.sweep.execute import sweep
from sarnet_jax.sweep.result import SweepResult
from sarnet_jax.sweep.space import Choice, Grid, Random, Space, literal, parse_space_arg
from sarnet_jax.training.config import Config, ConfigError, from_plain


def _config_class(algo: str) -> type[Config]:
    """A registered algorithm's name (``td3``, ``reinforce``: its config class
    from :mod:`sarnet_jax.algos.registry`), or ``package.module:Class`` (a
    trainer of the user's own)."""
    if ":" in algo:
        module_name, cls_name = algo.split(":", 1)
        cls = getattr(importlib.import_module(module_name), cls_name)
    elif algo in registry.names():
        cls = registry.algo(algo).config_cls
    else:
        raise ValueError(
            f"--algo {algo!r}: not a registered algorithm {list(registry.names())} nor package.module:ConfigClass"
        )
    if not (isinstance(cls, type) and issubclass(cls, Config)):
        raise ValueError(f"--algo {algo!r} is not a Config class")
    return cls


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``sweep`` command's arguments (shared by :func:`add_cli` and :func:`main`)."""
    parser.add_argument("--algo", default="td3", help="trainer: td3, reinforce, or package.module:ConfigClass")
    parser.add_argument("--config", type=Path, help="base config JSON (default: the trainer's defaults)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=JSON",
        help="override a base config field, e.g. --set num_envs=64 --set 'env_kwargs={\"num_agents\": 3}'",
    )
    parser.add_argument(
        "--grid", action="append", default=[], metavar="FIELD=V1,V2", help="grid axis, e.g. --grid actor_lr=1e-3,3e-4"
    )
    parser.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="FIELD=DIST",
        help="random axis: uniform:LO:HI, loguniform:LO:HI or choice:V1,V2",
    )
    parser.add_argument("--num-points", type=int, default=8, help="points drawn for --random")
    parser.add_argument("--space-seed", type=int, default=0, help="seed of the --random draws")
    parser.add_argument("--seeds", default="4", help="a count (0..n-1) or a comma list of seeds")
    parser.add_argument("--metric", required=True, help="metric to rank by, e.g. return/agents")
    parser.add_argument("--mode", choices=("max", "min"), default="max")
    parser.add_argument("--last", type=int, default=1, help="score = mean of the last LAST segments")
    parser.add_argument("--max-parallel", type=int, help="most runs vmapped together on one device")
    parser.add_argument("--memory-budget-gib", type=float, help="device memory a sweep may use (GiB)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (sweep.json, sweep.md, configs/)")
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="multi-host: call jax.distributed.initialize (SARNET_* env vars or auto-detection)",
    )
    parser.set_defaults(func=_cmd_sweep)


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sweep`` on an ``argparse`` subparsers object; the parsed
    namespace's ``func(args)`` runs it."""
    parser = subparsers.add_parser(
        "sweep", help="hyperparameter sweep: points × seeds in one jit", description=__doc__.split("\n\n")[0]
    )
    add_arguments(parser)
    return parser


def build_space(args: argparse.Namespace, config_cls: type[Config] | None = None) -> Space:
    """The space of ``--grid`` or ``--random`` items; with ``config_cls``, listed
    values are rebuilt as that config's fields hold them (a mapping given for
    a nested config field, e.g. ``team_models``, becomes that config)."""
    if bool(args.grid) == bool(args.random):
        raise ValueError("sweep: give either --grid items or --random items (not both, not neither)")
    typed = (lambda name, values: values) if config_cls is None else functools.partial(_typed_values, config_cls)
    if args.grid:
        axes = dict(parse_space_arg(item) for item in args.grid)
        bad = [k for k, v in axes.items() if not isinstance(v, list)]
        if bad:
            raise ValueError(f"sweep: --grid {bad} must be value lists, not distributions (use --random)")
        return Grid({name: typed(name, values) for name, values in axes.items()})
    dists = {}
    for item in args.random:
        name, dist = parse_space_arg(item)
        dists[name] = Choice(tuple(typed(name, dist))) if isinstance(dist, list) else dist
    return Random(dists, args.num_points, args.space_seed)


def _typed_values(config_cls: type[Config], name: str, values: list[Any]) -> list[Any]:
    """``values`` of field ``name`` as ``config_cls.from_dict`` would build them
    (an unknown name is left to the sweep's own check, which names it)."""
    hints = typing.get_type_hints(config_cls)
    if name not in hints:
        return values
    return [from_plain(hints[name], v) for v in values]


def build_config(args: argparse.Namespace) -> Config:
    cls = _config_class(args.algo)
    base = cls.from_json(args.config.read_text()).to_dict() if args.config else cls().to_dict()
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set {item!r} must look like FIELD=VALUE")
        name, value = item.split("=", 1)
        base[name.strip()] = literal(value)
    return cls.from_dict(base)


def run_cli(args: argparse.Namespace) -> SweepResult:
    from sarnet_jax import sharding

    if args.distributed:
        sharding.initialize(auto=True)
    seeds = [int(s) for s in args.seeds.split(",")] if "," in args.seeds else int(args.seeds)
    config = build_config(args)
    result = sweep(
        config,
        build_space(args, type(config)),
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
