"""Learning: SARNet-TD3 on cooperative navigation (N = 3) improves its
deterministic evaluation return over the untrained policy (fixed key).

Small widths and short (25-step) episodes keep it to a few minutes on this
2-core machine; the paper's hyperparameters (γ, τ, lr, clip, regularisers,
delay, Gumbel temperature) are unchanged. Measured (seed 0, recorded in ``experiments/results/td3_learning_cn3.json``):
return −116.0 → −81.8 (+34.2, 29% of |before|) after 241k env steps, 531 s
including compilation with the machine shared (load average ~15–19 on 2 cores).
"""

from __future__ import annotations

import time

import jax
import pytest

from sarnet_jax.algos.td3 import TD3Config, TeamModel, make_trainer

SMALL_SARNET = dict(encoder_units=32, lstm_units=32, query_units=16, value_units=16, action_units=32)
NUM_SEGMENTS = 150


def learning_config(num_segments: int = NUM_SEGMENTS) -> TD3Config:
    return TD3Config(
        env="cooperative_navigation",
        env_kwargs={"num_agents": 3, "max_steps": 25},
        model=TeamModel("sarnet", SMALL_SARNET),
        num_envs=32,
        chunk_len=5,
        buffer_capacity=4096,
        learning_starts=256,
        batch_size=32,
        update_every=1,
        critic_units=64,
        segment_chunks=10,
        total_env_steps=32 * 5 * (8 + 10 * num_segments),
        eval_envs=256,
    )


def train_and_evaluate(cfg: TD3Config, seed: int = 0) -> dict[str, float]:
    trainer = make_trainer(cfg)
    evaluate = jax.jit(trainer.evaluate)
    runner = jax.jit(trainer.init)(jax.random.key(seed))
    before = float(evaluate(runner.train.actor, jax.random.key(7))["return/agents"])
    start = time.perf_counter()
    runner, metrics = jax.jit(trainer.train)(jax.random.key(seed))
    jax.block_until_ready(runner)
    seconds = time.perf_counter() - start
    after = float(evaluate(runner.train.actor, jax.random.key(7))["return/agents"])
    return {
        "before": before,
        "after": after,
        "seconds_incl_compile": seconds,
        "env_steps": float(metrics["env_steps"][-1]),
    }


@pytest.mark.slow
def test_sarnet_td3_learns_cooperative_navigation():
    result = train_and_evaluate(learning_config())
    margin = result["after"] - result["before"]
    # a clear margin: at least 15% of the untrained policy's |return|
    assert margin > 0.15 * abs(result["before"]), result


@pytest.mark.slow  # ~3.5 min on an idle 2-core CPU: the quickstart preset's whole budget
def test_td3_quickstart_preset_spreads_the_agents_within_its_budget():
    """The TD3 quickstart (``sarnet-jax train --preset quickstart_td3``, seed 0,
    its own budget), the paper's protocol over 200 episodes, against thresholds
    measured in ``experiments/results/quickstart/td3`` (800 episodes per seed): seeds 0/1/2
    trained vmapped reach benchmark reward −44.5 / −42.6 / −39.7 and 8.8 / 5.5 /
    4.2 collisions per agent and episode, seed 0 trained alone (``sarnet-jax
    train``) −45.3 and 10.8; random actions give −107, and the preset trained on
    the original reward crowded (−58, 31 collisions)."""
    import envs
    from experiments.configs import quickstart_td3_config
    from sarnet_jax import runs
    from sarnet_jax.evaluate import EvalConfig, make_evaluate

    config = quickstart_td3_config()
    algo = runs.algo_of(config)
    trainer = make_trainer(config)
    runner, _ = jax.jit(trainer.train)(jax.random.key(0))
    env, env_params = envs.make(config.env, **dict(config.env_kwargs))
    evaluate = make_evaluate(env, env_params, algo.policy(config), EvalConfig(num_envs=200, num_rounds=1))
    metrics = evaluate(algo.actor_params(config, runner), jax.random.key(11))
    reward, collisions = float(metrics["agents/reward"]), float(metrics["agents/collisions"])
    assert reward > -55.0, metrics
    assert collisions < 16.0, metrics
