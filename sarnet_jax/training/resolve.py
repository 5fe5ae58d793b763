"""A trainer config resolved once: its environment, env params and team models.

Every layer that needs the objects a config names (the trainers' static
contexts, the evaluation policies, a loaded run, the registry's metric keys,
the CLI) reads them from :func:`resolve` instead of calling ``envs.make`` and
``models.make`` itself, so the construction lives in one place and runs once
per config (the result is cached on the config's JSON; environments and models
are stateless, so sharing them is safe).

A config is anything with ``env``, ``env_kwargs`` and either ``model_for(team)``
(:class:`~sarnet_jax.algos.td3.TD3Config`: one model per team) or ``model``
(:class:`~sarnet_jax.algos.reinforce.ReinforceConfig`: one team), plus
``to_json`` / ``from_json`` (:class:`~sarnet_jax.training.config.Config`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from sarnet_jax.training.config import TeamModel


@dataclass(frozen=True)
class Resolved:
    """The objects a config names, built once.

    - ``env``, ``env_params``: ``envs.make(config.env, **config.env_kwargs)``;
    - ``teams``: the environment's teams, in its order;
    - ``models``: each team's :class:`~sarnet_jax.models.base.Model`;
    - ``team_sizes``, ``obs_dims``: agents and observation width per team;
    - ``action_spaces``: each team's action space (``.n`` discrete, ``.shape`` continuous)."""

    env: Any
    env_params: Any
    teams: tuple[str, ...]
    models: Mapping[str, Any]
    team_sizes: Mapping[str, int]
    obs_dims: Mapping[str, int]
    action_spaces: Mapping[str, Any]

    @property
    def num_agents(self) -> int:
        """Agents over all teams."""
        return sum(self.team_sizes.values())


def team_model(config: Any, team: str) -> TeamModel:
    """The :class:`TeamModel` that ``config`` gives ``team``."""
    return config.model_for(team) if hasattr(config, "model_for") else config.model


def resolve(config: Any) -> Resolved:
    """``config``'s environment and team models (cached: the same object for equal configs)."""
    key = (type(config), config.to_json())
    found = _CACHE.get(key)
    if found is None:
        found = _CACHE[key] = _build(config)
        while len(_CACHE) > _CACHE_SIZE:  # drop the oldest
            _CACHE.pop(next(iter(_CACHE)))
    return found


#: resolved configs by (class, JSON), oldest first
_CACHE: dict[tuple[type, str], Resolved] = {}
_CACHE_SIZE = 64


def _build(config: Any) -> Resolved:
    import envs
    from sarnet_jax import models

    env, env_params = envs.make(config.env, **dict(config.env_kwargs))
    teams = tuple(env.teams)
    specs = {t: team_model(config, t) for t in teams}
    # a compact observation (the junction's compact_obs=True) reaches the models
    # with its layout, so their first layer reads it as the one-hot one
    layout = env.compact_layout()
    extra = {} if layout is None else {"obs_layout": layout}
    return Resolved(
        env=env,
        env_params=env_params,
        teams=teams,
        models={t: models.make(s.name, **{**dict(s.kwargs), **extra}) for t, s in specs.items()},
        team_sizes={t: int(env.num_agents(t)) for t in teams},
        obs_dims={t: int(env.observation_space(t).shape[0]) for t in teams},
        action_spaces={t: env.action_space(t) for t in teams},
    )
