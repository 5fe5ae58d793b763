"""Running a sweep: points × seeds as nested ``vmap`` calls of one compiled
program, sized to the device memory (see the package docstring)."""

from __future__ import annotations

import functools
import json
import math
import shutil
import sys
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sarnet_jax.sweep.plan import Plan, format_bytes, make_plan, memory_bytes
from sarnet_jax.sweep.result import SweepResult, _jsonable, nan_reduce, point_rows, rank, run_scores, write_point_csv
from sarnet_jax.sweep.space import Space, space_points
from sarnet_jax.sweep.target import StaticGroup, point_configs, resolve_target, static_groups
from sarnet_jax.training.config import Config, ConfigError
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


def segment_api(trainer: Any, config: Any) -> int | None:
    """``config.num_segments`` when ``trainer`` has the project's segment
    interface (``init(key, hparams) -> state``, optional ``warmup(state)``,
    ``train_segment(state) -> (state, metrics)``, ``train`` their scan), so a
    sweep can run it one segment per call; else None (one call per run)."""
    segments = getattr(config, "num_segments", None)
    if not (callable(getattr(trainer, "init", None)) and callable(getattr(trainer, "train_segment", None))):
        return None
    if isinstance(segments, bool) or not isinstance(segments, int) or segments < 1:
        return None
    return segments


def make_segment_fns(trainer: Any) -> tuple[Callable[[Any, Any], Any], Callable[[Any], Any]]:
    """The segmented counterpart of :func:`make_block_fn`: ``start(key_data
    [G, S_c, *key], hparams leaves [G]) -> state [G, S_c, ...]`` (init, then
    the trainer's warm-up) and ``segment(state) -> (state, metrics [G, S_c,
    ...])``, one training segment of every run; ``train`` is ``start``
    followed by ``num_segments`` of ``segment``."""
    import jax

    warmup = getattr(trainer, "warmup", None)

    def start(key_data, hparams):
        state = trainer.init(jax.random.wrap_key_data(key_data), hparams)
        return state if warmup is None else warmup(state)

    def segment(state):
        state, metrics = trainer.train_segment(state)
        return state, _flat(metrics) if isinstance(metrics, Mapping) else metrics

    def nested(fn, in_axes_seed, in_axes_group):
        return jax.vmap(jax.vmap(fn, in_axes=in_axes_seed), in_axes=in_axes_group)

    return nested(start, (0, None), (0, 0)), nested(segment, 0, 0)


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
    segmented: bool | None = None,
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
      verbose: print the plan, timings and (segmented) each segment's progress.
      segmented: run each call one training segment at a time (a jitted
        ``start`` and a jitted ``segment`` program; :func:`segment_api`)
        instead of the whole run in one program. The numbers are the same
        (up to float rounding: the programs differ); what changes is that the
        host sees every segment: ``verbose`` prints its progress, and with
        ``out_dir`` every run's per-segment metrics so far are written after
        each segment (``progress.json``, ``runs/point_<p>/metrics.csv``), so
        a sweep that is killed keeps what it had trained. Default (None): when
        the trainer has the segment interface.

    Returns:
      :class:`SweepResult`.

    Static fields (those that set shapes or the compiled program: widths,
    batch sizes, ``shared_batch``, ``critic_arch``, ``env_kwargs``, ...) may be
    swept too: the points are split by their static values
    (:func:`~sarnet_jax.sweep.target.static_groups`) and each group is one
    sweep of its own compiled program over its traced values, the groups one
    after another; the result merges them in the order of ``space``'s points
    (its ``static_groups`` records each group's plan and timing). A segmented
    sweep with ``out_dir`` writes its progress under
    ``out_dir/partial/static_<g>/`` until the merged result is written.
    """
    target = resolve_target(config, make_trainer, hparams_from_config)
    points = space_points(space)
    groups = static_groups(config, points, target.traced_fields)
    seed_list = _seed_list(seeds)
    check_int(last, "last", maximum=None, owner="sweep")
    if mode not in ("max", "min"):
        raise ValueError(f"sweep: mode must be 'max' or 'min', got {mode!r}")
    if memory_budget is not None:  # bytes
        check_int(memory_budget, "memory_budget", maximum=None, owner="sweep")
    if max_parallel is not None:
        check_int(max_parallel, "max_parallel", maximum=None, owner="sweep")
    run = functools.partial(
        _sweep_traced,
        target=target,
        seed_list=seed_list,
        metric=metric,
        mode=mode,
        last=last,
        max_parallel=max_parallel,
        memory_budget=memory_budget,
        devices=devices,
        verbose=verbose,
        segmented=segmented,
    )
    if len(groups) == 1 and not groups[0].values:  # every swept field is traced: one program
        return run(config, points, out_dir=out_dir)
    own = type(config).__name__
    results = []
    for g, group in enumerate(groups):
        try:
            group_config = config.replace(**group.values)
        except ConfigError as err:
            raise ConfigError(
                f"sweep: static values {group.values} (points {list(group.points)}) are invalid: {err}"
            ) from err
        if verbose:
            print(
                f"sweep: static group {g + 1}/{len(groups)} of {own} {group.values}: {len(group.points)} point(s)",
                file=sys.stderr,
            )
        traced = [{k: v for k, v in points[i].items() if k not in group.values} for i in group.points]
        partial = None if out_dir is None else Path(out_dir) / "partial" / f"static_{g}"
        results.append(run(group_config, traced, out_dir=partial, write=False))
    result = merge_static_groups(points, groups, results)
    if out_dir is not None:
        result.write(out_dir)
        shutil.rmtree(Path(out_dir) / "partial", ignore_errors=True)
    return result


def merge_static_groups(
    points: list[dict[str, Any]], groups: Sequence[StaticGroup], results: Sequence[SweepResult]
) -> SweepResult:
    """One :class:`SweepResult` over ``points`` from each static group's own
    (their points in the groups' order). Metrics are merged where every group
    has them with the same shape beyond ``[P_g, S]``; the ranking metric must
    be one of them (a static field that changes the number of segments cannot
    be ranked in one table); the others are listed in
    ``timing["unmerged_metrics"]``."""
    first = results[0]
    index = [i for group in groups for i in group.points]  # row k of the groups' rows is point index[k]
    inverse = np.argsort(index)
    shapes = {
        name: {np.shape(r.metrics[name])[1:] if name in r.metrics else None for r in results} for name in first.metrics
    }
    merged, unmerged = {}, []
    for name, seen in shapes.items():
        if len(seen) != 1 or None in seen:
            unmerged.append(name)
            continue
        merged[name] = np.concatenate([r.metrics[name] for r in results])[inverse]
    if first.metric not in merged:
        detail = {str(g.values): np.shape(r.metrics.get(first.metric)) for g, r in zip(groups, results)}
        raise ValueError(
            f"sweep: the ranking metric {first.metric!r} has different shapes in the static groups {detail}; "
            "sweep the static values that change it (e.g. the number of segments) separately"
        )
    configs = [c for r in results for c in r.configs]
    scores = np.concatenate([r.scores for r in results])[inverse]
    rss = [r.timing.get("peak_rss_gib") for r in results if r.timing.get("peak_rss_gib") is not None]
    memory = [r.timing.get("memory_per_device_bytes") for r in results if r.timing.get("memory_per_device_bytes")]
    timing = {
        "compile_s": sum(r.timing["compile_s"] for r in results),
        "run_s": sum(r.timing["run_s"] for r in results),
        "memory_per_device_bytes": max(memory) if memory else None,
        "memory_budget_bytes": first.timing.get("memory_budget_bytes"),
        "devices": first.timing.get("devices"),
        "processes": first.timing.get("processes"),
        "peak_rss_gib": max(rss) if rss else None,
        "unmerged_metrics": sorted(unmerged),
    }
    return SweepResult(
        points=[dict(p) for p in points],
        configs=[configs[j] for j in inverse],
        seeds=first.seeds,
        metrics=merged,
        metric=first.metric,
        mode=first.mode,
        last=first.last,
        scores=scores,
        order=rank(nan_reduce(np.nanmean, scores), first.mode),
        timing=timing,
        plan=None,
        static_groups=[
            {
                "values": g.values,
                "points": list(g.points),
                "plan": r.plan_dict(),
                "compile_s": r.timing["compile_s"],
                "run_s": r.timing["run_s"],
            }
            for g, r in zip(groups, results)
        ],
    )


def _sweep_traced(
    config: Config,
    points: list[dict[str, Any]],
    *,
    target: Any,
    seed_list: list[int],
    metric: str,
    mode: str,
    last: int,
    max_parallel: int | None,
    memory_budget: int | None,
    devices: Sequence[Any] | None,
    out_dir: str | Path | None,
    verbose: bool,
    segmented: bool | None,
    write: bool = True,
) -> SweepResult:
    """:func:`sweep` over points that differ in traced fields only (one
    compiled program); ``write=False`` keeps ``out_dir`` for the progress
    files of a segmented run and writes no result there."""
    import jax

    from sarnet_jax import sharding

    configs = point_configs(config, points, target.traced_fields)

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

    probe_trainer = target.make_trainer(config)
    num_segments = segment_api(probe_trainer, config)
    if segmented and num_segments is None:
        raise ValueError(
            f"sweep: segmented=True needs a trainer with init/train_segment and a config with num_segments; "
            f"{type(probe_trainer).__name__} / {type(config).__name__} has not"
        )
    segmented = num_segments is not None if segmented is None else bool(segmented)
    del probe_trainer

    def check_metric(out_info: Any) -> None:
        """The ranking metric must be among the outputs (checked before paying for the compile)."""
        if not isinstance(out_info, Mapping) or metric not in out_info:
            names = sorted(out_info) if isinstance(out_info, Mapping) else type(out_info).__name__
            raise ValueError(f"sweep: metric {metric!r} is not among the trainer's metrics {names}")

    def compile_plan(plan: Plan):
        """The call's compiled program(s): ``(run,)``, or ``(start, segment)`` when segmented."""
        keys_shape = jax.ShapeDtypeStruct(
            (plan.groups_per_call, plan.seeds_per_group, *key_data.shape[1:]), key_data.dtype, sharding=shard
        )
        hp_shape = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct((plan.groups_per_call, *x.shape[1:]), x.dtype, sharding=shard), hparams
        )
        # A fresh trainer per compile: a trainer may cache trace-time values
        # (e.g. jitted initialisers), which must not leak between traces.
        trainer = target.make_trainer(config)
        with sharding.env_shards_vmapped():  # the runs hold the devices; a PPO run's env shards stay on its own
            if not segmented:
                fn = jax.jit(make_block_fn(trainer), in_shardings=(shard, shard), out_shardings=shard)
                lowered = fn.lower(keys_shape, hp_shape)
                check_metric(lowered.out_info)
                return (lowered.compile(),)
            start_fn, segment_fn = make_segment_fns(trainer)
            start = jax.jit(start_fn, in_shardings=(shard, shard), out_shardings=shard)
            state_shape = jax.eval_shape(start, keys_shape, hp_shape)
            state_shape = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=shard), state_shape)
            # the state is donated: one segment's input buffers hold the next one's output
            segment = jax.jit(segment_fn, in_shardings=(shard,), out_shardings=shard, donate_argnums=0)
            lowered_segment = segment.lower(state_shape)
            check_metric(lowered_segment.out_info[1])
            return start.lower(keys_shape, hp_shape).compile(), lowered_segment.compile()

    # ---- plan: fit the memory budget (or the user's cap), one compile per try
    compile_s = 0.0
    plan = make_plan(len(points), len(seed_list), num_devices, max_parallel)
    while True:
        start = time.perf_counter()
        compiled = compile_plan(plan)
        compile_s += time.perf_counter() - start
        sizes = [memory_bytes(c) for c in compiled]
        needed = None if None in sizes else max(sizes)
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
    progress = _Progress(out_dir, plan, seed_list, metric, say) if segmented else None
    start = time.perf_counter()
    for call in range(plan.num_calls):
        groups = [min(call * plan.groups_per_call + g, plan.num_groups - 1) for g in range(plan.groups_per_call)]
        point_idx = np.array([plan.group(g)[0] for g in groups])
        seed_idx = np.array([[plan.group(g)[1] + j for j in range(plan.seeds_per_group)] for g in groups])
        block_keys = sharding.put_global(key_data[seed_idx], shard)
        block_hp = sharding.put_global(jax.tree.map(lambda x: x[point_idx], hparams), shard)
        if not segmented:
            outputs.append(sharding.gather(compiled[0](block_keys, block_hp)))
            continue
        state = compiled[0](block_keys, block_hp)
        per_segment = []
        for t in range(num_segments):
            state, seg_metrics = compiled[1](state)
            per_segment.append(sharding.gather(seg_metrics))
            progress.update(call, groups, per_segment, time.perf_counter() - start)
        del state  # the last segment's state is not part of the result
        outputs.append({name: np.stack([m[name] for m in per_segment], axis=2) for name in per_segment[0]})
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
        if write:
            result.write(out_dir)
        if progress is not None:
            progress.finish()
    return result


class _Progress:
    """A segmented sweep's running record: a progress line per segment
    (``verbose``) and, with an output directory, after every segment
    ``progress.json`` (calls and segments done, elapsed seconds, the ranking
    metric's curve so far of every run started) and each started point's
    ``runs/point_<p>/metrics.csv`` (its seeds so far; a seed not yet run is
    empty), so a killed sweep keeps what it trained. :meth:`finish` removes
    ``progress.json`` once the full result is written."""

    def __init__(self, out_dir: str | Path | None, plan: Plan, seeds: list[int], metric: str, say: bool):
        from sarnet_jax.sharding import is_main_process

        self.out = None if out_dir is None or not is_main_process() else Path(out_dir)
        self.plan, self.seeds, self.metric, self.say = plan, seeds, metric, say
        #: (point, seed index) -> {metric name: [segments so far, ...]}
        self.runs: dict[tuple[int, int], dict[str, np.ndarray]] = {}

    def update(self, call: int, groups: list[int], per_segment: list[dict[str, Any]], elapsed: float) -> None:
        plan, done = self.plan, len(per_segment)
        if self.say:
            print(
                f"sweep: call {call + 1}/{plan.num_calls}, segment {done}, {elapsed:.0f} s", file=sys.stderr, flush=True
            )
        if self.out is None:
            return
        stacked = {name: np.stack([m[name] for m in per_segment], axis=2) for name in per_segment[0]}
        touched = set()
        for g_pos, group in enumerate(groups[: plan.num_groups - call * plan.groups_per_call]):
            point, first = plan.group(group)
            for j in range(plan.seeds_per_group):
                self.runs[(point, first + j)] = {name: v[g_pos, j] for name, v in stacked.items()}
            touched.add(point)
        for point in sorted(touched):
            write_point_csv(self.out, point, point_rows(self._point_metrics(point)))
        summary = {
            "calls": plan.num_calls,
            "call": call + 1,
            "segments_done_in_call": done,
            "elapsed_s": elapsed,
            "metric": self.metric,
            "runs": [
                {"point": p, "seed": self.seeds[s], "curve": _jsonable(np.ravel(r[self.metric]))}
                for (p, s), r in sorted(self.runs.items())
            ],
        }
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.out / "progress.json.tmp"
        tmp.write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
        tmp.replace(self.out / "progress.json")

    def _point_metrics(self, point: int) -> dict[str, np.ndarray]:
        """``{name: [S, T, ...]}`` of ``point``: its runs so far (``T``: the
        furthest of them), NaN for a seed not yet run or a segment it has not
        reached."""
        runs = {s: r for (p, s), r in self.runs.items() if p == point}
        first = next(iter(runs.values()))
        segments = max(np.shape(r[self.metric])[0] for r in runs.values())
        out = {}
        for name, v in first.items():
            full = np.full((len(self.seeds), segments, *np.shape(v)[1:]), np.nan)
            for s, r in runs.items():
                full[s, : np.shape(r[name])[0]] = r[name]
            out[name] = full
        return out

    def finish(self) -> None:
        if self.out is not None:
            (self.out / "progress.json").unlink(missing_ok=True)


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
