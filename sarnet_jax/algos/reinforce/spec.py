"""The on-policy trainer's entry in the algorithm registry (:mod:`sarnet_jax.algos.registry`)."""

from __future__ import annotations

from typing import Any

from sarnet_jax.algos.registry import AlgoSpec, config_env
from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.algos.reinforce.state import HParams
from sarnet_jax.algos.reinforce.trainer import make_trainer
from sarnet_jax.evaluate import TJ_EVAL, EvalConfig, is_traffic_junction, reinforce_policy


def _on_junction(config: Any) -> bool:
    return is_traffic_junction(config_env(config)[0])


def _actor_params(config: Any, runner: Any) -> dict[str, Any]:
    # one policy shared by every team
    return {t: runner.train.params for t in config_env(config)[0].teams}


def _keys(config: Any) -> tuple[str, ...]:
    # the traffic junction logs its success rate; the particle environments
    # (discrete actions) an agent's episode return
    name = "success" if _on_junction(config) else "return"
    return (f"train/{name}", f"eval/{name}", "loss/total")


def _curve_keys(config: Any) -> tuple[str, ...]:
    # with a teacher, how far the imitation has got next to the success it buys
    extra = ("loss/imitation", "teacher/recall") if getattr(config, "teacher", "none") != "none" else ()
    return _keys(config) + extra


SPEC = AlgoSpec(
    name="reinforce",
    config_cls=ReinforceConfig,
    hparams_cls=HParams,
    make_trainer=make_trainer,
    policy=reinforce_policy,
    actor_params=_actor_params,
    eval_params=lambda runner: runner.train.params,
    # the traffic junction's protocol, or the paper's particle protocol (800 episodes)
    eval_config=lambda config: TJ_EVAL if _on_junction(config) else EvalConfig(),
    postfix_keys=_keys,
    curve_keys=_curve_keys,
    segment_field="epochs_per_segment",
    length_field="num_epochs",
)

__all__ = ["SPEC"]
