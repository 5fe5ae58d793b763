"""Host entry point: ``run(config, out_dir)`` trains with logs and checkpoints.

``out_dir`` receives ``config.json``, ``metrics.csv`` (one row per segment),
``eval.csv`` (deterministic evaluation every ``eval_every`` segments) and
``checkpoints/<segment>/``. Calling ``run`` again on the same directory resumes
from the latest readable checkpoint (and refuses a different config).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax

from sarnet_jax.algos.td3.config import TD3Config
from sarnet_jax.algos.td3.train import RunnerState, make_trainer
from sarnet_jax.training.checkpoint import Checkpointer
from sarnet_jax.training.loop import CSVLogger, RunResult, flatten_metrics, prepare_run_dir, resume
from sarnet_jax.training.loop import run as run_segments

#: metrics shown on the progress bar
LIVE_METRICS = ("env_steps", "loss/critic", "loss/actor", "q/mean")


def run(
    config: TD3Config,
    out_dir: str | Path,
    *,
    seed: int = 0,
    checkpoint_every: int = 10,
    eval_every: int = 10,
    max_to_keep: int = 3,
    progress: bool = True,
) -> RunResult:
    """Train ``config`` into ``out_dir`` (resuming if it holds checkpoints).

    Returns the host loop's :class:`~sarnet_jax.training.loop.RunResult`."""
    if not isinstance(config, TD3Config):
        raise TypeError(f"run: config must be a TD3Config, got {type(config).__name__}")
    out = prepare_run_dir(out_dir, config)

    trainer = make_trainer(config)
    init = jax.jit(trainer.init)
    segment = jax.jit(trainer.train_segment, donate_argnums=0)
    evaluate = jax.jit(trainer.evaluate)
    checkpointer = Checkpointer(out / "checkpoints", max_to_keep=max_to_keep)
    fresh = init(jax.random.key(seed))
    start, runner = resume(checkpointer, fresh)
    if start == 0:
        runner = jax.jit(trainer.warmup, donate_argnums=0)(fresh)
    del fresh

    eval_log = CSVLogger(out / "eval.csv", resume_segment=start if start else None)

    def on_segment(done: int, row: dict[str, float], state: RunnerState) -> None:
        if done % eval_every == 0 or done == config.num_segments:
            key = jax.random.fold_in(jax.random.key(seed + 1), done)
            metrics = flatten_metrics(evaluate(state.train.actor, key))
            eval_log.log({"segment": done, "env_steps": row["env_steps"], **metrics})

    try:
        return run_segments(
            segment,
            runner,
            config.num_segments,
            start_segment=start,
            checkpointer=checkpointer,
            checkpoint_every=checkpoint_every,
            config=config,
            csv_path=out / "metrics.csv",
            progress=progress,
            postfix_keys=LIVE_METRICS,
            finite_keys=("loss/", "q/"),
            on_segment=on_segment,
        )
    finally:
        eval_log.close()
        checkpointer.close()


def load_config(out_dir: str | Path) -> TD3Config:
    """The config saved in a run directory."""
    return TD3Config.from_json((Path(out_dir) / "config.json").read_text())


__all__: list[Any] = ["load_config", "run"]
