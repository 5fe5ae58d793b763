"""The paper's evaluation protocol (``sarnet_original.md`` §6), for any trained policy.

A :class:`Policy` is the acting side of a trained run: one model per team plus
the rule that turns its logits into environment actions. It is what the
trainers act with, minus exploration noise and dropout:

- ``"softmax"``: ``softmax(ℓ)``, the particle environments' soft action vector
  without Gumbel noise (TD3 ``action_mode="discrete"``; the original's
  benchmark mode);
- ``"tanh"``: ``(tanh(ℓ) + 1) / 2`` (TD3 ``action_mode="continuous"``);
- ``"categorical"``: an integer sampled from ``softmax(ℓ)`` (REINFORCE on
  traffic junction; the original benchmark still samples there);
- ``"greedy"``: ``argmax ℓ`` (a deterministic variant for discrete envs).

Models always run with ``train=False`` (dropout off, no gate noise).

Protocol (:func:`evaluate`, defaults in :class:`EvalConfig`): ``num_rounds``
rounds of one episode in each of ``num_envs`` fresh environments (particle
environments: 4 × 200 = 800 episodes of 100 steps). One *sample* is one
(episode, agent) pair; every ``info["benchmark"][team][name]`` quantity is
summed over the steps of the episode:

- cooperative navigation: ``agents/reward`` (the benchmark reward
  ``−min_dist − collisions``, per agent, not team-summed), ``agents/collisions``
  (every colliding pair counted for both agents at every step of contact),
  ``agents/min_dist`` (distance to the nearest landmark), ``agents/occupied``;
- predator-prey: ``predators/captures`` (prey touching that predator, summed
  over steps: a sustained contact counts every step);
- physical deception: ``<team>/success`` (steps with ``|p − g|² ≤ 0.6``) and
  ``<team>/goal_dist``; ``deception`` = mean team success − mean adversary
  success, both as fractions of the episode;
- traffic junction: ``crash_free`` = fraction of episodes without any crash
  (the IC3Net success rate, the original's "Flawless Episodes") and
  ``success_steps`` = mean fraction of steps before the first crash (the
  original's training-log measure).

Every metric is the mean over samples; ``<name>_std`` is the standard deviation
over samples (what the original ``benchmark.py`` printed). With
``EvalConfig.truncate`` the per-step values are also truncated toward zero
before summing, as the code at publication time did (``reward_ep +=
int(rew)``); those metrics carry the suffix ``@int``. Across training seeds,
:func:`aggregate_seeds` gives mean, sample standard deviation and the
Student-t 95 % confidence interval.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs.spaces import Box, Discrete
from sarnet_jax import rollout
from sarnet_jax.models.base import Model, ModelOutput, foreign_kwargs, foreign_states
from sarnet_jax.rollout import EpisodeSums
from sarnet_jax.training.actions import env_action, policy_action
from sarnet_jax.training.config import Config, check_int

#: ``"uniform"`` (Box actions of the particle environments) ignores the network:
#: a uniformly random one-hot soft action each step, the random baseline a
#: trained policy is read against
ACTING_MODES = ("softmax", "tanh", "categorical", "greedy", "uniform")

Tree = Any


# ------------------------------------------------------------------ config
@dataclasses.dataclass(frozen=True)
class EvalConfig(Config):
    """How many episodes, and which variant of the metrics."""

    #: environments run in lockstep per round (the original's ``num_env``)
    num_envs: int = 200
    #: rounds of one episode per environment (800 particle episodes = 4 × 200)
    num_rounds: int = 4
    #: also report the publication-time ``int()``-truncated sums (``@int`` keys)
    truncate: bool = False

    def validate(self) -> None:
        check_int(self.num_envs, "num_envs", owner="EvalConfig")
        check_int(self.num_rounds, "num_rounds", owner="EvalConfig")
        if not isinstance(self.truncate, bool):
            raise ValueError(f"EvalConfig.truncate must be a bool, got {self.truncate!r}")

    @property
    def num_episodes(self) -> int:
        return self.num_envs * self.num_rounds


#: the traffic-junction protocol of the original: 50 environments × 80 episodes
TJ_EVAL = EvalConfig(num_envs=50, num_rounds=80)


# ------------------------------------------------------------------ policy
@dataclasses.dataclass(frozen=True)
class Policy:
    """The acting side of a trained run (static; the parameters are passed
    separately so they can be traced, vmapped over seeds, or restored).

    - ``models[team]``: that team's :class:`~sarnet_jax.models.base.Model`;
    - ``modes[team]``: one of :data:`ACTING_MODES`.
    """

    models: Mapping[str, Model]
    modes: Mapping[str, str]

    def __post_init__(self) -> None:
        if set(self.models) != set(self.modes):
            raise ValueError(f"Policy: models teams {sorted(self.models)} != modes teams {sorted(self.modes)}")
        for team, mode in self.modes.items():
            if mode not in ACTING_MODES:
                raise ValueError(f"Policy.modes[{team!r}] must be one of {ACTING_MODES}, got {mode!r}")

    @property
    def teams(self) -> tuple[str, ...]:
        return tuple(self.models)

    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` unless the policy covers ``env``'s teams with
        modes that fit their action spaces."""
        if set(env.teams) != set(self.models):
            raise ValueError(f"Policy teams {sorted(self.models)} do not match {env.name} teams {list(env.teams)}")
        for team in env.teams:
            space, mode = env.action_space(team), self.modes[team]
            if isinstance(space, Discrete) and mode not in ("categorical", "greedy"):
                raise ValueError(
                    f"Policy.modes[{team!r}]={mode!r} does not fit {env.name}'s Discrete({space.n}) "
                    "actions; use 'categorical' or 'greedy'"
                )
            if isinstance(space, Box) and mode not in ("softmax", "tanh", "uniform"):
                raise ValueError(
                    f"Policy.modes[{team!r}]={mode!r} does not fit {env.name}'s Box actions; use 'softmax' or 'tanh'"
                )

    def initial_carry(self, batch_shape: tuple[int, ...], team_sizes: Mapping[str, int]) -> dict[str, Any]:
        """Zero recurrent state of every team, leaves ``[*batch_shape, n, ...]``."""
        return {t: self.models[t].initial_carry(batch_shape, team_sizes[t]) for t in self.teams}

    def act(
        self,
        params: Mapping[str, Tree],
        carry: Mapping[str, Any],
        obs: Mapping[str, jax.Array],
        alive: Mapping[str, jax.Array],
        key: jax.Array,
    ) -> tuple[dict[str, Any], dict[str, jax.Array], dict[str, ModelOutput]]:
        """One deterministic-network step for every team.

        ``obs[team]: [..., n, obs_dim]``, ``alive[team]: bool[..., n]``.
        Returns ``(carry, env_actions, outputs)``: environment actions
        ``[..., n, A]`` (soft vectors) or ``int32[..., n]`` (discrete)."""
        keys = dict(zip(self.teams, jax.random.split(key, len(self.teams))))
        new_carry, actions, outputs = {}, {}, {}
        for team in self.teams:
            new_carry[team], out = self.models[team].apply(
                params[team],
                carry[team],
                obs[team],
                alive[team],
                None,
                False,
                **foreign_kwargs(foreign_states(self.models, carry, team)),
            )
            actions[team] = logits_to_action(keys[team], out.logits, self.modes[team])
            outputs[team] = out
        return new_carry, actions, outputs


def logits_to_action(key: jax.Array, logits: jax.Array, mode: str) -> jax.Array:
    """Environment action from ``logits: [..., A]`` under acting ``mode`` (no
    exploration noise; ``key`` is used only by ``"categorical"`` and ``"uniform"``)."""
    if mode == "softmax":
        return env_action(policy_action(None, logits, "discrete", explore=False), "discrete")
    if mode == "tanh":
        return env_action(policy_action(None, logits, "continuous", explore=False), "continuous")
    if mode == "categorical":
        return jax.random.categorical(key, logits, axis=-1).astype(jnp.int32)
    if mode == "greedy":
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)
    if mode == "uniform":
        choice = jax.random.randint(key, logits.shape[:-1], 0, logits.shape[-1])
        return jax.nn.one_hot(choice, logits.shape[-1], dtype=jnp.float32)
    raise ValueError(f"unknown acting mode {mode!r}; expected one of {ACTING_MODES}")


def td3_policy(config: Any) -> Policy:
    """The deterministic acting policy of a :class:`~sarnet_jax.algos.td3.TD3Config` run."""
    from sarnet_jax.training.resolve import resolve

    resolved = resolve(config)
    mode = "softmax" if config.action_mode == "discrete" else "tanh"
    return Policy(dict(resolved.models), {t: mode for t in resolved.teams})


def reinforce_policy(config: Any, sample: bool | None = None) -> Policy:
    """The acting policy of a :class:`~sarnet_jax.algos.reinforce.ReinforceConfig`
    run: the model without dropout, actions sampled from ``softmax(ℓ)``
    (``sample=True``) or the argmax (``sample=False``).

    By default (``None``) the traffic junction samples (the original
    benchmark does), and the particle environments follow the config's
    ``eval_greedy``: the argmax is the deterministic policy, as the TD3
    protocol's softmax without Gumbel noise is. Monte-Carlo control
    (``update="mc_control"``) always acts greedily: its logits are action
    values, and the policy they define is their argmax (a softmax of them at
    temperature 1 is neither the learned nor the exploring policy)."""
    from sarnet_jax.training.resolve import resolve

    resolved = resolve(config)
    env = resolved.env
    if getattr(config, "update", None) == "mc_control":
        if sample:
            raise ValueError(
                "reinforce_policy: a Monte-Carlo control run acts greedily on its action values; "
                "sampling softmax(Q) is not its policy"
            )
        sample = False
    elif sample is None:
        sample = is_traffic_junction(env) or not config.eval_greedy
    mode = "categorical" if sample else "greedy"
    return Policy(dict(resolved.models), {t: mode for t in env.teams})


def protocol_env_params(env_params: Any) -> Any:
    """The environment parameters the protocol evaluates a trained policy in:
    an environment with a curriculum (the traffic junction's add rate) at its
    final stage, the setting it was trained toward (its ``epoch`` 0 would be
    the curriculum's easiest stage); any other unchanged."""
    final = getattr(env_params, "final_stage", None)
    return final() if callable(final) else env_params


def is_traffic_junction(env: Any) -> bool:
    """``env`` is the traffic junction (its protocol samples actions and reports successes)."""
    from envs.traffic_junction import TrafficJunction

    return isinstance(env, TrafficJunction)


# ------------------------------------------------------------------ rollouts
def episode_sums(
    env: Any,
    env_params: Any,
    policy: Policy,
    params: Mapping[str, Tree],
    key: jax.Array,
    num_envs: int,
    truncate: bool = False,
) -> EpisodeSums:
    """One episode in each of ``num_envs`` fresh environments
    (:func:`sarnet_jax.rollout.unroll` over the episode length, the reset
    keys split from the first half of ``jax.random.split(key)``, the steps'
    from the second); the completed episodes' sums, leaves ``[E, ...]``.

    Pure and jittable (``env``, ``policy`` static)."""
    key_reset, key_steps = jax.random.split(key)
    carry = rollout.start(
        env,
        env_params,
        key_reset,
        num_envs,
        policy.initial_carry((num_envs,), rollout.team_sizes(env)),
        truncate=truncate,
    )
    steps = int(env_params.max_steps)
    final, _ = rollout.unroll(env, env_params, policy.act, params, carry, key_steps, steps, record=lambda tr: None)
    return final.stats.completed


def run_episodes(
    env: Any,
    env_params: Any,
    policy: Policy,
    params: Mapping[str, Tree],
    key: jax.Array,
    config: EvalConfig = EvalConfig(),
) -> EpisodeSums:
    """``config.num_rounds`` rounds of :func:`episode_sums` (``config.num_envs``
    environments each); leaves of the result are ``[R, E, ...]``.

    Pure and jittable (``env``, ``policy``, ``config`` static)."""
    policy.check_env(env)

    def one_round(_, round_key):
        return None, episode_sums(env, env_params, policy, params, round_key, config.num_envs, config.truncate)

    _, sums = jax.lax.scan(one_round, None, jax.random.split(key, config.num_rounds))
    return sums


def protocol_metrics(sums: EpisodeSums, episode_len: int) -> dict[str, jax.Array]:
    """Scalar metrics from :func:`run_episodes`' sums (see module docstring).

    Means and standard deviations over (episode, agent) samples."""
    out: dict[str, jax.Array] = {}

    def add(name: str, samples: jax.Array) -> None:
        out[name] = jnp.mean(samples)
        out[f"{name}_std"] = jnp.std(samples)

    for team, per_key in sums.benchmark.items():
        for name, v in per_key.items():
            add(f"{team}/{name}", v)
    for team, per_key in sums.benchmark_int.items():
        for name, v in per_key.items():
            add(f"{team}/{name}@int", v)
    for team, r in sums.returns.items():
        out[f"return/{team}"] = jnp.mean(jnp.sum(r, -1))  # team-summed episode return
    if sums.success is not None:
        out["crash_free"] = jnp.mean(sums.success)
        out["success_steps"] = jnp.mean(sums.success_steps) / episode_len
    bench = sums.benchmark
    if all(t in bench and "success" in bench[t] for t in ("agents", "adversaries")):
        frac = lambda t: jnp.mean(bench[t]["success"]) / episode_len
        out["deception"] = frac("agents") - frac("adversaries")
    return out


def evaluate(
    env: Any,
    env_params: Any,
    policy: Policy,
    params: Mapping[str, Tree],
    key: jax.Array,
    config: EvalConfig = EvalConfig(),
) -> dict[str, jax.Array]:
    """The protocol's scalar metrics for one set of trained parameters.

    Jittable; ``jax.vmap`` over ``(params, key)`` evaluates stacked seeds."""
    sums = run_episodes(env, env_params, policy, params, key, config)
    return protocol_metrics(sums, int(env_params.max_steps))


def make_evaluate(env: Any, env_params: Any, policy: Policy, config: EvalConfig = EvalConfig(), *, seeds: bool = False):
    """A jitted ``(params, key) -> metrics``; with ``seeds=True`` it is vmapped
    over a leading seed axis of both ``params`` and ``key``."""
    fn = lambda p, k: evaluate(env, env_params, policy, p, k, config)
    return jax.jit(jax.vmap(fn) if seeds else fn)


# ------------------------------------------------------------ one episode
@struct.dataclass
class Trajectory:
    """One recorded episode of one environment (for rendering and analysis).

    - ``states``: the env state before each step, leaves ``[T, ...]``, plus
      ``final_state`` after the last step (before any auto-reset);
    - ``obs[team]: [T, n, obs_dim]``, ``actions[team]``, ``rewards[team]: [T, n]``,
      ``alive[team]: bool[T, n]``;
    - ``attention[team]: [T, n, n]`` receiver × sender weights (zeros for
      models without attention), ``has_attention[team]`` bool scalar.
    """

    states: Any
    final_state: Any
    obs: dict[str, jax.Array]
    actions: dict[str, jax.Array]
    rewards: dict[str, jax.Array]
    alive: dict[str, jax.Array]
    attention: dict[str, jax.Array]


def record_episode(env: Any, env_params: Any, policy: Policy, params: Mapping[str, Tree], key: jax.Array) -> Trajectory:
    """Run and record one episode (batch of one, unbatched outputs).

    Jittable (``env``, ``policy`` static)."""
    policy.check_env(env)
    sizes = rollout.team_sizes(env)
    key_reset, key_steps = jax.random.split(key)
    obs, state = env.reset(key_reset, env_params)

    def body(c, k):
        obs, state, carry = c
        key_act, key_env = jax.random.split(k)
        alive = env.alive(state)
        carry, actions, outputs = policy.act(params, carry, obs, alive, key_act)
        next_obs, next_state, rewards, _, _, info = env.step_env(key_env, state, actions, env_params)
        att = {
            t: outputs[t].attention if outputs[t].attention is not None else jnp.zeros((sizes[t], sizes[t]))
            for t in policy.teams
        }
        rec = dict(state=state, obs=obs, actions=actions, rewards=rewards, alive=alive, attention=att)
        return (next_obs, next_state, carry), rec

    carry0 = policy.initial_carry((), sizes)
    (_, final_state, _), rec = jax.lax.scan(
        body, (obs, state, carry0), jax.random.split(key_steps, int(env_params.max_steps))
    )
    return Trajectory(
        states=rec["state"],
        final_state=final_state,
        obs=rec["obs"],
        actions=rec["actions"],
        rewards=rec["rewards"],
        alive=rec["alive"],
        attention=rec["attention"],
    )


def has_attention(policy: Policy, team: str) -> bool:
    """Whether ``team``'s model reports attention (SARNet, TarMAC)."""
    return policy.models[team].name in ("sarnet", "tarmac")


__all__ = [
    "ACTING_MODES",
    "TJ_EVAL",
    "EpisodeSums",
    "EvalConfig",
    "Policy",
    "Trajectory",
    "episode_sums",
    "evaluate",
    "has_attention",
    "is_traffic_junction",
    "logits_to_action",
    "make_evaluate",
    "protocol_env_params",
    "protocol_metrics",
    "record_episode",
    "reinforce_policy",
    "run_episodes",
]
