"""The multi-agent environment contract shared by every environment in ``envs``.

An environment is a stateless object that holds only static structure (team
sizes, observation sizes). All tunable constants live in an ``EnvParams``
``flax.struct`` dataclass and all dynamic quantities in an ``EnvState``, so
``reset``/``step`` are pure and can be jitted and vmapped over keys, states and
params.

Observations, actions and rewards are dicts keyed by team name; each value has
a leading agent axis: ``obs[team]: [n_team, obs_dim_team]``.

Episode semantics: ``reset`` returns the state at ``step == 0``; every call to
``step_env`` advances ``state.step`` by one and reports
``truncated = state.step >= params.max_steps``, so an episode has exactly
``params.max_steps`` transitions. ``step`` auto-resets when the episode ends and
returns the pre-reset observation in ``info["final_observation"]``.
"""

from __future__ import annotations

from typing import Any, Generic, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

from envs.spaces import Box, Discrete

Obs = dict[str, jax.Array]
Actions = dict[str, jax.Array]
Rewards = dict[str, jax.Array]
Info = dict[str, Any]


@struct.dataclass
class EnvParams:
    """Base parameters: every environment extends this with its constants."""

    max_steps: int = 100


@struct.dataclass
class EnvState:
    """Base state: every environment extends this with its dynamic fields."""

    step: jax.Array  # int32 scalar, transitions taken in this episode


StateT = TypeVar("StateT", bound=EnvState)
ParamsT = TypeVar("ParamsT", bound=EnvParams)


class MultiAgentEnv(Generic[StateT, ParamsT]):
    """Base class. Subclasses implement ``reset_env``, ``step_env``, the spaces
    and ``default_params``; the auto-reset ``step`` and action validation live
    here."""

    #: team names in order, e.g. ("predators", "prey")
    teams: tuple[str, ...] = ("agents",)
    name: str = "env"

    # ----------------------------------------------------------------- structure
    def num_agents(self, team: str) -> int:
        raise NotImplementedError

    def observation_space(self, team: str) -> Box:
        raise NotImplementedError

    def action_space(self, team: str) -> Box | Discrete:
        raise NotImplementedError

    @property
    def default_params(self) -> ParamsT:
        raise NotImplementedError

    @property
    def total_agents(self) -> int:
        return sum(self.num_agents(t) for t in self.teams)

    def alive(self, state: StateT) -> dict[str, jax.Array]:
        """Which agents exist in ``state``: ``bool[n_team]`` per team.

        Always all True for the particle environments; the traffic junction
        overrides it with its per-slot alive mask. Models receive it as their
        ``alive`` input (dead agents neither send nor receive)."""
        return {t: jnp.ones((self.num_agents(t),), bool) for t in self.teams}

    def compact_layout(self) -> dict | None:
        """How a compact observation stands for a one-hot one, as the fields
        of ``sarnet_jax.models.layers.ObsLayout``, or None when the
        observation is read as it is (every environment but the traffic
        junction with ``compact_obs=True``, which overrides this). The
        trainers hand it to the team models' first layer."""
        return None

    # ------------------------------------------------------------- raw dynamics
    def reset_env(self, key: jax.Array, params: ParamsT) -> tuple[Obs, StateT]:
        raise NotImplementedError

    def step_env(
        self, key: jax.Array, state: StateT, actions: Actions, params: ParamsT
    ) -> tuple[Obs, StateT, Rewards, jax.Array, jax.Array, Info]:
        """One transition without auto-reset.

        Returns ``(obs, state, rewards, terminated, truncated, info)``;
        ``terminated``/``truncated`` are boolean scalars."""
        raise NotImplementedError

    # --------------------------------------------------------------- public API
    def reset(self, key: jax.Array, params: ParamsT | None = None) -> tuple[Obs, StateT]:
        params = self.default_params if params is None else params
        return self.reset_env(key, params)

    def step(
        self,
        key: jax.Array,
        state: StateT,
        actions: Actions,
        params: ParamsT | None = None,
    ) -> tuple[Obs, StateT, Rewards, jax.Array, jax.Array, Info]:
        """One transition with auto-reset at the end of the episode.

        ``info["final_observation"]`` holds the observation of the state reached
        by this transition (before any reset); the returned ``obs``/``state``
        are those of the fresh episode when ``terminated | truncated``."""
        params = self.default_params if params is None else params
        actions = self.check_actions(actions)
        key_step, key_reset = jax.random.split(key)
        obs_st, state_st, rewards, terminated, truncated, info = self.step_env(key_step, state, actions, params)
        obs_re, state_re = self.reset_env(key_reset, params)
        done = jnp.logical_or(terminated, truncated)
        state = jax.tree.map(lambda r, s: jnp.where(done, r, s), state_re, state_st)
        obs = jax.tree.map(lambda r, s: jnp.where(done, r, s), obs_re, obs_st)
        info = dict(info)
        info["final_observation"] = obs_st
        return obs, state, rewards, terminated, truncated, info

    # ---------------------------------------------------------------- checking
    def check_actions(self, actions: Actions) -> Actions:
        """Validate team keys, shapes and dtypes at trace time.

        Raises ``ValueError``/``TypeError`` naming the team, what was given and
        what was expected. Returns the actions cast to the space dtype."""
        if not isinstance(actions, dict):
            raise TypeError(
                f"{self.name}: actions must be a dict keyed by team {list(self.teams)}, got {type(actions).__name__}"
            )
        if set(actions) != set(self.teams):
            raise ValueError(f"{self.name}: action keys {sorted(actions)} do not match teams {list(self.teams)}")
        out = {}
        for team in self.teams:
            out[team] = self._check_team_action(team, actions[team])
        return out

    def _check_team_action(self, team: str, a: jax.Array) -> jax.Array:
        space = self.action_space(team)
        n = self.num_agents(team)
        a = jnp.asarray(a)
        expected = (n, *space.shape)
        if isinstance(space, Discrete):
            if a.shape != expected:
                raise ValueError(
                    f"{self.name}: actions[{team!r}] has shape {a.shape}, expected "
                    f"{expected} (integer actions in [0, {space.n}))"
                )
            if not jnp.issubdtype(a.dtype, jnp.integer):
                raise TypeError(
                    f"{self.name}: actions[{team!r}] has dtype {a.dtype}, expected an "
                    f"integer dtype for Discrete({space.n})"
                )
            return a.astype(space.dtype)
        if a.shape != expected:
            raise ValueError(f"{self.name}: actions[{team!r}] has shape {a.shape}, expected {expected}")
        if not jnp.issubdtype(a.dtype, jnp.floating):
            raise TypeError(f"{self.name}: actions[{team!r}] has dtype {a.dtype}, expected a float dtype")
        return a.astype(space.dtype)

    def sample_actions(self, key: jax.Array) -> Actions:
        """Uniform random actions for every team, ``[n_team, *action_shape]``.

        One draw per team covers all its agents (``space.sample`` with a batch
        shape): under ``vmap`` over environments a key per agent costs more
        than a traffic-junction step itself (``experiments/bench_tj.py``)."""
        keys = jax.random.split(key, len(self.teams))
        return {team: self.action_space(team).sample(k, (self.num_agents(team),)) for k, team in zip(keys, self.teams)}
