"""TD3's entry in the algorithm registry (:mod:`sarnet_jax.algos.registry`)."""

from __future__ import annotations

from typing import Any

from sarnet_jax.algos.registry import AlgoSpec, config_env
from sarnet_jax.algos.td3.config import TD3Config
from sarnet_jax.algos.td3.state import HParams
from sarnet_jax.algos.td3.train import make_trainer
from sarnet_jax.evaluate import EvalConfig, td3_policy
from sarnet_jax.rollout import benchmark_keys


def _returns(env: Any) -> tuple[str, ...]:
    return tuple(f"return/{t}" for t in env.teams)


def _curve_keys(config: Any) -> tuple[str, ...]:
    """The returns, the first team's benchmark quantities as logged
    (``benchmark/<team>/<name>``, the training episodes' means; none for an
    environment without a benchmark) and the losses. The benchmark is what the
    tables report, where the return is a training reward (shaped or
    reweighted) that they do not."""
    env, env_params = config_env(config)  # resolved once for both
    team = env.teams[0]
    bench = tuple(f"benchmark/{team}/{name}" for name in benchmark_keys(env, env_params)[team])
    return (*_returns(env), *bench, "loss/critic", "loss/actor")


SPEC = AlgoSpec(
    name="td3",
    config_cls=TD3Config,
    hparams_cls=HParams,
    make_trainer=make_trainer,
    policy=td3_policy,
    actor_params=lambda config, runner: runner.train.actor,
    eval_params=lambda runner: runner.train.actor,
    eval_config=lambda config: EvalConfig(),
    postfix_keys=lambda config: (*_returns(config_env(config)[0])[:1], "loss/actor"),
    curve_keys=_curve_keys,
    finite_keys=("loss/", "q/"),
    segment_field="segment_chunks",
    length_field="total_env_steps",
)

__all__ = ["SPEC"]
