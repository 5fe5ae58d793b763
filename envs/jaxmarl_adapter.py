"""Adapters between this package's environments and JaxMARL's dict API.

Optional: needs the ``jaxmarl`` extra (``pip install -e ".[jaxmarl]"``).

Two directions:

- :class:`ToJaxMARL` exposes any of our environments (every team, particle
  environments and traffic junction) as a ``jaxmarl.environments.MultiAgentEnv``:
  observations, actions, rewards and dones become dicts keyed by agent name
  (``"<team>_<i>"``), ``step`` auto-resets through JaxMARL's own base class, and
  JaxMARL's wrappers (``LogWrapper``, ...) apply unchanged.
- :class:`FromJaxMARL` wraps a homogeneous JaxMARL environment (every agent has
  the same observation and action space, e.g. ``MPE_simple_spread_v3``) as one
  of ours with a single team ``"agents"``: stacked ``[n, ...]`` arrays, our
  auto-reset ``step`` with ``final_observation`` and separate
  ``terminated``/``truncated``, so our trainers and evaluation run on it.
  Registered as ``envs.make("jaxmarl", env_id="MPE_simple_spread_v3", **kwargs)``.

Keys: both JaxMARL's and our auto-reset ``step`` split the step key into
``(transition key, reset key)`` in that order, so the same key gives the same
transition through either API.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

try:
    import jaxmarl
    from jaxmarl.environments import MultiAgentEnv as _JaxMARLEnv
    from jaxmarl.environments import spaces as jm_spaces
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("envs.jaxmarl_adapter needs JaxMARL: pip install -e '.[jaxmarl]' (jaxmarl==0.2.0)") from err

from envs.base import EnvParams, EnvState, MultiAgentEnv
from envs.spaces import Box, Discrete


# ------------------------------------------------------------------ spaces
def _to_jaxmarl_space(space: Box | Discrete) -> Any:
    if isinstance(space, Discrete):
        return jm_spaces.Discrete(space.n, dtype=space.dtype)
    return jm_spaces.Box(space.low, space.high, tuple(space.shape), space.dtype)


def _from_jaxmarl_space(space: Any, what: str) -> Box | Discrete:
    if isinstance(space, jm_spaces.Discrete):
        return Discrete(int(space.n), dtype=space.dtype)
    if isinstance(space, jm_spaces.Box):
        bounds = []
        for bound in (space.low, space.high):
            values = np.unique(np.asarray(bound, np.float64))
            if values.size != 1:
                raise ValueError(
                    f"{what}: a Box with per-element bounds {values.tolist()} has no scalar-bound equivalent"
                )
            bounds.append(float(values[0]))
        return Box(bounds[0], bounds[1], tuple(int(d) for d in space.shape), space.dtype)
    raise TypeError(f"{what}: unsupported JaxMARL space {type(space).__name__} (expected Box or Discrete)")


# ------------------------------------------------------------ ours -> JaxMARL
class ToJaxMARL(_JaxMARLEnv):
    """One of our environments behind JaxMARL's API.

    - ``agents``: ``["<team>_<i>", ...]`` in team order;
    - ``reset(key) -> (obs, state)``, ``step(key, state, actions)`` →
      ``(obs, state, rewards, dones, infos)``; every value keyed by agent name
      (``obs[a]: [obs_dim]``, ``rewards[a]: []``, ``dones[a]``/``dones["__all__"]``:
      the episode ended, terminated or truncated);
    - ``infos`` holds our step info plus ``"terminated"``/``"truncated"``, the
      distinction JaxMARL's single ``dones`` merges;
    - ``state`` is our ``EnvState``; ``params`` are fixed at construction.
    """

    def __init__(self, env: MultiAgentEnv, params: EnvParams | None = None):
        super().__init__(num_agents=env.total_agents)
        self.env = env
        self.params = env.default_params if params is None else params
        self.team_agents = {t: [f"{t}_{i}" for i in range(env.num_agents(t))] for t in env.teams}
        self.agents = [a for t in env.teams for a in self.team_agents[t]]
        self.observation_spaces = {
            a: _to_jaxmarl_space(env.observation_space(t)) for t in env.teams for a in self.team_agents[t]
        }
        self.action_spaces = {a: _to_jaxmarl_space(env.action_space(t)) for t in env.teams for a in self.team_agents[t]}

    @property
    def name(self) -> str:
        return f"ToJaxMARL({self.env.name})"

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        return {t: list(names) for t, names in self.team_agents.items()}

    def _split(self, per_team: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """``{team: [n, ...]}`` → ``{agent: [...]}``."""
        return {a: per_team[t][i] for t in self.env.teams for i, a in enumerate(self.team_agents[t])}

    def _stack(self, per_agent: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """``{agent: [...]}`` → ``{team: [n, ...]}``; names a missing agent."""
        missing = [a for a in self.agents if a not in per_agent]
        if missing:
            raise ValueError(f"{self.name}: actions lack agents {missing}; expected keys {self.agents}")
        return {t: jnp.stack([jnp.asarray(per_agent[a]) for a in names]) for t, names in self.team_agents.items()}

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: jax.Array) -> tuple[dict[str, jax.Array], EnvState]:
        obs, state = self.env.reset_env(key, self.params)
        return self._split(obs), state

    def step_env(self, key: jax.Array, state: EnvState, actions: dict[str, jax.Array]):
        team_actions = self.env.check_actions(self._stack(actions))
        obs, state, rewards, terminated, truncated, info = self.env.step_env(key, state, team_actions, self.params)
        done = jnp.logical_or(terminated, truncated)
        dones = {a: done for a in self.agents}
        dones["__all__"] = done
        info = dict(info)
        info["terminated"], info["truncated"] = terminated, truncated
        return self._split(obs), state, self._split(rewards), dones, info

    def get_obs(self, state: EnvState) -> dict[str, jax.Array]:
        raise NotImplementedError(
            f"{self.name}: observations are produced by reset/step only; "
            "JaxMARL's step(reset_state=...) is not supported"
        )

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state: EnvState) -> dict[str, jax.Array]:
        """Every action is available: ``[n_actions]`` ones (``[action_dim]`` for boxes)."""
        out = {}
        for t in self.env.teams:
            space = self.env.action_space(t)
            size = space.n if isinstance(space, Discrete) else int(np.prod(space.shape))
            out.update({a: jnp.ones((size,), jnp.int32) for a in self.team_agents[t]})
        return out


# ------------------------------------------------------------ JaxMARL -> ours
@struct.dataclass
class JaxMARLState(EnvState):
    """Our step counter around the wrapped JaxMARL environment's own state."""

    inner: Any


class FromJaxMARL(MultiAgentEnv[JaxMARLState, EnvParams]):
    """A homogeneous JaxMARL environment as one of ours (one team, ``"agents"``).

    ``obs["agents"]: [n, obs_dim]``, ``actions["agents"]: [n]`` (discrete) or
    ``[n, action_dim]``, ``rewards["agents"]: [n]``. ``params.max_steps``
    defaults to the JaxMARL environment's ``max_steps`` and sets ``truncated``;
    ``terminated`` is JaxMARL's ``dones["__all__"]`` before that limit. The
    JaxMARL step info is kept under ``info["jaxmarl"]``.
    """

    teams = ("agents",)

    def __init__(self, env: _JaxMARLEnv, name: str | None = None):
        self.inner = env
        self.agent_names = list(env.agents)
        self.name = f"jaxmarl:{name or env.name}"
        obs = {
            a: _from_jaxmarl_space(env.observation_space(a), f"{self.name} observation of {a}")
            for a in self.agent_names
        }
        act = {a: _from_jaxmarl_space(env.action_space(a), f"{self.name} action of {a}") for a in self.agent_names}
        for kind, spaces in (("observation", obs), ("action", act)):
            if len(set(spaces.values())) != 1:
                raise ValueError(
                    f"{self.name}: agents have different {kind} spaces "
                    f"({spaces}); only homogeneous JaxMARL environments can be wrapped"
                )
        self._obs_space, self._act_space = obs[self.agent_names[0]], act[self.agent_names[0]]
        self._max_steps = int(getattr(env, "max_steps", EnvParams.max_steps))

    def _check_team(self, team: str) -> None:
        if team != "agents":
            raise ValueError(f"{self.name}: unknown team {team!r}; the only team is 'agents'")

    def num_agents(self, team: str) -> int:
        self._check_team(team)
        return len(self.agent_names)

    def observation_space(self, team: str) -> Box:
        self._check_team(team)
        return self._obs_space

    def action_space(self, team: str) -> Box | Discrete:
        self._check_team(team)
        return self._act_space

    @property
    def default_params(self) -> EnvParams:
        return EnvParams(max_steps=self._max_steps)

    def _stack_obs(self, obs: dict[str, jax.Array]) -> dict[str, jax.Array]:
        return {"agents": jnp.stack([obs[a] for a in self.agent_names]).astype(self._obs_space.dtype)}

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[dict[str, jax.Array], JaxMARLState]:
        obs, inner = self.inner.reset(key)
        return self._stack_obs(obs), JaxMARLState(step=jnp.zeros((), jnp.int32), inner=inner)

    def step_env(self, key: jax.Array, state: JaxMARLState, actions: dict[str, jax.Array], params: EnvParams):
        acts = {a: actions["agents"][i] for i, a in enumerate(self.agent_names)}
        obs, inner, rewards, dones, info = self.inner.step_env(key, state.inner, acts)
        step = state.step + 1
        truncated = step >= params.max_steps
        terminated = jnp.logical_and(jnp.asarray(dones["__all__"], bool), jnp.logical_not(truncated))
        rew = {"agents": jnp.stack([rewards[a] for a in self.agent_names]).astype(jnp.float32)}
        return self._stack_obs(obs), JaxMARLState(step=step, inner=inner), rew, terminated, truncated, {"jaxmarl": info}


def make_from_jaxmarl(env_id: str = "MPE_simple_spread_v3", **kwargs: Any) -> tuple[FromJaxMARL, EnvParams]:
    """``jaxmarl.make(env_id, **kwargs)`` wrapped as one of ours, with its default params."""
    env = FromJaxMARL(jaxmarl.make(env_id, **kwargs), name=env_id)
    return env, env.default_params
