"""``make_trainer``: the on-policy trainer's pure functions for one config,
its update step chosen by ``config.update`` (REINFORCE and Monte-Carlo
control: :func:`~.train.update_step`; PPO: :func:`~.ppo.ppo_update_step`).

Kept apart from :mod:`~.train` because PPO's update builds on that module."""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax

from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.algos.reinforce.ppo import ppo_update_step
from sarnet_jax.algos.reinforce.rollout import evaluate, evaluate_fixed
from sarnet_jax.algos.reinforce.state import HParams, RunnerState, curriculum_params, epoch_params, make_context
from sarnet_jax.algos.reinforce.train import init_runner, summarize_segment, update_step
from sarnet_jax.training.trainer import Trainer

Tree = Any


def make_trainer(config: ReinforceConfig) -> Trainer:
    """Build the pure training functions for ``config`` (validated already);
    ``config.update`` picks the update step (REINFORCE's :func:`update_step`
    or PPO's :func:`~.ppo.ppo_update_step`)."""
    if not isinstance(config, ReinforceConfig):
        raise TypeError(f"make_trainer: config must be a ReinforceConfig, got {type(config).__name__}")
    ctx = make_context(config)
    step_fn = ppo_update_step if config.update == "ppo" else update_step

    def init(key: jax.Array, hparams: HParams | None = None) -> RunnerState:
        return init_runner(ctx, key, hparams)

    def train_segment(runner: RunnerState) -> tuple[RunnerState, dict[str, jax.Array]]:
        runner, updates = jax.lax.scan(functools.partial(step_fn, ctx), runner, None, config.updates_per_segment)
        evaluation = None
        if config.eval_envs > 0:
            key, key_eval = jax.random.split(runner.key)
            env_params = curriculum_params(ctx, runner.train.updates - 1)
            evaluation = evaluate(ctx, runner.train.params, key_eval, config.eval_envs, config.eval_greedy, env_params)
            runner = runner.replace(key=key)
        return runner, summarize_segment(ctx, runner, updates, evaluation)

    def train(key: jax.Array, hparams: HParams | None = None):
        return jax.lax.scan(lambda r, _: train_segment(r), init(key, hparams), None, config.num_segments)

    def evaluate_fn(params: Tree, key: jax.Array, num_envs: int | None = None, greedy: bool | None = None, epoch=None):
        return evaluate(
            ctx,
            params,
            key,
            config.eval_envs if num_envs is None else num_envs,
            config.eval_greedy if greedy is None else greedy,
            epoch_params(ctx, epoch),
        )

    def evaluate_fixed_fn(action: int, key: jax.Array, num_envs: int | None = None, epoch=None):
        return evaluate_fixed(
            ctx, action, key, config.eval_envs if num_envs is None else num_envs, epoch_params(ctx, epoch)
        )

    return Trainer(
        context=ctx,
        init=init,
        train_segment=train_segment,
        train=train,
        evaluate=evaluate_fn,
        evaluate_fixed=evaluate_fixed_fn,
    )


def make_train(config: ReinforceConfig) -> Callable[..., tuple[RunnerState, dict[str, jax.Array]]]:
    """``train(key, hparams=None) -> (runner_state, metrics)``: the whole run as
    one pure, jittable, vmappable function (metrics stacked per segment)."""
    return make_trainer(config).train


__all__ = ["make_train", "make_trainer"]
