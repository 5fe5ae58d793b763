"""Running a sweep: points × seeds as nested ``vmap`` calls of one compiled
program, sized to the device memory (see the package docstring)."""

from __future__ import annotations

import json
import math
import sys
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sarnet_jax.sweep.plan import Plan, format_bytes, make_plan, memory_bytes
from sarnet_jax.sweep.result import SweepResult, nan_reduce, rank, run_scores
from sarnet_jax.sweep.space import Space, space_points
from sarnet_jax.sweep.target import point_configs, resolve_target
from sarnet_jax.training.config import Config
from sarnet_jax.training.loop import peak_rss_gib
from sarnet_jax.validation import check_int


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
    check_int(last, "last", maximum=None, owner="sweep")
    if mode not in ("max", "min"):
        raise ValueError(f"sweep: mode must be 'max' or 'min', got {mode!r}")
    if memory_budget is not None:  # bytes
        check_int(memory_budget, "memory_budget", maximum=None, owner="sweep")
    if max_parallel is not None:
        check_int(max_parallel, "max_parallel", maximum=None, owner="sweep")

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
        keys_shape = jax.ShapeDtypeStruct(
            (plan.groups_per_call, plan.seeds_per_group, *key_data.shape[1:]), key_data.dtype, sharding=shard
        )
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
        needed = memory_bytes(compiled)
        if max_parallel is not None or needed is None or needed <= budget or plan.runs_per_device == 1:
            break
        # Every run of a call holds its own state: scale the capacity down.
        per_run = needed / plan.runs_per_device
        capacity = max(1, min(plan.runs_per_device - 1, int(budget // per_run)))
        if say:
            print(
                f"sweep: {plan.runs_per_device} runs/device need {format_bytes(needed)} > budget "
                f"{format_bytes(budget)}; retrying with {capacity}",
                file=sys.stderr,
            )
        plan = make_plan(len(points), len(seed_list), num_devices, capacity)
    # Multi-host: every process must run this very plan (else the first call hangs).
    fingerprint = json.dumps([points, seed_list, metric, type(config).__qualname__], sort_keys=True, default=str)
    sharding.check_same_on_all_processes(
        "sweep: the plan (points, seeds, seeds per group, groups per call, calls, space)",
        (
            plan.num_points,
            plan.num_seeds,
            plan.seeds_per_group,
            plan.groups_per_call,
            plan.num_calls,
            zlib.crc32(fingerprint.encode()) & 0x7FFFFFFF,
        ),
    )
    if needed is not None and needed > budget and max_parallel is None and sharding.is_main_process():
        print(
            f"sweep: warning: one run per device needs {format_bytes(needed)}, over the budget "
            f"{format_bytes(budget)}; running anyway",
            file=sys.stderr,
        )
    if say:
        print(
            f"sweep: {plan}, {plan.num_calls} call(s), {'?' if needed is None else format_bytes(needed)}/device",
            file=sys.stderr,
        )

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
        order=rank(nan_reduce(np.nanmean, scores), mode),
        timing={
            "compile_s": compile_s,
            "run_s": run_s,
            "memory_per_device_bytes": needed,
            "memory_budget_bytes": None if max_parallel is not None else int(budget),
            "devices": [str(d) for d in mesh.devices.flat],
            "processes": jax.process_count(),
            # what the process really held (on a CPU the device arrays live in it), next to the plan's
            # estimate: TJ10 sweeps have held 13.4 GB against 2 × 3.89 GiB planned
            "peak_rss_gib": rss if math.isfinite(rss := peak_rss_gib()) else None,
        },
        plan=plan,
    )
    if out_dir is not None:
        result.write(out_dir)
    return result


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
