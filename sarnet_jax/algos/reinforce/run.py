"""Host entry point: ``run(config, out_dir)`` trains with logs and checkpoints.

``out_dir`` receives ``config.json``, ``metrics.csv`` (one row per segment,
the evaluation episodes' ``eval/*`` columns included) and
``checkpoints/<segments done>/``. Calling ``run`` again on the same directory
resumes from the latest readable checkpoint (and refuses a different config).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Callable

import jax

from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.algos.reinforce.train import Trainer, make_trainer
from sarnet_jax.training.checkpoint import Checkpointer
from sarnet_jax.training.loop import RunResult, prepare_run_dir, resume
from sarnet_jax.training.loop import run as run_segments

#: metrics shown on the progress bar
LIVE_METRICS = ("train/success", "eval/success", "loss/total")


@functools.lru_cache(maxsize=8)
def compiled(config_json: str) -> tuple[Trainer, Callable, Callable]:
    """``(trainer, jitted init, jitted train_segment)`` for a config, cached by
    its JSON so that repeated :func:`run` calls in one process (resumes,
    tests) compile once."""
    trainer = make_trainer(ReinforceConfig.from_json(config_json))
    # CPU buffers cannot be donated (jax warns and copies), so donate elsewhere only
    donate = (0,) if jax.default_backend() != "cpu" else ()
    return trainer, jax.jit(trainer.init), jax.jit(trainer.train_segment, donate_argnums=donate)


def run(
    config: ReinforceConfig,
    out_dir: str | os.PathLike,
    *,
    seed: int = 0,
    num_segments: int | None = None,
    checkpoint_every: int = 1,
    max_to_keep: int | None = 3,
    progress: bool = True,
    on_segment: Callable[[int, dict[str, float], Any], None] | None = None,
) -> RunResult:
    """Train ``config`` into ``out_dir``, resuming from its latest readable
    checkpoint; returns the host loop's :class:`~sarnet_jax.training.loop.RunResult`.

    ``num_segments`` (default: the config's) is the total to reach, counting
    the resumed ones. The NaN guard checks the ``loss/*`` metrics."""
    if not isinstance(config, ReinforceConfig):
        raise TypeError(f"run: config must be a ReinforceConfig, got {type(config).__name__}")
    out = prepare_run_dir(out_dir, config)
    _, init, train_segment = compiled(config.to_json())
    checkpointer = Checkpointer(out / "checkpoints", max_to_keep=max_to_keep)
    try:
        start, state = resume(checkpointer, init(jax.random.key(seed)))
        return run_segments(
            train_segment,
            state,
            config.num_segments if num_segments is None else num_segments,
            start_segment=start,
            checkpointer=checkpointer,
            checkpoint_every=checkpoint_every,
            config=config,
            csv_path=out / "metrics.csv",
            progress=progress,
            postfix_keys=LIVE_METRICS,
            finite_keys=("loss/",),
            on_segment=on_segment,
        )
    finally:
        checkpointer.close()


def load_config(out_dir: str | os.PathLike) -> ReinforceConfig:
    """The config saved in a run directory."""
    return ReinforceConfig.from_json((Path(out_dir) / "config.json").read_text())


__all__ = ["compiled", "load_config", "run"]
