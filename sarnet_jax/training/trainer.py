"""The one interface every trainer returns: the pure functions of a configured run.

``make_trainer(config) -> Trainer`` is what each algorithm package exports
(:mod:`sarnet_jax.algos.td3`, :mod:`sarnet_jax.algos.reinforce`); the host
layer (:mod:`sarnet_jax.runs`), the sweep and the experiment scripts use only
these fields. None of the functions is jitted here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable


def _no_warmup(runner: Any) -> Any:
    return runner


@dataclass(frozen=True)
class Trainer:
    """The pure functions of one configured run.

    - ``context``: the trainer's static context (holds ``config``);
    - ``init(key, hparams=None) -> runner``: a fresh runner state (``hparams``:
      the traced hyperparameters, default from the config);
    - ``train_segment(runner) -> (runner, metrics)``: one segment, scalar metrics;
    - ``train(key, hparams=None) -> (runner, metrics)``: the whole run (warm-up
      included), metrics stacked ``[num_segments]``;
    - ``evaluate(params, key, ...) -> metrics``: the trainer's own evaluation
      of the acting parameters (TD3: the actors by team; on-policy: the policy);
    - ``warmup(runner) -> runner``: what runs before the first segment (TD3
      fills its replay buffer; identity for the on-policy trainer);
    - ``evaluate_fixed(action, key, ...) -> metrics``: the constant-action
      baseline of a discrete-action trainer (0 = always GAS on the junction),
      or None.
    """

    context: Any
    init: Callable[..., Any]
    train_segment: Callable[[Any], tuple[Any, dict[str, Any]]]
    train: Callable[..., tuple[Any, dict[str, Any]]]
    evaluate: Callable[..., dict[str, Any]]
    warmup: Callable[[Any], Any] = _no_warmup
    evaluate_fixed: Callable[..., dict[str, Any]] | None = None

    @property
    def config(self) -> Any:
        return self.context.config

    @property
    def num_segments(self) -> int:
        return self.context.config.num_segments

    @property
    def has_warmup(self) -> bool:
        """Something runs before the first segment (the host loop jits and calls ``warmup``)."""
        return self.warmup is not _no_warmup


__all__ = ["Trainer"]
