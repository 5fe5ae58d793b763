"""Every model and every particle environment plugs into TD3 unchanged.

Traces (``jax.eval_shape``, no compilation) ``init`` and ``train_segment``
for each registered model on cooperative navigation and for the two-team
environments with mixed team models, checking the metric set."""

from __future__ import annotations

import jax
import pytest

from sarnet_jax.algos.td3 import TD3Config, TeamModel, make_trainer

SMALL = {"encoder_units": 8, "lstm_units": 8}
SARNET_SMALL = {**SMALL, "query_units": 4, "value_units": 4, "action_units": 8}


def _small(name: str) -> TeamModel:
    return TeamModel(name, SARNET_SMALL if name == "sarnet" else SMALL)


def _trace(env: str, env_kwargs: dict, model: TeamModel, team_models: dict | None = None, **changes):
    cfg = TD3Config(
        env=env,
        env_kwargs={**env_kwargs, "max_steps": 4},
        model=model,
        team_models=team_models or {},
        num_envs=2,
        chunk_len=2,
        buffer_capacity=8,
        learning_starts=4,
        batch_size=2,
        update_every=1,
        critic_units=8,
        segment_chunks=1,
        total_env_steps=2 * 2 * 3,
        **changes,
    )
    trainer = make_trainer(cfg)
    runner = jax.eval_shape(trainer.init, jax.random.key(0))
    _, metrics = jax.eval_shape(trainer.train_segment, runner)
    return trainer, metrics


@pytest.mark.parametrize("model", ["sarnet", "tarmac", "commnet", "ic3net", "rmaddpg"])
def test_every_model_on_cooperative_navigation(model):
    _, metrics = _trace("cooperative_navigation", {"num_agents": 3}, _small(model))
    assert {"return/agents", "loss/critic", "loss/actor", "q/mean"} <= set(metrics)
    assert all(m.shape == () for m in metrics.values())


@pytest.mark.parametrize(
    "env, kwargs, teams",
    [
        ("predator_prey", {"num_predators": 3, "num_prey": 1}, None),
        ("physical_deception", {"num_agents": 4, "num_adversaries": 1}, None),
    ],
)
def test_two_team_environments_with_mixed_models(env, kwargs, teams):
    import envs

    team_names = envs.make(env, **kwargs)[0].teams
    team_models = {team_names[0]: _small("sarnet"), team_names[1]: _small("commnet")}
    trainer, metrics = _trace(env, kwargs, _small("rmaddpg"), team_models, action_mode="continuous", prioritized=True)
    assert {f"return/{t}" for t in team_names} <= set(metrics)
    assert trainer.context.models[team_names[0]].name == "sarnet"


@pytest.mark.parametrize(
    "env, kwargs, teams",
    [
        ("cooperative_navigation", {"num_agents": 3}, {}),
        ("predator_prey", {"num_predators": 3, "num_prey": 1}, {"prey": _small("commnet")}),
        ("physical_deception", {"num_agents": 4, "num_adversaries": 1}, {"adversaries": _small("commnet")}),
    ],
)
def test_the_shared_trunk_critic_on_every_particle_environment(env, kwargs, teams):
    """``critic_arch="shared_trunk"`` (one trunk for both teams' agents, their heads
    on it), with and without a shared batch: the same metrics as the per-agent critics."""
    _, plain = _trace(env, kwargs, _small("sarnet"), teams)
    for shared_batch in (False, True):
        trainer, metrics = _trace(
            env, kwargs, _small("sarnet"), teams, critic_arch="shared_trunk", shared_batch=shared_batch
        )
        assert set(metrics) == set(plain)
        runner = jax.eval_shape(trainer.init, jax.random.key(0))
        n = trainer.context.num_agents
        assert runner.train.critic["heads"]["w_out"].shape == (n, 2, 8)
        assert runner.buffer.data.critic_carry.shape[1:] == (1, 2, 8)
