"""A config resolved once (:mod:`sarnet_jax.training.resolve`): the objects
match what ``envs.make`` / ``models.make`` build, equal configs share one
resolution, and both trainers' contexts read it."""

from __future__ import annotations

import envs
from sarnet_jax.algos.reinforce import sarnet_preset
from sarnet_jax.algos.reinforce.state import make_context as reinforce_context
from sarnet_jax.algos.td3 import TD3Config, TeamModel
from sarnet_jax.algos.td3.state import make_context as td3_context
from sarnet_jax.training.resolve import resolve, team_model


def test_td3_config_resolves_to_its_env_and_team_models():
    cfg = TD3Config(
        env="predator_prey",
        env_kwargs={"num_predators": 3, "num_prey": 1},
        model=TeamModel("sarnet", {"encoder_units": 8, "lstm_units": 8, "action_units": 8}),
        team_models={"prey": TeamModel("rmaddpg", {"encoder_units": 8, "lstm_units": 8})},
    )
    r = resolve(cfg)
    env, params = envs.make(cfg.env, **dict(cfg.env_kwargs))
    assert r.teams == tuple(env.teams)
    assert {t: m.name for t, m in r.models.items()} == {"predators": "sarnet", "prey": "rmaddpg"}
    assert r.models["prey"].config.lstm_units == 8
    assert dict(r.team_sizes) == {t: env.num_agents(t) for t in env.teams}
    assert dict(r.obs_dims) == {t: env.observation_space(t).shape[0] for t in env.teams}
    assert r.num_agents == 4 and int(r.env_params.max_steps) == int(params.max_steps)
    assert team_model(cfg, "prey").name == "rmaddpg"
    # equal configs (a copy through JSON) share one resolution; another config does not
    assert resolve(TD3Config.from_json(cfg.to_json())) is r
    assert resolve(cfg.replace(env_kwargs={"num_predators": 6, "num_prey": 2})) is not r
    ctx = td3_context(cfg)
    assert ctx.env is r.env and ctx.models["predators"] is r.models["predators"]
    assert ctx.action_dims == {t: r.action_spaces[t].shape[0] for t in r.teams}


def test_reinforce_config_resolves_to_its_one_team():
    cfg = sarnet_preset(env="tj6", model=TeamModel("commnet", {"encoder_units": 8, "lstm_units": 8}))
    r = resolve(cfg)
    assert r.teams == ("agents",) and r.models["agents"].name == "commnet"
    ctx = reinforce_context(cfg)
    assert ctx.model is r.models["agents"] and ctx.env is r.env
    assert ctx.num_agents == r.team_sizes["agents"] and ctx.num_actions == r.action_spaces["agents"].n
