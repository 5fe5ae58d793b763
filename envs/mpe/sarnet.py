"""The SARNet particle scenarios, as the original code (caslab-vt/SARNet) behaves.

- ``CooperativeNavigation`` (original ``simple_spread_{3,6,10,20}``),
- ``PredatorPrey`` (original ``simple_tag_{3,6,12,15}``),
- ``PhysicalDeception`` (original ``simple_adversary_{4,6,12}``).

All use the "openai" integration order and action sign: actions are float
``[n_team, 5]`` soft vectors (``Box(0, 1, (5,))``) and the force is
``(a1 - a2, a3 - a4) * accel``. Rewards are individual (no team sharing is applied
by the environment) and float32 ``[n_team]``.

Partial observability is a fixed count of nearest entities, not a radius. Where
the original lists "the k nearest" landmarks or agents, it writes the chosen set
in **entity index order**, not distance order; this is reproduced. Predator-prey
and deception build their "adv"/"good" agent lists with the original ``if/elif``
(see ``core.adv_good_lists``); ``original_obs=False`` selects the corrected
reading in which the "good" slots hold only agents of the other kind.
"""

from __future__ import annotations

import numbers
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.mpe import core
from envs.mpe.core import MPEEnv, MPEParams, MPEState


# ======================================================= cooperative navigation
@struct.dataclass
class CooperativeNavigationParams(MPEParams):
    """``MPEParams`` plus the reward constants of cooperative navigation.

    - ``occupancy_dist``: an agent is "on" a landmark when its nearest-landmark
      distance is ``< occupancy_dist``; otherwise its reward has a −1 penalty.
      Publication time (``occupancy="paper"``): ``r_agent + r_landmark``; the
      repository's later HEAD (``occupancy="head"``): ``r_agent - r_landmark``.
    - ``benchmark_occupied_dist``: the benchmark's hard-coded 0.1 for ``occupied``.
    - ``occupancy_penalty``: the weight of the off-landmark term (1 in the
      original). On a landmark it exactly offsets one collision, so two agents
      crowding one landmark score the same as an agent alone just off it; 0 trains
      on the benchmark reward ``-m_i - c_i`` itself (a deviation, see
      :func:`make_cooperative_navigation`).
    - ``coverage_weight``: the weight of a shared coverage term (0 in the
      original): every agent's training reward also has
      ``-w · mean_l min_j d(j, l)``, the mean over landmarks of the distance of
      the nearest agent (the mpe2 ``simple_spread`` reward, averaged). With it,
      three agents around two landmarks pay for the third one left empty.
    """

    occupancy_dist: float = 0.2
    benchmark_occupied_dist: float = 0.1
    occupancy_penalty: float = 1.0
    coverage_weight: float = 0.0


#: num_agents -> (landmarks observed, other agents observed), from the original scenarios
CN_VISION = {3: (2, 2), 6: (4, 3), 10: (4, 3), 20: (4, 4)}


def cn_sizes(num_agents: int) -> tuple[float, float]:
    """Agent and landmark radii (float64, as the original computes them):
    ``0.15 / (N / 3)`` and ``0.05 / (N / 3)`` for ``N < 6`` (the CN3 rule),
    ``0.15 / (N / 6)`` and ``0.05 / (N / 6)`` otherwise."""
    base = 3 if num_agents < 6 else 6
    return 0.15 / (num_agents / base), 0.05 / (num_agents / base)


class CooperativeNavigation(MPEEnv):
    """N agents cover N landmarks while avoiding each other (one team ``"agents"``).

    Observation of agent ``i``, ``float32[4 + 2 k_l + 2 k_a]``:
    ``[v_i (2), p_i (2), p_l - p_i for the k_l nearest landmarks (index order),
    p_j - p_i for the k_a nearest other agents (index order)]``.

    Reward of agent ``i``: ``-m_i - w·1[m_i >= occupancy_dist] - c_i`` (``w`` =
    ``occupancy_penalty``, 1 in the original) with
    ``m_i = min_l |p_i - p_l|`` and ``c_i = #{j != i : |p_i - p_j| < r_i + r_j}``.

    ``info["benchmark"]["agents"]`` (each ``float32[N]``, this step):

    - ``reward``: the benchmark reward ``-m_i - c_i`` (no occupancy term);
    - ``collisions``: ``c_i``;
    - ``min_dist``: ``m_i``, the distance to the nearest landmark (the original
      CN3 benchmark reports 0 here by a bug; this reports the true value);
    - ``occupied``: ``1[m_i < benchmark_occupied_dist]`` (0.1 for every N).
    """

    name = "cooperative_navigation"

    def __init__(
        self,
        num_agents: int = 6,
        *,
        num_landmarks_observed: int | None = None,
        num_agents_observed: int | None = None,
        discrete_actions: bool = False,
    ) -> None:
        if not isinstance(num_agents, int) or num_agents < 2:
            raise ValueError(f"{self.name}: num_agents must be an int >= 2, got {num_agents!r}")
        if num_agents in CN_VISION:
            k_l, k_a = CN_VISION[num_agents]
            k_l = k_l if num_landmarks_observed is None else num_landmarks_observed
            k_a = k_a if num_agents_observed is None else num_agents_observed
        elif num_landmarks_observed is None or num_agents_observed is None:
            raise ValueError(
                f"{self.name}: num_agents={num_agents} is not one of the original sizes "
                f"{sorted(CN_VISION)}; pass num_landmarks_observed and num_agents_observed "
                "explicitly for other sizes"
            )
        else:
            k_l, k_a = num_landmarks_observed, num_agents_observed
        if not 1 <= k_l <= num_agents or not 1 <= k_a <= num_agents - 1:
            raise ValueError(
                f"{self.name}: expected 1 <= num_landmarks_observed <= {num_agents} and "
                f"1 <= num_agents_observed <= {num_agents - 1}, got {k_l} and {k_a}"
            )
        self.k_landmarks, self.k_agents = int(k_l), int(k_a)
        self._setup(
            teams=("agents",),
            team_sizes=(num_agents,),
            num_landmarks=num_agents,
            obs_dims=(4 + 2 * k_l + 2 * k_a,),
            agent_collide=np.ones(num_agents, bool),
            landmark_collide=np.zeros(num_agents, bool),
            integration="openai",
            action_sign="openai",
            discrete=bool(discrete_actions),
            has_goal=False,
        )
        self._self = np.eye(num_agents, dtype=bool)

    def make_params(
        self,
        occupancy: str = "paper",
        max_steps: int = 100,
        occupancy_penalty: float = 1.0,
        coverage_weight: float = 0.0,
    ) -> CooperativeNavigationParams:
        """Default params; ``occupancy`` is ``"paper"`` (``r_a + r_l``) or ``"head"`` (``r_a - r_l``)."""
        core.check_choice(self.name, "occupancy", occupancy, ("paper", "head"))
        n = self.total_agents
        r_a, r_l = cn_sizes(n)
        occ = r_a + r_l if occupancy == "paper" else r_a - r_l
        return CooperativeNavigationParams(
            max_steps=max_steps,
            occupancy_dist=occ,
            occupancy_penalty=occupancy_penalty,
            coverage_weight=coverage_weight,
            **core.physics_arrays(np.full(n, r_a), np.full(n, r_l), np.full(n, 5.0), np.full(n, np.inf)),
        )

    def _geometry(self, state: MPEState) -> tuple[jax.Array, ...]:
        """Landmark and agent offsets ``(dx, dy)`` and distances, all ``[N, L]`` / ``[N, N]``."""
        n = self.total_agents
        p = state.p_pos[:n]
        lx, ly = core.rel_xy(p, state.p_pos[n:])
        ax, ay = core.rel_xy(p, p)
        return lx, ly, core.dist_xy(lx, ly), ax, ay, core.dist_xy(ax, ay)

    def observe(self, state: MPEState, params: MPEParams) -> dict[str, jax.Array]:
        n = self.total_agents
        lx, ly, d_l, ax, ay, d_a = self._geometry(state)
        d_a = jnp.where(self._self, jnp.inf, d_a)
        lm = core.gather_slots(core.nearest_index_order(d_l, self.k_landmarks), lx, ly)
        ag = core.gather_slots(core.nearest_index_order(d_a, self.k_agents), ax, ay)
        return {"agents": jnp.concatenate([state.p_vel[:n], state.p_pos[:n], lm, ag], axis=-1)}

    def rewards_and_benchmark(self, state: MPEState, params: CooperativeNavigationParams):
        n = self.total_agents
        *_, d_l, _, _, d_a = self._geometry(state)
        r = params.size[:n]
        min_dist = jnp.min(d_l, axis=-1)
        touching = (d_a < r[:, None] + r[None, :]) & ~self._self
        collisions = jnp.sum(touching, axis=-1).astype(jnp.float32)
        not_on = (min_dist >= params.occupancy_dist).astype(jnp.float32)
        coverage = jnp.mean(jnp.min(d_l, axis=0))  # mean over landmarks of the nearest agent's distance
        reward = -min_dist - params.occupancy_penalty * not_on - collisions - params.coverage_weight * coverage
        bench = {
            "reward": -min_dist - collisions,
            "collisions": collisions,
            "min_dist": min_dist,
            "occupied": (min_dist < params.benchmark_occupied_dist).astype(jnp.float32),
        }
        return {"agents": reward}, {"agents": bench}


def reward_weight(scenario: str, name: str, value: Any) -> float:
    """``value`` as a training-reward weight: a finite real number >= 0 (not a
    bool), else a ``ValueError`` naming ``scenario`` and ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) < float("inf"):
        raise ValueError(f"{scenario}: {name} must be a finite number >= 0, got {value!r}")
    return float(value)


def make_cooperative_navigation(
    num_agents: int = 6,
    occupancy: str = "paper",
    max_steps: int = 100,
    num_landmarks_observed: int | None = None,
    num_agents_observed: int | None = None,
    discrete_actions: bool = False,
    occupancy_penalty: float = 1.0,
    coverage_weight: float = 0.0,
) -> tuple[CooperativeNavigation, CooperativeNavigationParams]:
    """Cooperative navigation and its params. ``discrete_actions=True`` gives the
    same world with ``Discrete(5)`` actions for on-policy trainers: index ``k``
    is the original MPE's discrete input (0 no-op, 1 −x, 2 +x, 3 −y, 4 +y, see
    :func:`envs.mpe.core.decode_actions`), i.e. the same force as a one-hot soft
    vector with the direction pairs swapped; observations, rewards and the
    benchmark are unchanged.

    ``occupancy_penalty`` (1: the original) weights the training reward's
    off-landmark term; 0 trains on the benchmark reward, where crowding a
    landmark costs its collisions (with weight 1 the occupancy bonus pays for
    them). ``coverage_weight`` (0: the original) adds the shared coverage term
    ``-w · mean_l min_j d(j, l)`` to every agent's training reward: the
    individual reward asks each agent only to be near *some* landmark, so
    agents settle around the landmarks nearest to them and leave a far one
    uncovered (with the partial view, once none of them sees it). The
    benchmark, and so every evaluation metric, is unchanged."""
    if not isinstance(discrete_actions, bool):
        raise ValueError(f"cooperative_navigation: discrete_actions must be a bool, got {discrete_actions!r}")
    occupancy_penalty = reward_weight("cooperative_navigation", "occupancy_penalty", occupancy_penalty)
    coverage_weight = reward_weight("cooperative_navigation", "coverage_weight", coverage_weight)
    env = CooperativeNavigation(
        num_agents,
        num_landmarks_observed=num_landmarks_observed,
        num_agents_observed=num_agents_observed,
        discrete_actions=discrete_actions,
    )
    return env, env.make_params(
        occupancy=occupancy,
        max_steps=max_steps,
        occupancy_penalty=occupancy_penalty,
        coverage_weight=coverage_weight,
    )


# ================================================================ predator-prey
@struct.dataclass
class PredatorPreyParams(MPEParams):
    """``MPEParams`` plus predator-prey reward constants.

    - ``capture_reward``: +this per prey touching a predator (predators), −this
      per predator touching a prey (prey).
    - ``shared_capture_reward``: 1.0 gives every predator the team total
      (+10 per touching predator–prey pair, as the original 3-vs-1 scenario);
      0.0 gives each predator only the prey touching it (6/12/15-predator ones).
    - ``distance_shaping``: 0.0 (the original). A weight ``w > 0`` adds
      ``-w · min_k |p_i - p_k|`` (predator ``i``'s distance to its nearest prey)
      to predator ``i``'s reward, or every predator the team's sum of those
      terms under ``shared_capture_reward``: upstream MPE's ``shape`` option of
      ``simple_tag`` (weight 0.1, off there and in SARNet's code). A training
      reward only: the benchmark (captures) and the prey's reward are unchanged.
    """

    capture_reward: float = 10.0
    shared_capture_reward: float = 0.0
    distance_shaping: float = 0.0


#: (predators, prey) -> landmarks, landmarks/adv/good observed, shared reward, radii
PP_CONFIGS = {
    (3, 1): dict(landmarks=2, k_l=1, k_adv=1, k_good=1, shared=True, sizes=(0.075, 0.05)),
    (6, 2): dict(landmarks=2, k_l=1, k_adv=3, k_good=1, shared=False, sizes=(0.075, 0.05)),
    (12, 4): dict(
        landmarks=4,
        k_l=2,
        k_adv=3,
        k_good=3,
        shared=False,
        sizes=(0.056249999999999994, 0.037500000000000006),
    ),
    (15, 5): dict(landmarks=4, k_l=2, k_adv=2, k_good=2, shared=False, sizes=(0.04875, 0.0325)),
}


def boundary_penalty(x: jax.Array) -> jax.Array:
    """The prey's soft arena wall per coordinate magnitude ``x = |p_d|``:
    0 below 0.9, ``10 (x - 0.9)`` below 1, then ``min(exp(2x - 2), 10)``."""
    return jnp.where(x < 0.9, 0.0, jnp.where(x < 1.0, (x - 0.9) * 10.0, jnp.minimum(jnp.exp(2.0 * x - 2.0), 10.0)))


class PredatorPrey(MPEEnv):
    """Predators (team ``"predators"``, the original ``adversary=True`` agents,
    first in world order) chase prey (``"prey"``) among obstacle landmarks
    (radius 0.2, collide, reset in ``U(-0.9, 0.9)^2``).

    Predators: accel 3, max speed 1.0; prey: accel 4, max speed 1.3. Everything
    collides. A capture does not remove the prey.

    Observation (both teams), ``float32[4 + 2 (k_l + k_adv + 2 k_good)]``:
    ``[v, p, k_l nearest landmarks (relative, index order), "adv" list (relative,
    distance order), "good" list (relative, distance order), "good" list's
    absolute velocities]`` with the lists of ``core.adv_good_lists``.

    Rewards: predator ``i`` gets ``capture_reward * captures_i`` (or the team total
    of touching pairs when ``shared_capture_reward``); prey ``k`` gets
    ``-capture_reward * #(predators touching k) - sum_d boundary_penalty(|p_kd|)``.
    Touching means ``|p_a - p_b| < r_a + r_b``.

    ``info["benchmark"]``: ``{"predators": {"captures": float32[P]}`` (prey
    touching this predator this step), ``"prey": {"captures": zeros[Q]}}`` (the
    original reports 0 for prey).
    """

    name = "predator_prey"

    def __init__(self, num_predators: int = 3, num_prey: int = 1, *, original_obs: bool = True) -> None:
        cfg = core.lookup_config(self.name, "(num_predators, num_prey)", (num_predators, num_prey), PP_CONFIGS)
        self.config = cfg
        self.original_obs = bool(original_obs)
        self.k_landmarks, self.k_adv, self.k_good = cfg["k_l"], cfg["k_adv"], cfg["k_good"]
        n = num_predators + num_prey
        obs_dim = 4 + 2 * (self.k_landmarks + self.k_adv + 2 * self.k_good)
        self._setup(
            teams=("predators", "prey"),
            team_sizes=(num_predators, num_prey),
            num_landmarks=cfg["landmarks"],
            obs_dims=(obs_dim, obs_dim),
            agent_collide=np.ones(n, bool),
            landmark_collide=np.ones(cfg["landmarks"], bool),
            integration="openai",
            action_sign="openai",
            discrete=False,
            has_goal=False,
        )
        self._is_adv = np.arange(n) < num_predators
        self._not_self = ~np.eye(n, dtype=bool)

    def make_params(self, max_steps: int = 100, distance_shaping: float = 0.0) -> PredatorPreyParams:
        p, q = self._team_sizes["predators"], self._team_sizes["prey"]
        r_pred, r_prey = self.config["sizes"]
        return PredatorPreyParams(
            max_steps=max_steps,
            landmark_spawn=0.9,
            shared_capture_reward=float(self.config["shared"]),
            distance_shaping=float(distance_shaping),
            **core.physics_arrays(
                np.array([r_pred] * p + [r_prey] * q),
                np.full(self.n_landmarks, 0.2),
                np.array([3.0] * p + [4.0] * q),
                np.array([1.0] * p + [1.3] * q),
            ),
        )

    def observe(self, state: MPEState, params: MPEParams) -> dict[str, jax.Array]:
        n = self.total_agents
        p, v = state.p_pos[:n], state.p_vel[:n]
        lx, ly = core.rel_xy(p, state.p_pos[n:])
        ax, ay = core.rel_xy(p, p)
        d_a = jnp.where(self._not_self, core.dist_xy(ax, ay), jnp.inf)
        lm = core.gather_slots(core.nearest_index_order(core.dist_xy(lx, ly), self.k_landmarks), lx, ly)
        adv, good = core.adv_good_lists(d_a, self._is_adv, self._not_self, self.k_adv, self.k_good, self.original_obs)
        vx, vy = (jnp.broadcast_to(v[None, :, i], (n, n)) for i in range(2))
        parts = [
            v,
            p,
            lm,
            core.gather_slots(adv, ax, ay),
            core.gather_slots(good, ax, ay),
            core.gather_slots(good, vx, vy),
        ]
        return self.split_teams(jnp.concatenate(parts, axis=-1))

    def _pair_dist(self, state: MPEState) -> jax.Array:
        """``float32[P, Q]``: distance from predator ``i`` to prey ``k``."""
        sp, sq = self.team_slices["predators"], self.team_slices["prey"]
        return core.dist_xy(*core.rel_xy(state.p_pos[sp], state.p_pos[sq]))

    def _touching(self, dist: jax.Array, params: MPEParams) -> jax.Array:
        """``bool[P, Q]``: predator ``i`` touches prey ``k``, from their distances ``dist``
        (:meth:`_pair_dist`)."""
        sp, sq = self.team_slices["predators"], self.team_slices["prey"]
        return dist < params.size[sp][:, None] + params.size[sq][None, :]

    def rewards_and_benchmark(self, state: MPEState, params: PredatorPreyParams):
        dist = self._pair_dist(state)  # one computation for the captures and the shaping
        touch = self._touching(dist, params).astype(jnp.float32)
        captures = jnp.sum(touch, axis=1)
        # per predator: captures, minus the optional distance shaping (0 in the original)
        own = params.capture_reward * captures - params.distance_shaping * jnp.min(dist, axis=1)
        pred = jnp.where(params.shared_capture_reward > 0.5, jnp.full_like(own, jnp.sum(own)), own)
        p_prey = state.p_pos[self.team_slices["prey"]]
        prey = -params.capture_reward * jnp.sum(touch, axis=0) - jnp.sum(boundary_penalty(jnp.abs(p_prey)), axis=-1)
        bench = {"predators": {"captures": captures}, "prey": {"captures": jnp.zeros_like(prey)}}
        return {"predators": pred, "prey": prey}, bench


def make_predator_prey(
    num_predators: int = 3,
    num_prey: int = 1,
    max_steps: int = 100,
    original_obs: bool = True,
    distance_shaping: float = 0.0,
) -> tuple[PredatorPrey, PredatorPreyParams]:
    """Predator-prey and its params. ``distance_shaping`` (0: the original)
    adds ``-w · (distance to the nearest prey)`` to each predator's training
    reward (see :class:`PredatorPreyParams`); the benchmark is unchanged."""
    shaping = reward_weight("predator_prey", "distance_shaping", distance_shaping)
    env = PredatorPrey(num_predators, num_prey, original_obs=original_obs)
    return env, env.make_params(max_steps=max_steps, distance_shaping=shaping)


# ============================================================ physical deception
@struct.dataclass
class PhysicalDeceptionParams(MPEParams):
    """``MPEParams`` plus ``success_sq_dist``: the benchmark's success is
    ``|p - g|^2 <= success_sq_dist`` (0.6 in the original)."""

    success_sq_dist: float = 0.6


#: (num_agents, num_adversaries) -> landmarks, landmarks/adv/good observed, [0, 0] pad
PD_CONFIGS = {
    (4, 1): dict(landmarks=4, k_l=1, k_adv=1, k_good=1, pad=True),
    (4, 2): dict(landmarks=4, k_l=3, k_adv=2, k_good=1, pad=True),
    (12, 4): dict(landmarks=12, k_l=6, k_adv=4, k_good=2, pad=False),
}


class PhysicalDeception(MPEEnv):
    """Team ``"agents"`` knows the goal landmark and must cover it while
    deceiving the ``"adversaries"``, who do not know which landmark it is.

    Naming: the original code flags the goal-knowing team ``adversary=True``
    (they come first in world order); here that team is ``"agents"`` and its
    opponents (``adversary=False``) are ``"adversaries"``. Agents radius 0.15,
    landmarks 0.08, no collisions, accel 5, no speed limit. The goal is drawn
    uniformly at reset (``state.goal``).

    Observations:

    - ``"agents"``: ``[g - p, k_l nearest landmarks (index order), "adv" list
      (teammates), "good" list (core.adv_good_lists), [0, 0] (the 4-agent
      configurations only)]``, all relative positions;
    - ``"adversaries"``: ``[k_l nearest landmarks (index order), every other
      agent in index order]``, relative positions. The goal can appear twice
      in a team observation (as the goal and as a landmark), as in the original.

    Rewards: every ``"agents"`` member gets
    ``-min_{i in agents} |p_i - g| + sum_{k in adversaries} |p_k - g|``; each
    adversary gets ``-|p_k - g|^2``.

    ``info["benchmark"][team]``: ``goal_dist`` ``|p - g|`` and ``success``
    ``1[|p - g|^2 <= success_sq_dist]`` per agent (the original's "collisions").
    """

    name = "physical_deception"

    def __init__(self, num_agents: int = 4, num_adversaries: int = 1, *, original_obs: bool = True) -> None:
        cfg = core.lookup_config(self.name, "(num_agents, num_adversaries)", (num_agents, num_adversaries), PD_CONFIGS)
        self.config = cfg
        self.original_obs = bool(original_obs)
        self.k_landmarks, self.k_adv, self.k_good = cfg["k_l"], cfg["k_adv"], cfg["k_good"]
        n = num_agents + num_adversaries
        team_dim = 2 + 2 * (self.k_landmarks + self.k_adv + self.k_good) + 2 * cfg["pad"]
        opp_dim = 2 * self.k_landmarks + 2 * (n - 1)
        self._setup(
            teams=("agents", "adversaries"),
            team_sizes=(num_agents, num_adversaries),
            num_landmarks=cfg["landmarks"],
            obs_dims=(team_dim, opp_dim),
            agent_collide=np.zeros(n, bool),
            landmark_collide=np.zeros(cfg["landmarks"], bool),
            integration="openai",
            action_sign="openai",
            discrete=False,
            has_goal=True,
        )
        self._is_team = np.arange(n) < num_agents
        self._not_self = ~np.eye(n, dtype=bool)
        # every other agent of each adversary, in index order
        self._others = np.stack([np.delete(np.arange(n), i) for i in range(num_agents, n)])

    def make_params(self, max_steps: int = 100) -> PhysicalDeceptionParams:
        n = self.total_agents
        return PhysicalDeceptionParams(
            max_steps=max_steps,
            **core.physics_arrays(
                np.full(n, 0.15), np.full(self.n_landmarks, 0.08), np.full(n, 5.0), np.full(n, np.inf)
            ),
        )

    def observe(self, state: MPEState, params: MPEParams) -> dict[str, jax.Array]:
        n, st, sa = self.total_agents, self.team_slices["agents"], self.team_slices["adversaries"]
        p = state.p_pos[:n]
        g = state.p_pos[n + state.goal]
        lx, ly = core.rel_xy(p, state.p_pos[n:])
        lm = core.gather_slots(core.nearest_index_order(core.dist_xy(lx, ly), self.k_landmarks), lx, ly)
        # the team: goal, landmarks, then the adv/good lists over all agents
        p_t = p[st]
        ax, ay = core.rel_xy(p_t, p)  # [n_team, N]
        not_self = self._not_self[st]
        d_a = jnp.where(not_self, core.dist_xy(ax, ay), jnp.inf)
        adv, good = core.adv_good_lists(d_a, self._is_team, not_self, self.k_adv, self.k_good, self.original_obs)
        nt = p_t.shape[0]
        parts = [g[None] - p_t, lm[st], core.gather_slots(adv, ax, ay), core.gather_slots(good, ax, ay)]
        if self.config["pad"]:
            parts.append(jnp.zeros((nt, 2), jnp.float32))
        team = jnp.concatenate(parts, axis=-1)
        # the adversaries: landmarks, then every other agent in index order
        p_o = p[sa]
        others = p[self._others] - p_o[:, None, :]
        opp = jnp.concatenate([lm[sa], others.reshape(p_o.shape[0], -1)], axis=-1)
        return {"agents": team, "adversaries": opp}

    def rewards_and_benchmark(self, state: MPEState, params: PhysicalDeceptionParams):
        n, st, sa = self.total_agents, self.team_slices["agents"], self.team_slices["adversaries"]
        rel_g = state.p_pos[:n] - state.p_pos[n + state.goal][None]
        sq = jnp.sum(jnp.square(rel_g), axis=-1)
        dist = jnp.sqrt(sq)
        team_r = -jnp.min(dist[st]) + jnp.sum(dist[sa])
        rewards = {"agents": jnp.full((self.num_agents("agents"),), team_r), "adversaries": -sq[sa]}
        success = (sq <= params.success_sq_dist).astype(jnp.float32)
        bench = {t: {"goal_dist": dist[s], "success": success[s]} for t, s in self.team_slices.items()}
        return rewards, bench


def make_physical_deception(
    num_agents: int = 4, num_adversaries: int = 1, max_steps: int = 100, original_obs: bool = True
) -> tuple[PhysicalDeception, PhysicalDeceptionParams]:
    env = PhysicalDeception(num_agents, num_adversaries, original_obs=original_obs)
    return env, env.make_params(max_steps=max_steps)
