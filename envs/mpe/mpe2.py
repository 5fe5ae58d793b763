"""mpe2-compatible scenarios: ``simple_spread``, ``simple_tag``, ``simple_adversary``.

These follow Farama's mpe2 (1.1.1) ``*_v3`` environments: the same keyword
arguments (``N``/``num_good``/``num_adversaries``/``num_obstacles``,
``local_ratio``, ``max_cycles``, ``continuous_actions``), observations, rewards
and the "pettingzoo" integration order (position with the old velocity first).
Actions are ``Discrete(5)`` indices by default (0 no-op, 1 -x, 2 +x, 3 -y, 4 +y)
or, with ``continuous_actions=True``, ``Box(0, 1, (5,))`` vectors decoded as
``(a2 - a1, a4 - a3) * accel``. Agents are silent, so the communication slots
mpe2 keeps in the spread observation are zeros.

Teams (mpe2 agent names in brackets), always in mpe2's world order:

- ``simple_spread``: ``"agents"`` (``agent_i``);
- ``simple_tag``: ``"predators"`` (``adversary_i``), ``"prey"`` (``agent_i``);
- ``simple_adversary``: ``"adversaries"`` (``adversary_0``, does not know the
  goal), ``"agents"`` (``agent_i``, know the goal).

Not implemented (a clear error if set to a non-default value): mpe2's
``curriculum``, ``terminate_on_success`` and the ``num_*_neighbors`` partial
observability. ``render_mode``, ``dynamic_rescaling`` and ``benchmark_data``
only affect rendering/info in mpe2 and are accepted and ignored.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.mpe import core
from envs.mpe.core import MPEEnv, MPEParams, MPEState
from envs.mpe.sarnet import boundary_penalty

_IGNORED = ("render_mode", "dynamic_rescaling", "benchmark_data")
_UNSUPPORTED_DEFAULTS = {
    "curriculum": False,
    "terminate_on_success": False,
    "num_agent_neighbors": None,
    "num_landmark_neighbors": None,
}


def _check_extra_kwargs(name: str, extra: dict[str, Any], allowed: tuple[str, ...]) -> None:
    for k, v in extra.items():
        if k in _IGNORED:
            continue
        if k in _UNSUPPORTED_DEFAULTS and k in allowed:
            if v != _UNSUPPORTED_DEFAULTS[k]:
                raise ValueError(
                    f"{name}: mpe2's {k}={v!r} is not implemented; only the default "
                    f"{_UNSUPPORTED_DEFAULTS[k]!r} is supported"
                )
            continue
        raise TypeError(
            f"{name}: unexpected keyword argument {k!r}; mpe2 keyword arguments are "
            f"{sorted(set(allowed) | set(_IGNORED))}"
        )


def _others_index(n: int) -> np.ndarray:
    """``[n, n-1]``: for each agent, every other agent in index order."""
    return np.stack([np.delete(np.arange(n), i) for i in range(n)])


def _full_view(state: MPEState, n: int, others: np.ndarray) -> tuple[jax.Array, jax.Array]:
    """mpe2's full observability: every landmark relative (``[n, 2L]``) and every
    other agent relative in index order (``[n, 2(n-1)]``)."""
    p = state.p_pos[:n]
    lm = (state.p_pos[None, n:] - p[:, None]).reshape(n, -1)
    return lm, (p[others] - p[:, None, :]).reshape(n, -1)


# ================================================================ simple_spread
@struct.dataclass
class SimpleSpreadParams(MPEParams):
    """``MPEParams`` plus ``local_ratio``: reward = ``(1 - local_ratio) * global +
    local_ratio * local`` (mpe2's weighting)."""

    local_ratio: float = 0.5


class SimpleSpread(MPEEnv):
    """mpe2 ``simple_spread_v3``: N agents (radius 0.15) cover N landmarks (0.05).

    Observation ``float32[4 + 2N + 4(N-1)]``: ``[v, p, every landmark relative
    (index order), every other agent relative (index order), comm zeros 2(N-1)]``.

    Reward of agent ``i``: ``(1 - local_ratio) * G + local_ratio * l_i`` with the
    global ``G = -sum_l min_j |p_j - p_l|`` and ``l_i = -#{j != i : |p_i - p_j| < r_i + r_j}``.

    ``info["benchmark"]["agents"]`` (``float32[N]``): ``collisions`` (the count in
    ``l_i``), ``landmark_dist_sum`` (``-G``, same for all agents) and
    ``occupied_landmarks`` (landmarks with an agent closer than 0.1), as mpe2's
    ``benchmark_data``.
    """

    name = "simple_spread"

    def __init__(self, N: int = 3, continuous_actions: bool = False) -> None:  # noqa: N803 (mpe2 name)
        if not isinstance(N, int) or N < 2:
            raise ValueError(f"{self.name}: N must be an int >= 2, got {N!r}")
        self._setup(
            teams=("agents",),
            team_sizes=(N,),
            num_landmarks=N,
            obs_dims=(4 + 2 * N + 4 * (N - 1),),
            agent_collide=np.ones(N, bool),
            landmark_collide=np.zeros(N, bool),
            integration="pettingzoo",
            action_sign="pettingzoo",
            discrete=not continuous_actions,
            has_goal=False,
        )
        self._others = _others_index(N)
        self._self = np.eye(N, dtype=bool)

    def make_params(self, local_ratio: float = 0.5, max_cycles: int = 25) -> SimpleSpreadParams:
        if not 0.0 <= local_ratio <= 1.0:
            raise ValueError(f"{self.name}: local_ratio must be in [0, 1], got {local_ratio!r}")
        n = self.total_agents
        return SimpleSpreadParams(
            max_steps=max_cycles,
            local_ratio=local_ratio,
            **core.physics_arrays(np.full(n, 0.15), np.full(n, 0.05), np.full(n, 5.0), np.full(n, np.inf)),
        )

    def observe(self, state: MPEState, params: MPEParams) -> dict[str, jax.Array]:
        n = self.total_agents
        p = state.p_pos[:n]
        lm, others = _full_view(state, n, self._others)
        comm = jnp.zeros((n, 2 * (n - 1)), jnp.float32)
        return {"agents": jnp.concatenate([state.p_vel[:n], p, lm, others, comm], axis=-1)}

    def rewards_and_benchmark(self, state: MPEState, params: SimpleSpreadParams):
        n = self.total_agents
        p = state.p_pos[:n]
        d_l = core.dist_xy(*core.rel_xy(p, state.p_pos[n:]))  # [N, L]
        nearest = jnp.min(d_l, axis=0)  # per landmark
        glob = -jnp.sum(nearest)
        r = params.size[:n]
        touching = (core.dist_xy(*core.rel_xy(p, p)) < r[:, None] + r[None, :]) & ~self._self
        collisions = jnp.sum(touching, axis=-1).astype(jnp.float32)
        reward = (1.0 - params.local_ratio) * glob + params.local_ratio * -collisions
        bench = {
            "collisions": collisions,
            "landmark_dist_sum": jnp.full((n,), -glob),
            "occupied_landmarks": jnp.full((n,), jnp.sum(nearest < 0.1).astype(jnp.float32)),
        }
        return {"agents": reward}, {"agents": bench}


def make_simple_spread(
    N: int = 3,  # noqa: N803
    local_ratio: float = 0.5,
    max_cycles: int = 25,
    continuous_actions: bool = False,
    **kwargs: Any,
) -> tuple[SimpleSpread, SimpleSpreadParams]:
    _check_extra_kwargs("simple_spread", kwargs, tuple(_UNSUPPORTED_DEFAULTS))
    env = SimpleSpread(N, continuous_actions=continuous_actions)
    return env, env.make_params(local_ratio=local_ratio, max_cycles=max_cycles)


# ================================================================== simple_tag
@struct.dataclass
class SimpleTagParams(MPEParams):
    """``MPEParams`` plus ``capture_reward`` (10 in mpe2)."""

    capture_reward: float = 10.0


class SimpleTag(MPEEnv):
    """mpe2 ``simple_tag_v3``: predators (radius 0.075, accel 3, max speed 1.0)
    chase prey (0.05, 4, 1.3) among obstacles (0.2, reset in ``U(-0.9, 0.9)^2``).

    Observation: ``[v, p, every obstacle relative, every other agent relative
    (index order), velocities of the other prey (index order)]``: ``4 + 2L +
    2(N-1) + 2 num_good`` for predators, ``... + 2 (num_good - 1)`` for prey.

    Rewards: every predator gets ``capture_reward`` per touching predator–prey
    pair (team total); prey ``k`` gets ``-capture_reward * #(predators touching k)
    - sum_d boundary_penalty(|p_kd|)``.

    ``info["benchmark"]``: ``{"predators": {"captures": prey touching this
    predator}, "prey": {"captures": zeros}}`` as mpe2's ``benchmark_data``.
    """

    name = "simple_tag"

    def __init__(
        self, num_good: int = 1, num_adversaries: int = 3, num_obstacles: int = 2, continuous_actions: bool = False
    ) -> None:
        for arg, v, lo in (
            ("num_good", num_good, 1),
            ("num_adversaries", num_adversaries, 1),
            ("num_obstacles", num_obstacles, 0),
        ):
            if not isinstance(v, int) or v < lo:
                raise ValueError(f"{self.name}: {arg} must be an int >= {lo}, got {v!r}")
        n = num_good + num_adversaries
        base = 4 + 2 * num_obstacles + 2 * (n - 1)
        self._setup(
            teams=("predators", "prey"),
            team_sizes=(num_adversaries, num_good),
            num_landmarks=num_obstacles,
            obs_dims=(base + 2 * num_good, base + 2 * (num_good - 1)),
            agent_collide=np.ones(n, bool),
            landmark_collide=np.ones(num_obstacles, bool),
            integration="pettingzoo",
            action_sign="pettingzoo",
            discrete=not continuous_actions,
            has_goal=False,
        )
        self._others = _others_index(n)
        is_prey = np.arange(n) >= num_adversaries
        # for each agent, the other prey in index order (their velocities are observed)
        self._other_prey = [np.array([j for j in range(n) if is_prey[j] and j != i], int) for i in range(n)]

    def make_params(self, max_cycles: int = 25) -> SimpleTagParams:
        p, q = self._team_sizes["predators"], self._team_sizes["prey"]
        return SimpleTagParams(
            max_steps=max_cycles,
            landmark_spawn=0.9,
            **core.physics_arrays(
                np.array([0.075] * p + [0.05] * q),
                np.full(self.n_landmarks, 0.2),
                np.array([3.0] * p + [4.0] * q),
                np.array([1.0] * p + [1.3] * q),
            ),
        )

    def observe(self, state: MPEState, params: MPEParams) -> dict[str, jax.Array]:
        n = self.total_agents
        p, v = state.p_pos[:n], state.p_vel[:n]
        lm, others = _full_view(state, n, self._others)
        base = jnp.concatenate([v, p, lm, others], axis=-1)
        out = {}
        for team, sl in self.team_slices.items():
            idx = np.stack([self._other_prey[i] for i in range(sl.start, sl.stop)])  # [n_team, k]
            vel = v[idx].reshape(idx.shape[0], -1)
            out[team] = jnp.concatenate([base[sl], vel], axis=-1)
        return out

    def rewards_and_benchmark(self, state: MPEState, params: SimpleTagParams):
        sp, sq = self.team_slices["predators"], self.team_slices["prey"]
        d = core.dist_xy(*core.rel_xy(state.p_pos[sp], state.p_pos[sq]))
        touch = (d < params.size[sp][:, None] + params.size[sq][None, :]).astype(jnp.float32)
        captures = jnp.sum(touch, axis=1)
        pred = jnp.full_like(captures, params.capture_reward * jnp.sum(touch))
        prey = -params.capture_reward * jnp.sum(touch, axis=0) - jnp.sum(
            boundary_penalty(jnp.abs(state.p_pos[sq])), axis=-1
        )
        bench = {"predators": {"captures": captures}, "prey": {"captures": jnp.zeros_like(prey)}}
        return {"predators": pred, "prey": prey}, bench


def make_simple_tag(
    num_good: int = 1,
    num_adversaries: int = 3,
    num_obstacles: int = 2,
    max_cycles: int = 25,
    continuous_actions: bool = False,
    **kwargs: Any,
) -> tuple[SimpleTag, SimpleTagParams]:
    _check_extra_kwargs("simple_tag", kwargs, tuple(_UNSUPPORTED_DEFAULTS))
    env = SimpleTag(num_good, num_adversaries, num_obstacles, continuous_actions=continuous_actions)
    return env, env.make_params(max_cycles=max_cycles)


# ============================================================ simple_adversary
class SimpleAdversary(MPEEnv):
    """mpe2 ``simple_adversary_v3``: one adversary and ``N`` good agents (all
    radius 0.15, no collisions) near ``N`` landmarks (0.08); the goal landmark is
    drawn uniformly at reset and known to the good agents only.

    Observations: ``"agents"``: ``[g - p, every landmark relative, every other
    agent relative (index order)]`` (``2 + 2N + 2N``); ``"adversaries"``: the
    same without the goal (``2N + 2N``).

    Rewards: the adversary gets ``-|p_a - g|``; every good agent gets
    ``sum_adversaries |p_a - g| - min_good |p_i - g|``.

    ``info["benchmark"][team]["goal_dist"]``: ``|p - g|`` per agent.
    """

    name = "simple_adversary"

    def __init__(self, N: int = 2, continuous_actions: bool = False) -> None:  # noqa: N803
        if not isinstance(N, int) or N < 1:
            raise ValueError(f"{self.name}: N must be an int >= 1, got {N!r}")
        n = N + 1
        self._setup(
            teams=("adversaries", "agents"),
            team_sizes=(1, N),
            num_landmarks=N,
            obs_dims=(4 * N, 2 + 4 * N),
            agent_collide=np.zeros(n, bool),
            landmark_collide=np.zeros(N, bool),
            integration="pettingzoo",
            action_sign="pettingzoo",
            discrete=not continuous_actions,
            has_goal=True,
        )
        self._others = _others_index(n)

    def make_params(self, max_cycles: int = 25) -> MPEParams:
        n = self.total_agents
        return MPEParams(
            max_steps=max_cycles,
            **core.physics_arrays(
                np.full(n, 0.15), np.full(self.n_landmarks, 0.08), np.full(n, 5.0), np.full(n, np.inf)
            ),
        )

    def observe(self, state: MPEState, params: MPEParams) -> dict[str, jax.Array]:
        n = self.total_agents
        p = state.p_pos[:n]
        lm, others = _full_view(state, n, self._others)
        base = jnp.concatenate([lm, others], axis=-1)
        sa, sg = self.team_slices["adversaries"], self.team_slices["agents"]
        goal_rel = state.p_pos[n + state.goal][None] - p[sg]
        return {"adversaries": base[sa], "agents": jnp.concatenate([goal_rel, base[sg]], axis=-1)}

    def rewards_and_benchmark(self, state: MPEState, params: MPEParams):
        n = self.total_agents
        sa, sg = self.team_slices["adversaries"], self.team_slices["agents"]
        rel = state.p_pos[:n] - state.p_pos[n + state.goal][None]
        dist = core.dist_xy(rel[:, 0], rel[:, 1])
        good = jnp.sum(dist[sa]) - jnp.min(dist[sg])
        rewards = {"adversaries": -dist[sa], "agents": jnp.full((self.num_agents("agents"),), good)}
        bench = {t: {"goal_dist": dist[s]} for t, s in self.team_slices.items()}
        return rewards, bench


def make_simple_adversary(
    N: int = 2,  # noqa: N803
    max_cycles: int = 25,
    continuous_actions: bool = False,
    **kwargs: Any,
) -> tuple[SimpleAdversary, MPEParams]:
    _check_extra_kwargs("simple_adversary", kwargs, ("num_agent_neighbors", "num_landmark_neighbors"))
    env = SimpleAdversary(N, continuous_actions=continuous_actions)
    return env, env.make_params(max_cycles=max_cycles)
