"""Host entry point: ``run(config, out_dir)`` trains with logs and checkpoints.

``out_dir`` receives ``config.json``, ``metrics.csv`` (one row per segment,
the evaluation episodes' ``eval/*`` columns included) and
``checkpoints/<segments done>/``. Calling ``run`` again on the same directory
resumes from the latest readable checkpoint (and refuses a different config).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.training.loop import RunResult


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
    checkpoint; one seed through :func:`sarnet_jax.runs.train` (which also
    writes ``run.json``). Returns the host loop's
    :class:`~sarnet_jax.training.loop.RunResult`.

    ``num_segments`` (default: the config's) is the total to reach, counting
    the resumed ones. The NaN guard checks the ``loss/*`` metrics."""
    from sarnet_jax import runs  # runs adapts this package: import at call time

    if not isinstance(config, ReinforceConfig):
        raise TypeError(f"run: config must be a ReinforceConfig, got {type(config).__name__}")
    return runs.train(
        config,
        out_dir,
        seeds=(seed,),
        num_segments=num_segments,
        checkpoint_every=checkpoint_every,
        max_to_keep=max_to_keep,
        progress=progress,
        on_segment=on_segment,
    ).result


def load_config(out_dir: str | os.PathLike) -> ReinforceConfig:
    """The config saved in a run directory."""
    return ReinforceConfig.from_json((Path(out_dir) / "config.json").read_text())


__all__ = ["load_config", "run"]
