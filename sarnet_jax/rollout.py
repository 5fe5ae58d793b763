"""The one acting-and-stepping layer the trainers and the evaluation protocol
share (the renderer's :func:`sarnet_jax.evaluate.record_episode` runs one
environment unbatched without auto-reset, to keep the final state it draws).

- :func:`reset_envs` / :func:`step_envs`: the environment vmapped over a
  leading ``[E]`` axis of environments (auto-reset inside ``env.step``);
- :func:`act_and_step`: one vectorised step of acting and stepping, with the
  key discipline all of them use (``key → (act key, env key)``, the env key
  split once per environment);
- :class:`EpisodeStats`: running per-episode sums kept next to the
  environment state (the way JaxMARL's ``LogWrapper`` keeps them), with the
  sums of each environment's last completed episode;
- :func:`unroll`: ``steps`` of :func:`act_and_step` under ``lax.scan``,
  carrying a :class:`RolloutCarry`.

A policy here is any ``act(params, carry, obs, alive, key) -> (carry,
env_actions, aux)`` (:data:`ActFn`): per-team models with their recurrent
carries, turning observations into environment actions, plus whatever the
caller records (``aux``: logits, log-probabilities, critic states, ...).
:class:`sarnet_jax.evaluate.Policy` ``.act`` is one; the trainers write their
own (exploration noise, critics stepped alongside, log-probabilities).

Shapes: ``E`` environments, ``n`` agents of a team, ``T`` steps.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

Tree = Any

#: ``act(params, carry, obs, alive, key) -> (carry, env_actions, aux)``:
#: ``obs[team]: [E, n, obs_dim]``, ``alive[team]: bool[E, n]``, ``key`` one key
#: for the whole batch; ``env_actions[team]`` what ``env.step`` takes, batched.
ActFn = Callable[..., tuple[Any, dict[str, jax.Array], Any]]


# ----------------------------------------------------------- environments
@struct.dataclass
class EnvStep:
    """What one vectorised ``env.step`` returns (leading ``[E]``).

    ``obs`` is the next observation (after an auto-reset where an episode
    ended; the pre-reset one is ``info["final_observation"]``)."""

    obs: dict[str, jax.Array]
    state: Any
    rewards: dict[str, jax.Array]
    terminated: jax.Array
    truncated: jax.Array
    info: dict[str, Any]

    @property
    def done(self) -> jax.Array:
        """``bool[E]``: an episode ended at this step."""
        return jnp.logical_or(self.terminated, self.truncated)


def num_envs_of(env_state: Any) -> int:
    """The leading ``[E]`` size of a batched environment state."""
    return jax.tree.leaves(env_state)[0].shape[0]


def reset_envs(env: Any, env_params: Any, key: jax.Array, num_envs: int) -> tuple[dict[str, jax.Array], Any]:
    """``num_envs`` fresh environments, one key each split from ``key``:
    ``(obs[team] [E, n, obs_dim], state [E, ...])``."""
    return jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, num_envs), env_params)


def step_envs(env: Any, env_params: Any, env_state: Any, actions: Mapping[str, jax.Array], key: jax.Array) -> EnvStep:
    """Step every environment of the batch, one key each split from ``key``."""
    keys = jax.random.split(key, num_envs_of(env_state))
    obs, state, rewards, terminated, truncated, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
        keys, env_state, dict(actions), env_params
    )
    return EnvStep(obs=obs, state=state, rewards=rewards, terminated=terminated, truncated=truncated, info=info)


def alive_agents(env: Any, env_state: Any) -> dict[str, jax.Array]:
    """``alive[team]: bool[E, n]`` of a batched environment state."""
    return jax.vmap(env.alive)(env_state)


def probe_info(env: Any, env_params: Any) -> dict[str, Any]:
    """The shapes of one (unbatched) step's ``info``, traced abstractly: nothing runs."""
    key = jax.random.key(0)
    _, state = jax.eval_shape(env.reset, key, env_params)
    actions = jax.eval_shape(env.sample_actions, key)
    return jax.eval_shape(lambda s, a: env.step(key, s, a, env_params)[5], state, actions)


def benchmark_keys(env: Any, env_params: Any, info: Mapping[str, Any] | None = None) -> dict[str, tuple[str, ...]]:
    """``info["benchmark"][team]``'s names per team, sorted (empty where none);
    ``info``: a :func:`probe_info` already taken (else one is)."""
    bench = (probe_info(env, env_params) if info is None else info).get("benchmark", {})
    return {t: tuple(sorted(bench.get(t, {}))) for t in env.teams}


def team_sizes(env: Any) -> dict[str, int]:
    """``{team: number of agents}`` of ``env``."""
    return {t: int(env.num_agents(t)) for t in env.teams}


# ------------------------------------------------------------ statistics
@struct.dataclass
class EpisodeSums:
    """Per-episode sums, leading axis ``[E]`` environments.

    - ``returns[team]``: ``[E, n]`` Σ_t of each agent's training reward;
    - ``benchmark[team][name]``: ``[E, n]`` Σ_t of the per-agent benchmark value
      (teams without benchmark values are absent);
    - ``benchmark_int[team][name]``: ``[E, n]`` Σ_t of ``trunc(value)`` (empty
      unless truncation was requested);
    - ``success``: ``[E]`` ``info["success"]`` after the latest step (traffic
      junction), or None for an environment without it;
    - ``success_steps``: ``[E]`` Σ_t ``info["success"]``, or None.
    """

    returns: dict[str, jax.Array]
    benchmark: dict[str, dict[str, jax.Array]]
    benchmark_int: dict[str, dict[str, jax.Array]]
    success: jax.Array | None = None
    success_steps: jax.Array | None = None

    @classmethod
    def zeros(
        cls,
        num_envs: int,
        team_sizes: Mapping[str, int],
        bench_keys: Mapping[str, tuple[str, ...]],
        *,
        truncate: bool = False,
        has_success: bool = False,
    ) -> EpisodeSums:
        per_agent = lambda: {
            t: {k: jnp.zeros((num_envs, team_sizes[t])) for k in bench_keys[t]} for t in team_sizes if bench_keys[t]
        }
        empty = jnp.zeros((num_envs,)) if has_success else None
        return cls(
            returns={t: jnp.zeros((num_envs, team_sizes[t])) for t in team_sizes},
            benchmark=per_agent(),
            benchmark_int=per_agent() if truncate else {},
            success=empty,
            success_steps=empty,
        )

    def add(self, rewards: Mapping[str, jax.Array], info: Mapping[str, Any]) -> EpisodeSums:
        """These sums after one more step with ``rewards[team]: [E, n]`` and ``info``."""
        raw = info.get("benchmark", {})
        bench = {t: {k: raw[t][k] for k in self.benchmark[t]} for t in self.benchmark}
        benchmark = jax.tree.map(lambda acc, v: acc + v.astype(jnp.float32), self.benchmark, bench)
        benchmark_int = (
            jax.tree.map(lambda acc, v: acc + jnp.trunc(v.astype(jnp.float32)), self.benchmark_int, bench)
            if self.benchmark_int
            else self.benchmark_int
        )
        if self.success is not None:
            success = info["success"].astype(jnp.float32)
            success_steps = self.success_steps + success
        else:
            success, success_steps = self.success, self.success_steps
        return EpisodeSums(
            returns={t: self.returns[t] + rewards[t] for t in self.returns},
            benchmark=benchmark,
            benchmark_int=benchmark_int,
            success=success,
            success_steps=success_steps,
        )

    def team_return(self, team: str) -> jax.Array:
        """``[E]``: the team-summed episode return."""
        return jnp.sum(self.returns[team], -1)


def select_envs(done: jax.Array, fresh: Tree, old: Tree) -> Tree:
    """Per-environment ``where(done, fresh, old)``; ``done: [E]`` broadcasts
    over the trailing axes of every leaf."""
    return jax.tree.map(lambda f, o: jnp.where(done.reshape(done.shape + (1,) * (o.ndim - 1)), f, o), fresh, old)


@struct.dataclass
class EpisodeStats:
    """Episode statistics kept next to a batched environment state.

    ``current``: the sums of the episodes in progress (zeroed where one ends);
    ``completed``: the sums of each environment's last completed episode
    (zeros until one completes)."""

    current: EpisodeSums
    completed: EpisodeSums

    @classmethod
    def zeros(cls, *args: Any, **kwargs: Any) -> EpisodeStats:
        """Arguments of :meth:`EpisodeSums.zeros`."""
        sums = EpisodeSums.zeros(*args, **kwargs)
        return cls(current=sums, completed=sums)

    def update(self, step: EnvStep) -> EpisodeStats:
        """Add ``step``; where an episode ended, its sums become ``completed``
        and ``current`` restarts from zero."""
        done = step.done
        after = self.current.add(step.rewards, step.info)
        return EpisodeStats(
            current=select_envs(done, jax.tree.map(jnp.zeros_like, after), after),
            completed=select_envs(done, after, self.completed),
        )


# --------------------------------------------------------------- rollout
@struct.dataclass
class Transition:
    """One vectorised step as the caller records it (leading ``[E]``).

    ``obs``, ``alive``: before the step; ``actions``: the environment actions;
    ``step``: what the environments returned; ``aux``: the policy's own output."""

    obs: dict[str, jax.Array]
    alive: dict[str, jax.Array]
    actions: dict[str, jax.Array]
    step: EnvStep
    aux: Any


def act_and_step(
    env: Any,
    env_params: Any,
    act: ActFn,
    params: Tree,
    obs: Mapping[str, jax.Array],
    env_state: Any,
    policy_carry: Any,
    key: jax.Array,
) -> tuple[Any, Transition]:
    """Act in every environment from ``obs`` and step them.

    The step's key splits into the act key (all of it to ``act``) and the
    environment key (split once per environment). Returns the policy carry
    after acting and the :class:`Transition`."""
    key_act, key_env = jax.random.split(key)
    alive = alive_agents(env, env_state)
    policy_carry, actions, aux = act(params, policy_carry, obs, alive, key_act)
    step = step_envs(env, env_params, env_state, actions, key_env)
    return policy_carry, Transition(obs=dict(obs), alive=alive, actions=actions, step=step, aux=aux)


@struct.dataclass
class RolloutCarry:
    """The scan carry of :func:`unroll` (leading ``[E]``)."""

    obs: dict[str, jax.Array]
    env_state: Any
    policy_carry: Any
    stats: EpisodeStats


def start(
    env: Any,
    env_params: Any,
    key: jax.Array,
    num_envs: int,
    policy_carry: Any,
    *,
    truncate: bool = False,
) -> RolloutCarry:
    """Fresh environments with zero statistics and ``policy_carry``."""
    obs, env_state = reset_envs(env, env_params, key, num_envs)
    info = probe_info(env, env_params)
    stats = EpisodeStats.zeros(
        num_envs,
        team_sizes(env),
        benchmark_keys(env, env_params, info),
        truncate=truncate,
        has_success="success" in info,
    )
    return RolloutCarry(obs=obs, env_state=env_state, policy_carry=policy_carry, stats=stats)


def rollout_step(
    env: Any,
    env_params: Any,
    act: ActFn,
    params: Tree,
    carry: RolloutCarry,
    key: jax.Array,
    initial_carry: Any = None,
) -> tuple[RolloutCarry, Transition]:
    """One step of :func:`unroll` (scan body): act, step, update the
    statistics, and, where an episode ended and ``initial_carry`` is given
    (a fresh policy carry ``[E, ...]``), restart the policy carry from it."""
    policy_carry, tr = act_and_step(env, env_params, act, params, carry.obs, carry.env_state, carry.policy_carry, key)
    if initial_carry is not None:
        policy_carry = select_envs(tr.step.done, initial_carry, policy_carry)
    new = RolloutCarry(
        obs=tr.step.obs, env_state=tr.step.state, policy_carry=policy_carry, stats=carry.stats.update(tr.step)
    )
    return new, tr


def unroll(
    env: Any,
    env_params: Any,
    act: ActFn,
    params: Tree,
    carry: RolloutCarry,
    key: jax.Array,
    steps: int,
    initial_carry: Any = None,
    record: Callable[[Transition], Any] = lambda tr: tr,
) -> tuple[RolloutCarry, Any]:
    """``steps`` vectorised steps (``lax.scan``, one key per step split from
    ``key``); returns the final carry and ``record(transition)`` stacked
    ``[T, E, ...]`` (``record`` picks what to keep: by default all of it)."""

    def body(c: RolloutCarry, k: jax.Array) -> tuple[RolloutCarry, Any]:
        c, tr = rollout_step(env, env_params, act, params, c, k, initial_carry)
        return c, record(tr)

    return jax.lax.scan(body, carry, jax.random.split(key, steps))


__all__ = [
    "ActFn",
    "EnvStep",
    "EpisodeStats",
    "EpisodeSums",
    "RolloutCarry",
    "Transition",
    "act_and_step",
    "alive_agents",
    "benchmark_keys",
    "num_envs_of",
    "probe_info",
    "reset_envs",
    "rollout_step",
    "select_envs",
    "start",
    "step_envs",
    "team_sizes",
    "unroll",
]
