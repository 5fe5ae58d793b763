"""Training, resuming and restoring run directories: the host layer behind
the CLI and the table scripts.

The trainers are found through the algorithm registry
(:mod:`sarnet_jax.algos.registry`: :func:`algo`, :func:`algo_of` and the
:class:`~sarnet_jax.algos.registry.AlgoSpec`, also named :data:`Algo` here):
its config class, trainer factory, acting policy, where the trained actor
parameters sit in its runner state, and its default evaluation protocol.

A *run directory* holds one training run (one or several vmapped seeds); its
files and their checked readers are :mod:`sarnet_jax.rundir`.

:func:`train` trains (or resumes) a run directory; :func:`load` restores its
latest checkpoint and returns the policy and parameters for evaluation and
rendering.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
from jax.sharding import NamedSharding, PartitionSpec

from sarnet_jax.algos.registry import AlgoSpec, algo, algo_of
from sarnet_jax.evaluate import Policy
from sarnet_jax.rundir import (
    RunDirError,
    check_run_dir_usable,
    checkpoint_steps,
    git_commit,
    read_config,
    read_run_dir,
    read_run_json,
    write_json,
)
from sarnet_jax.sharding import env_shard_mesh, run_mesh, run_sharding
from sarnet_jax.training import Checkpointer, RunResult
from sarnet_jax.training import run as host_loop
from sarnet_jax.training.checkpoint import CheckpointError, no_checkpoint_message
from sarnet_jax.training.checkpoint import log as checkpoint_log
from sarnet_jax.training.config import Config, ConfigError, check_int
from sarnet_jax.training.loop import prepare_run_dir, resume
from sarnet_jax.training.resolve import resolve

Tree = Any


# ---------------------------------------------------------------- registry
#: the algorithm specs (:mod:`sarnet_jax.algos.registry`), under the names the host layer has always used
Algo = AlgoSpec


# ------------------------------------------------------------- compilation
@dataclasses.dataclass(frozen=True)
class Compiled:
    """Jitted entry points of one config; ``seeds`` > 1 vmaps every one over a
    leading seed axis, split over ``sharding`` (see :func:`seed_devices`) when
    it is not None."""

    trainer: Any
    init: Callable[[jax.Array], Any]
    warmup: Callable[[Any], Any] | None
    train_segment: Callable[[Any], tuple[Any, dict[str, Any]]]
    sharding: NamedSharding | None = None

    def place(self, state: Any) -> Any:
        """``state`` laid out as the compiled programs return it (a restored
        checkpoint comes back on one device), so resuming does not compile a
        second program for another input layout."""
        return state if self.sharding is None else jax.device_put(state, self.sharding)


def seed_devices(num_seeds: int) -> int:
    """How many of this process's devices the seed axis of ``num_seeds``
    vmapped seeds is split over: the largest count that divides it evenly
    (1: not split). Independent seeds need no communication, so on a CPU
    whose cores JAX sees as devices (:func:`sarnet_jax.sharding.use_cpu_cores`,
    which the ``sarnet-jax`` command calls) each core trains its own seeds:
    vmapping alone runs the batched program on one core."""
    if num_seeds <= 1:
        return 1
    return math.gcd(num_seeds, jax.local_device_count())


@functools.lru_cache(maxsize=8)
def _compiled(algo_name: str, config_json: str, vmapped: bool, devices: int = 1) -> Compiled:
    a = algo(algo_name)
    config = a.config_cls.from_json(config_json)
    trainer = a.make_trainer(config)
    wrap = jax.vmap if vmapped else (lambda f: f)
    warmup = trainer.warmup if trainer.has_warmup else None
    # the segment's input state is donated (on every backend, the CPU's included): its buffers
    # hold the output, so a run keeps one state in memory, not two (a TD3 replay buffer is GBs)
    donate = (0,)
    shard_mesh = env_shard_mesh(_env_shards(config))
    if shard_mesh is not None:  # one data-parallel run over these devices: its state replicated on each
        spec = NamedSharding(shard_mesh, PartitionSpec())
    elif vmapped and devices > 1:
        spec = run_sharding(run_mesh(jax.local_devices()[:devices]))
    else:
        spec = None
    out = {} if spec is None else {"out_shardings": spec}  # every output leaf has the seed axis first
    return Compiled(
        trainer=trainer,
        init=jax.jit(wrap(trainer.init), **out),
        warmup=jax.jit(wrap(warmup), **out) if warmup is not None else None,
        train_segment=jax.jit(wrap(trainer.train_segment), donate_argnums=donate, **out),
        sharding=spec,
    )


def _env_shards(config: Any) -> int:
    """A data-parallel on-policy config's environment shards (1 otherwise)."""
    return int(getattr(config, "env_shards", 1))


def compiled(config: Config, num_seeds: int = 1, devices: int | None = None) -> Compiled:
    """Cached :class:`Compiled` for ``config`` (vmapped when ``num_seeds > 1``,
    the seeds split over ``devices`` of this process's devices, default
    :func:`seed_devices`; it must divide ``num_seeds``)."""
    if _env_shards(config) > 1:  # the devices hold the environment shards, not seeds
        if devices not in (None, 1):
            raise ValueError(
                f"compiled: a config with env_shards={_env_shards(config)} splits its environments, "
                f"not its seeds, over the devices; devices={devices} is not 1"
            )
        devices = 1
    devices = seed_devices(num_seeds) if devices is None else devices
    if devices < 1 or num_seeds % devices or devices > jax.local_device_count():
        raise ValueError(
            f"compiled: {num_seeds} seeds cannot be split evenly over {devices} of {jax.local_device_count()} devices"
        )
    return _compiled(algo_of(config).name, config.to_json(), num_seeds > 1, devices)


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """One key per seed (``[S]``), or a single key for one seed."""
    keys = [jax.random.key(int(s)) for s in seeds]
    return keys[0] if len(keys) == 1 else jnp.stack(keys)


# ----------------------------------------------------------------- training
@dataclasses.dataclass
class TrainOutcome:
    """What :func:`train` returns."""

    run_dir: Path
    config: Config
    seeds: tuple[int, ...]
    result: RunResult
    wall_time: float

    @property
    def runner_state(self) -> Any:
        return self.result.runner_state


def train(
    config: Config,
    run_dir: str | os.PathLike,
    *,
    seeds: Sequence[int] = (0,),
    num_segments: int | None = None,
    checkpoint_every: int = 10,
    max_to_keep: int | None = 2,
    progress: bool = True,
    extra_meta: dict[str, Any] | None = None,
    on_segment: Callable[[int, dict[str, float], Any], None] | None = None,
) -> TrainOutcome:
    """Train ``config`` in ``run_dir`` (resuming its latest checkpoint).

    Several ``seeds`` are trained at once, vmapped (one compiled program; the
    runner state and checkpoints carry a leading seed axis), the seed axis
    split over :func:`seed_devices` devices. A run directory
    that already holds a different config or other seeds is a
    :class:`ConfigError`. ``num_segments`` (default the config's) is the total
    to reach, counting resumed ones. ``on_segment(done, metrics, runner_state)``
    is the host loop's hook (e.g. TD3's periodic evaluation).

    A ``config`` that differs from the stored one in the algorithm's
    :attr:`~AlgoSpec.length_field` only (``num_epochs``, ``total_env_steps``)
    changes the run's length: a finished 8M-step run given the 12M-step config
    trains on from its last checkpoint to 12M steps, exactly as the 12M-step
    run would have (no schedule reads the length). ``config.json`` then holds
    the new config and ``run.json``'s ``length_changes`` records each change
    (field, old and new value, the segment it took effect at); a length below
    the checkpoints already held is a :class:`ConfigError`.

    Everything is checked before anything is written or compiled: the seeds
    (ints in ``[0, 2**31)``), ``num_segments`` / ``checkpoint_every`` (>= 1),
    a ``run_dir`` that cannot be a directory (:class:`RunDirError`), a damaged
    ``config.json`` / ``run.json`` (:class:`RunDirError`), another config or
    other seeds in ``run_dir``, and a ``num_segments`` below the checkpoints
    the directory already holds (:class:`ConfigError`)."""
    a = algo_of(config)
    seeds = tuple(check_int(s, f"seeds[{i}]", minimum=0, owner="train") for i, s in enumerate(seeds))
    if not seeds:
        raise ConfigError("train: seeds must not be empty")
    if num_segments is not None:
        num_segments = check_int(num_segments, "num_segments", owner="train")
    checkpoint_every = check_int(checkpoint_every, "checkpoint_every", owner="train")
    out = check_run_dir_usable(run_dir)
    meta_path, config_path = out / "run.json", out / "config.json"
    length_change = None
    if config_path.exists():
        stored = read_config(config_path, type(config))
        if stored != config:
            length_change = _length_change(a, stored, config)
            if length_change is None:
                fields = ", ".join(differing_fields(stored, config))
                raise ConfigError(
                    f"train: {config_path} holds a different config (fields {fields}); "
                    "resume with that config or use a new run directory"
                )
    meta = read_run_json(meta_path) if meta_path.exists() else {}
    if meta.get("seeds", list(seeds)) != list(seeds):
        raise ConfigError(f"train: {meta_path} was trained with seeds {meta['seeds']}, not {list(seeds)}")
    done = checkpoint_steps(out)
    if num_segments is not None and done and num_segments < done[-1]:
        raise ConfigError(
            f"train: num_segments={num_segments} is below the {done[-1]} segments {out} already holds "
            f"(checkpoint {done[-1]}); ask for at least {done[-1]} or use a new run directory"
        )
    if num_segments is None and length_change is not None and done and config.num_segments < done[-1]:
        field, old, new = length_change
        raise ConfigError(
            f"train: {field}={new} makes {config.num_segments} segments, below the {done[-1]} segments {out} "
            f"already holds at {field}={old}; ask for at least {done[-1]} segments or use a new run directory"
        )
    if length_change is not None:
        # the run goes on (or stops earlier) under the new length: every other
        # field is the stored one, and no schedule reads the length, so the
        # segments after the checkpoint are those the longer run would train
        field, old, new = length_change
        config_path.write_text(config.to_json())
        extensions = list(meta.get("length_changes", []))
        extensions.append({"field": field, "from": old, "to": new, "at_segment": done[-1] if done else 0})
        meta["length_changes"] = extensions
    out = prepare_run_dir(out, config)
    meta.update(
        {
            "algo": a.name,
            "seeds": list(seeds),
            "command": " ".join(sys.argv),
            "git_commit": git_commit(),
            **(extra_meta or {}),
        }
    )
    write_json(meta_path, meta)

    comp = compiled(config, len(seeds))
    total = comp.trainer.num_segments if num_segments is None else num_segments
    start_time = time.time()
    checkpointer = Checkpointer(out / "checkpoints", max_to_keep=max_to_keep)
    try:
        start, state = resume(checkpointer, comp.init(seed_keys(seeds)))
        state = comp.place(state)
        if start == 0 and comp.warmup is not None:
            state = comp.warmup(state)  # TD3: fill the buffer to learning_starts
        result = host_loop(
            comp.train_segment,
            state,
            total,
            start_segment=start,
            checkpointer=checkpointer,
            checkpoint_every=checkpoint_every,
            config=config,
            csv_path=out / "metrics.csv",
            progress=progress,
            postfix_keys=_postfix(a.postfix_keys(config), len(seeds)),
            finite_keys=a.finite_keys,
            on_segment=on_segment,
        )
    finally:
        checkpointer.close()
    wall = time.time() - start_time
    env_steps = jax.device_get(result.runner_state.env_steps)
    meta.update(
        {
            "wall_time_s": meta.get("wall_time_s", 0.0) + wall,
            "segments_done": result.segments_done,
            "env_steps_per_seed": int(jnp.max(jnp.asarray(env_steps))),
        }
    )
    write_json(meta_path, meta)
    return TrainOutcome(out, config, seeds, result, wall)


def differing_fields(a: Any, b: Any) -> list[str]:
    """The names of the top-level fields where configs ``a`` and ``b`` differ."""
    return [f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)]


def _length_change(spec: AlgoSpec, stored: Any, config: Any) -> tuple[str, Any, Any] | None:
    """``(field, stored value, new value)`` when ``config`` differs from
    ``stored`` in the algorithm's :attr:`~AlgoSpec.length_field` only, else
    ``None``."""
    field = spec.length_field
    if field is None or differing_fields(stored, config) != [field]:
        return None
    return field, getattr(stored, field), getattr(config, field)


def continued_config(stored: Config, config: Config) -> Config | None:
    """The config that trains the run stored with ``stored`` on to
    ``config``'s length: ``stored`` with ``config``'s
    :attr:`~AlgoSpec.length_field`, keeping the stored
    :attr:`~AlgoSpec.segment_field` (a longer budget may pick a coarser
    segment; the run's checkpoints count the stored one). ``None`` when the
    two differ in any other field (they are not the same run) or not at all;
    a :class:`ConfigError` when the stored segment size cannot reach
    ``config``'s length (the message names both)."""
    spec = algo_of(config)
    diff = set(differing_fields(stored, config))
    if spec.length_field is None or spec.length_field not in diff:
        return None
    if not diff <= {spec.length_field, spec.segment_field}:
        return None
    length, segment = spec.length_field, spec.segment_field
    candidate = stored.replace(**{length: getattr(config, length)})  # ConfigError if the segment does not divide it
    units = lambda c: c.num_segments * (getattr(c, segment) if segment else 1)
    if units(candidate) != units(config):
        new_segment = getattr(config, segment)
        raise ConfigError(
            f"at the stored {segment}={getattr(stored, segment)}, {length}={getattr(config, length)} trains "
            f"{units(candidate)} {segment} units, not the {units(config)} it trains at {segment}={new_segment}"
        )
    return candidate


def run(
    config: Config,
    run_dir: str | os.PathLike,
    *,
    seed: int = 0,
    num_segments: int | None = None,
    checkpoint_every: int = 1,
    eval_every: int | None = None,
    max_to_keep: int | None = 3,
    progress: bool = True,
    on_segment: Callable[[int, dict[str, float], Any], None] | None = None,
) -> RunResult:
    """One seed of any registered trainer through :func:`train`; returns the
    host loop's :class:`~sarnet_jax.training.loop.RunResult`.

    ``eval_every``: also run the trainer's own evaluation (``trainer.evaluate``
    of the acting parameters, key ``fold_in(key(seed + 1), done)``) every that
    many segments and at the end, one row per evaluation in ``eval.csv``.
    ``checkpoint_every`` defaults to every segment, so a resumed run can
    restart from any segment."""
    from sarnet_jax.training.loop import CSVLogger, flatten_metrics

    spec = algo_of(config)
    hooks = [] if on_segment is None else [on_segment]
    eval_log: list[CSVLogger] = []  # opened at the first hook call, when the resume point is known
    if eval_every is not None:
        eval_every = check_int(eval_every, "eval_every", owner="run")
        evaluate = jax.jit(compiled(config).trainer.evaluate)
        total = config.num_segments if num_segments is None else num_segments

        def log_eval(done: int, row: dict[str, float], state: Any) -> None:
            if not eval_log:
                eval_log.append(CSVLogger(Path(run_dir) / "eval.csv", resume_segment=done - 1 if done > 1 else None))
            if done % eval_every == 0 or done == total:
                key = jax.random.fold_in(jax.random.key(seed + 1), done)
                metrics = flatten_metrics(evaluate(spec.eval_params(state), key))
                eval_log[0].log({"segment": done, "env_steps": row["env_steps"], **metrics})

        hooks.append(log_eval)

    def hook(done: int, row: dict[str, float], state: Any) -> None:
        for h in hooks:
            h(done, row, state)

    try:
        return train(
            config,
            run_dir,
            seeds=(seed,),
            num_segments=num_segments,
            checkpoint_every=checkpoint_every,
            max_to_keep=max_to_keep,
            progress=progress,
            on_segment=hook if hooks else None,
        ).result
    finally:
        for log in eval_log:
            log.close()


def _postfix(keys: Sequence[str], num_seeds: int) -> tuple[str, ...]:
    return tuple(keys) if num_seeds == 1 else tuple(f"{k}[0]" for k in keys)


# ------------------------------------------------------------------ loading
@dataclasses.dataclass(frozen=True)
class LoadedRun:
    """A restored run: config, policy, parameters (leading ``[S]`` axis when
    several seeds were trained), and the run's metadata."""

    run_dir: Path
    algo: Algo
    config: Config
    policy: Policy
    params: dict[str, Tree]
    seeds: tuple[int, ...]
    step: int
    meta: dict[str, Any]

    @property
    def env(self) -> tuple[Any, Any]:
        resolved = resolve(self.config)
        return resolved.env, resolved.env_params

    def seed_params(self, index: int) -> dict[str, Tree]:
        """Parameters of one seed (the only set when one seed was trained)."""
        if len(self.seeds) == 1:
            return self.params
        return jax.tree.map(lambda x: x[index], self.params)


def load(run_dir: str | os.PathLike) -> LoadedRun:
    """Restore the latest readable checkpoint of ``run_dir``.

    A missing or empty directory, a missing or damaged ``run.json`` /
    ``config.json`` and a directory without checkpoints are a
    :class:`RunDirError`, raised before anything is traced; a directory whose
    checkpoints are all unreadable is a
    :class:`~sarnet_jax.training.CheckpointError`."""
    out = Path(run_dir)
    meta, config = read_run_dir(out)
    a = algo(meta["algo"])
    seeds = tuple(meta["seeds"])
    if not checkpoint_steps(out):
        raise RunDirError(f"{no_checkpoint_message(out / 'checkpoints')}; train (or resume) the run first")
    comp = compiled(config, len(seeds))
    template = jax.eval_shape(comp.init, seed_keys(seeds))
    with Checkpointer(out / "checkpoints") as ckpt:
        try:
            restored = ckpt.restore_latest(template)
        except CheckpointError as err:
            # e.g. a runner written by an earlier layout of the acting side:
            # its trained parameters (``.train``) may still restore on their own
            restored = _restore_train_only(ckpt, template, err)
    if restored is None:
        raise RunDirError(f"{no_checkpoint_message(out / 'checkpoints')}; train (or resume) the run first")
    step, state, _ = restored
    params = a.actor_params(config, state)
    return LoadedRun(out, a, config, a.policy(config), params, seeds, int(step), meta)


def _restore_train_only(ckpt: Checkpointer, template: Any, err: CheckpointError) -> tuple[int, Any, None]:
    """``(step, template with its .train restored, None)`` from the newest
    checkpoint whose ``.train`` part matches; re-raises ``err`` (the full
    restore's error) if none does. Enough to evaluate, not to resume."""
    for step in reversed(ckpt.all_steps()):
        try:
            train = ckpt.restore_part(step, template.train, ".train")
        except CheckpointError:
            continue
        checkpoint_log.warning(
            f"{ckpt.directory}: no checkpoint restores whole into this version's runner state, e.g. one "
            f"written by an earlier layout ({str(err)[:200]}); restored the trained parameters of checkpoint "
            f"{step} only (evaluation works, resuming does not)"
        )
        return step, template.replace(train=train), None
    raise err


__all__ = [
    "run",
    "Algo",
    "Compiled",
    "LoadedRun",
    "TrainOutcome",
    "algo",
    "algo_of",
    "compiled",
    "continued_config",
    "differing_fields",
    "load",
    "seed_keys",
    "train",
]
