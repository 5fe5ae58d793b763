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
from sarnet_jax.algos.td3.train import RunnerState
from sarnet_jax.training.loop import CSVLogger, RunResult, flatten_metrics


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

    One seed through :func:`sarnet_jax.runs.train` (which also writes
    ``run.json``), plus the deterministic evaluation every ``eval_every``
    segments into ``eval.csv``. Returns the host loop's
    :class:`~sarnet_jax.training.loop.RunResult`."""
    from sarnet_jax import runs  # runs adapts this package: import at call time

    if not isinstance(config, TD3Config):
        raise TypeError(f"run: config must be a TD3Config, got {type(config).__name__}")
    evaluate = jax.jit(runs.compiled(config).trainer.evaluate)
    out = Path(out_dir)
    eval_log: list[CSVLogger] = []  # opened at the first hook call, when the resume point is known

    def on_segment(done: int, row: dict[str, float], state: RunnerState) -> None:
        if not eval_log:
            eval_log.append(CSVLogger(out / "eval.csv", resume_segment=done - 1 if done > 1 else None))
        if done % eval_every == 0 or done == config.num_segments:
            key = jax.random.fold_in(jax.random.key(seed + 1), done)
            metrics = flatten_metrics(evaluate(state.train.actor, key))
            eval_log[0].log({"segment": done, "env_steps": row["env_steps"], **metrics})

    try:
        outcome = runs.train(
            config,
            out,
            seeds=(seed,),
            checkpoint_every=checkpoint_every,
            max_to_keep=max_to_keep,
            progress=progress,
            on_segment=on_segment,
        )
    finally:
        for log in eval_log:
            log.close()
    return outcome.result


def load_config(out_dir: str | Path) -> TD3Config:
    """The config saved in a run directory."""
    return TD3Config.from_json((Path(out_dir) / "config.json").read_text())


__all__: list[Any] = ["load_config", "run"]
