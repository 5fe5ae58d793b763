"""The algorithm registry: one self-describing spec per trainer package.

Each algorithm package (:mod:`sarnet_jax.algos.td3`,
:mod:`sarnet_jax.algos.reinforce`) defines its :class:`AlgoSpec` as ``SPEC``
in its ``spec`` module; :data:`ALGORITHMS` names those modules, and
:func:`algo` imports one on first use (so that reading the registry imports no
trainer). The host layer (:mod:`sarnet_jax.runs`), the command line
(:mod:`sarnet_jax.cli`) and the sweep (:mod:`sarnet_jax.sweep`) find trainers
here and nowhere else.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, Callable

#: algorithm name → the module holding its ``SPEC``
ALGORITHMS: dict[str, str] = {
    "td3": "sarnet_jax.algos.td3.spec",
    "reinforce": "sarnet_jax.algos.reinforce.spec",
}


@dataclasses.dataclass(frozen=True)
class AlgoSpec:
    """One trainer behind the common interface.

    - ``name``: the registry name (also ``run.json``'s ``algo``);
    - ``config_cls``: its frozen :class:`~sarnet_jax.training.Config` class;
    - ``hparams_cls``: its traced-hyperparameter pytree (``from_config``), the
      fields a sweep may vary inside one jit;
    - ``make_trainer(config) -> Trainer`` (:class:`~sarnet_jax.training.trainer.Trainer`);
    - ``policy(config) -> Policy``: the acting policy the evaluation protocol runs;
    - ``actor_params(config, runner_state) -> {team: params}``;
    - ``eval_params(runner_state)``: what the trainer's own ``evaluate`` takes;
    - ``eval_config(config) -> EvalConfig``: the paper's protocol for its environment;
    - ``postfix_keys(config)``: metrics shown on the progress bar;
    - ``curve_keys(config)``: metrics plotted as learning curves;
    - ``finite_keys``: metric prefixes the NaN guard checks;
    - ``length_field``: the config field that sets how long a run trains
      (``num_segments`` derives from it and nothing else does: no schedule
      reads it), so a run directory may be resumed with a config that differs
      in this field only, which extends (or, above its checkpoints, shortens)
      the run exactly (:func:`sarnet_jax.runs.train`);
    - ``segment_field``: the config field that sets how much one
      ``train_segment`` trains (the logging and checkpoint cadence; it also
      sets where the per-segment evaluation draws its key, so runs at two
      cadences are different samples, not the same run).
    """

    name: str
    config_cls: type
    hparams_cls: type
    make_trainer: Callable[[Any], Any]
    policy: Callable[[Any], Any]
    actor_params: Callable[[Any, Any], dict[str, Any]]
    eval_params: Callable[[Any], Any]
    eval_config: Callable[[Any], Any]
    postfix_keys: Callable[[Any], tuple[str, ...]]
    curve_keys: Callable[[Any], tuple[str, ...]]
    finite_keys: tuple[str, ...] = ("loss/",)
    length_field: str | None = None
    segment_field: str | None = None


def names() -> tuple[str, ...]:
    """The registered algorithm names."""
    return tuple(ALGORITHMS)


def algo(name: str) -> AlgoSpec:
    """The spec of a registered algorithm (``td3``, ``reinforce``)."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {sorted(ALGORITHMS)}")
    spec = importlib.import_module(ALGORITHMS[name]).SPEC
    if not isinstance(spec, AlgoSpec) or spec.name != name:
        raise TypeError(f"{ALGORITHMS[name]}.SPEC must be the AlgoSpec named {name!r}")
    return spec


def algo_of(config: Any) -> AlgoSpec:
    """The spec whose config class ``config`` is an instance of."""
    for name in ALGORITHMS:
        spec = algo(name)
        if isinstance(config, spec.config_cls):
            return spec
    raise TypeError(f"no algorithm takes a {type(config).__name__}")


def config_env(config: Any) -> tuple[Any, Any]:
    """``(env, env_params)`` of a trainer config (:func:`~sarnet_jax.training.resolve.resolve`)."""
    from sarnet_jax.training.resolve import resolve

    resolved = resolve(config)
    return resolved.env, resolved.env_params


__all__ = ["ALGORITHMS", "AlgoSpec", "algo", "algo_of", "config_env", "names"]
