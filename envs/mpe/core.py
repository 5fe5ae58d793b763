"""The one physics core and the shared machinery of every particle environment.

World layout: ``N`` agents (all teams, in the original world's order) followed by
``L`` landmarks, so ``E = N + L`` entities. Only agents move. Positions are in
world units (the arena starts in ``[-1, 1]^2``), velocities in units per unit
time (``p += v * dt``).

One world step (``world_step``):

1. action force ``u_i`` (already multiplied by the agent's acceleration);
2. contact forces between every pair of colliding entities,
   ``F_ab = contact_force * (p_a - p_b) / |p_a - p_b| * k * softplus(-(|p_a - p_b| - (r_a + r_b)) / k)``
   with ``k = contact_margin``; ``a`` receives ``+F_ab`` and ``b`` receives ``-F_ab``
   (landmarks never move, so only the forces on agents are computed);
3. integration, in one of two orders:

   - ``"openai"`` (the original MPE and the SARNet scenarios, semi-implicit Euler):
     ``v <- v (1 - damping) + F / m * dt``, clamp ``|v|`` to ``max_speed``, then
     ``p <- p + v * dt`` with the *new* velocity;
   - ``"pettingzoo"`` (PettingZoo/mpe2): ``p <- p + v * dt`` with the *old*
     velocity first, then the same velocity update and clamp.

Actions are 5-vectors ``a`` per agent; ``a[0]`` (no-op) has no effect. The
"openai" sign gives ``u = (a1 - a2, a3 - a4) * accel`` and the "pettingzoo" sign
``u = (a2 - a1, a4 - a3) * accel``. Discrete indices ``0..4`` are decoded as the
one-hot 5-vector with the "pettingzoo" sign (1: -x, 2: +x, 3: -y, 4: +y), which
is what both the original MPE and mpe2 do.

Action input contract (what ``step`` does with values outside the action space):

- continuous: a non-finite entry (NaN, +inf, -inf) counts as 0, i.e. it exerts
  no force, so one bad policy output cannot poison the particle state; finite
  values are used as given (not clipped to ``[0, 1]``, exactly as the original
  MPE and mpe2, which the parity tests replay bit for bit);
- discrete: an index outside ``0..4`` is a no-op (no force), like index 0.

Shapes, team keys and dtypes are still checked at trace time (``check_actions``).
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import EnvParams, EnvState, Info, MultiAgentEnv, Obs, Rewards
from envs.spaces import Box, Discrete

Integration = Literal["openai", "pettingzoo"]
ActionSign = Literal["openai", "pettingzoo"]
_INTEGRATIONS = ("openai", "pettingzoo")

#: number of entries of a movement action vector: no-op, then two per axis
ACTION_DIM = 5


@struct.dataclass
class MPEState(EnvState):
    """Dynamic state of a particle world.

    - ``p_pos``: ``float32[E, 2]`` positions, agents in world order then landmarks.
    - ``p_vel``: ``float32[E, 2]`` velocities (landmark rows stay zero).
    - ``goal``: ``int32`` scalar, index into the landmarks of the goal landmark
      (physical deception / simple_adversary); 0 and unused elsewhere.
    - ``step``: ``int32`` scalar, transitions taken in this episode.
    """

    p_pos: jax.Array
    p_vel: jax.Array
    goal: jax.Array


@struct.dataclass
class MPEParams(EnvParams):
    """Physics constants shared by every particle scenario.

    Per-entity arrays (``size``, ``accel``, ``max_speed``, ``mass``) are filled by
    each scenario's factory; they are pytree leaves, so ``jax.vmap`` over params
    (for example domain randomisation of sizes or damping) works.

    - ``max_steps``: transitions per episode.
    - ``dt``, ``damping``, ``contact_force``, ``contact_margin``: world constants.
    - ``size``: ``float32[E]`` entity radii (agents then landmarks).
    - ``accel``: ``float32[N]`` action sensitivity per agent (MPE's default 5).
    - ``max_speed``: ``float32[N]`` speed clamp per agent; ``inf`` disables it.
    - ``mass``: ``float32[N]`` agent masses.
    - ``agent_spawn`` / ``landmark_spawn``: reset draws positions from
      ``U(-spawn, spawn)^2``.
    """

    max_steps: int = 100
    dt: float = 0.1
    damping: float = 0.25
    contact_force: float = 100.0
    contact_margin: float = 1e-3
    size: Any = None
    accel: Any = None
    max_speed: Any = None
    mass: Any = None
    agent_spawn: float = 1.0
    landmark_spawn: float = 1.0


def physics_arrays(
    agent_size: np.ndarray,
    landmark_size: np.ndarray,
    accel: np.ndarray,
    max_speed: np.ndarray,
) -> dict[str, jax.Array]:
    """The per-entity fields of ``MPEParams`` as float32 arrays.

    Sizes are computed by the callers in float64 (as the original code does)
    and rounded once here."""
    n = len(agent_size)
    return dict(
        size=jnp.asarray(np.concatenate([agent_size, landmark_size]), jnp.float32),
        accel=jnp.asarray(accel, jnp.float32),
        max_speed=jnp.asarray(max_speed, jnp.float32),
        mass=jnp.ones((n,), jnp.float32),
    )


# --------------------------------------------------------------------- physics
def decode_actions(actions: jax.Array, accel: jax.Array, sign: ActionSign, discrete: bool) -> jax.Array:
    """Movement force ``u: float32[N, 2]`` from actions.

    ``actions`` is ``float[N, 5]`` soft/continuous vectors or, when
    ``discrete``, ``int[N]`` indices in ``0..4``. ``accel: [N]``.

    Out-of-space input (the module's contract): non-finite continuous entries
    count as 0; discrete indices outside ``0..4`` are a no-op."""
    if discrete:
        # comparisons instead of a one-hot: 1 -> -x, 2 -> +x, 3 -> -y, 4 -> +y
        # (any other index matches nothing: no force)
        hit = [(actions == i).astype(jnp.float32) for i in range(1, ACTION_DIM)]
        u = jnp.stack([hit[1] - hit[0], hit[3] - hit[2]], axis=-1)
        return u * accel[:, None]
    a = actions.astype(jnp.float32)
    a = jnp.where(jnp.isfinite(a), a, 0.0)  # identity on finite values: parity is unchanged
    if sign == "openai":
        u = jnp.stack([a[:, 1] - a[:, 2], a[:, 3] - a[:, 4]], axis=-1)
    elif sign == "pettingzoo":
        u = jnp.stack([a[:, 2] - a[:, 1], a[:, 4] - a[:, 3]], axis=-1)
    else:
        raise ValueError(f"action sign must be 'openai' or 'pettingzoo', got {sign!r}")
    return u * accel[:, None]


def contact_forces(
    p_agents: jax.Array,
    p_colliders: jax.Array,
    r_agents: jax.Array,
    r_colliders: jax.Array,
    self_mask: jax.Array,
    contact_force: jax.Array | float,
    contact_margin: jax.Array | float,
) -> jax.Array:
    """Sum of softplus-penetration contact forces on each agent, ``[N, 2]``.

    ``p_agents: [N, 2]`` and ``r_agents: [N]`` are the agents that collide (rows
    of non-colliding agents are masked out by the caller), ``p_colliders: [C, 2]``
    and ``r_colliders: [C]`` every colliding entity. ``self_mask: bool[N, C]`` is
    True where the collider *is* the agent (no self-force). The force on ``i``
    from ``j`` is ``F_ij`` of the module docstring; it is antisymmetric, so
    summing ``F_ij`` over ``j`` equals the original pairwise accumulation (up to
    float summation order)."""
    # x and y are kept as separate [N, C] planes: XLA's CPU code vectorises
    # those far better than arrays with a trailing axis of 2
    dx = p_agents[:, None, 0] - p_colliders[None, :, 0]
    dy = p_agents[:, None, 1] - p_colliders[None, :, 1]
    dist = jnp.sqrt(dx * dx + dy * dy)  # [N, C]
    # the self pair has dist 0: substitute 1 so neither branch produces NaN
    safe = jnp.where(self_mask, 1.0, dist)
    dist_min = r_agents[:, None] + r_colliders[None, :]
    k = contact_margin
    pen = softplus(-(safe - dist_min) / k) * k
    mag = jnp.where(self_mask, 0.0, contact_force * pen / safe)
    return jnp.stack([jnp.sum(mag * dx, axis=1), jnp.sum(mag * dy, axis=1)], axis=-1)


def softplus(x: jax.Array) -> jax.Array:
    """``log(1 + exp(x))`` in numpy's ``logaddexp(0, x)`` form,
    ``max(x, 0) + log1p(exp(-|x|))``; without ``jnp.logaddexp``'s extra
    inf/nan branches, which cost ~30% of the contact computation on CPU."""
    return jnp.maximum(x, 0.0) + jnp.log1p(jnp.exp(-jnp.abs(x)))


def integrate(
    p: jax.Array,
    v: jax.Array,
    force: jax.Array,
    params: MPEParams,
    integration: Integration,
) -> tuple[jax.Array, jax.Array]:
    """Integrate agent positions and velocities ``[N, 2]`` by one ``dt``."""
    if integration not in _INTEGRATIONS:
        raise ValueError(f"integration must be one of {_INTEGRATIONS}, got {integration!r}")
    p_old_v = p + v * params.dt
    v = v * (1.0 - params.damping) + force / params.mass[:, None] * params.dt
    speed = jnp.sqrt(jnp.square(v[:, 0]) + jnp.square(v[:, 1]))
    over = speed > params.max_speed
    scale = jnp.where(over, params.max_speed / jnp.where(over, speed, 1.0), 1.0)
    v = v * scale[:, None]
    p = p_old_v if integration == "pettingzoo" else p + v * params.dt
    return p, v


# ------------------------------------------------------------ observation tools
def rel_xy(p_from: jax.Array, p_to: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``p_to[j] - p_from[i]`` as two ``[n_from, n_to]`` planes ``(dx, dy)``.

    Separate planes rather than a trailing axis of 2: XLA's CPU backend
    vectorises the per-pair arithmetic and reductions much better this way."""
    return p_to[None, :, 0] - p_from[:, None, 0], p_to[None, :, 1] - p_from[:, None, 1]


def dist_xy(dx: jax.Array, dy: jax.Array) -> jax.Array:
    """Euclidean distance ``sqrt(dx**2 + dy**2)``, the original's
    ``sqrt(sum(square(delta)))`` in the same order of operations."""
    return jnp.sqrt(dx * dx + dy * dy)


def before(d: jax.Array) -> jax.Array:
    """``B[n, m, j]``: entity ``m`` comes strictly before ``j`` in observer ``n``'s
    distance order (ties broken by the lower index, as a stable argsort).

    ``d: [n, M]`` -> ``bool[n, M, M]``. Dense comparisons vectorise far better
    than a sort under ``vmap`` for the small ``M`` of these worlds."""
    m = d.shape[-1]
    lower = np.arange(m)[:, None] < np.arange(m)[None, :]
    dm, dj = d[:, :, None], d[:, None, :]
    return (dm < dj) | ((dm == dj) & lower)


def slots_onehot(selected: jax.Array, slot: jax.Array, k: int) -> jax.Array:
    """One-hot ``bool[n, k, M]``: ``[n, s, j] = selected[n, j] & slot[n, j] == s``."""
    return selected[:, None, :] & (slot[:, None, :] == jnp.arange(k)[None, :, None])


def gather_slots(onehot: jax.Array, vx: jax.Array, vy: jax.Array) -> jax.Array:
    """Fill slots with 2-vectors: ``out[n, 2s:2s+2] = sum_j onehot[n, s, j] * (vx, vy)[n, j]``.

    ``onehot: bool[n, k, M]``, ``vx, vy: [n, M]`` -> ``float32[n, 2k]`` (x, y
    interleaved, the flattened ``[k, 2]`` layout of the observations). With
    exactly one 1 per filled slot this is an exact gather (adding zeros); empty
    slots give zeros."""
    # select-and-sum (not multiply-by-float-one-hot): about 2x faster on CPU
    ox = jnp.sum(jnp.where(onehot, vx[:, None, :], 0.0), axis=-1)
    oy = jnp.sum(jnp.where(onehot, vy[:, None, :], 0.0), axis=-1)
    return jnp.stack([ox, oy], axis=-1).reshape(onehot.shape[0], -1)


def nearest_index_order(d: jax.Array, k: int) -> jax.Array:
    """The ``k`` nearest entities of each observer, listed in entity index order.

    ``d: [n, M]`` distances (``inf`` for entities that must not be chosen, e.g.
    the observer itself) -> one-hot ``bool[n, k, M]``. Matches the original
    code's ``sorted(argsort(d)[:k])`` except for exact distance ties."""
    if k > d.shape[-1]:
        raise ValueError(f"cannot observe {k} nearest of {d.shape[-1]} entities")
    rank = jnp.sum(before(d), axis=1)  # [n, M]: how many come before j
    sel = rank < k
    # slot = number of selected entities with a lower index (an exclusive
    # cumsum written as a masked sum: XLA's CPU cumsum is far slower here)
    m = d.shape[-1]
    lower = np.arange(m)[:, None] < np.arange(m)[None, :]
    slot = jnp.sum(sel[:, :, None] & lower[None], axis=1)
    return slots_onehot(sel, slot, k)


def adv_good_lists(
    d: jax.Array,
    is_adv: np.ndarray,
    not_self: np.ndarray,
    k_adv: int,
    k_good: int,
    quirk: bool,
) -> tuple[jax.Array, jax.Array]:
    """The original "adv" / "good" neighbour lists (predator-prey, deception).

    The other agents are walked in increasing distance. An agent flagged
    ``adversary`` joins "adv" while it has fewer than ``k_adv`` entries;
    **otherwise** (original ``if/elif``; ``quirk=True``) it joins "good" while
    that has fewer than ``k_good`` entries, so surplus adversaries fill "good"
    slots. With ``quirk=False`` (the corrected reading) "good" takes only agents
    not flagged ``adversary`` and unfilled slots are zero.

    ``d: [n, N]`` observer-to-agent distances, ``is_adv: bool[N]`` (static),
    ``not_self: bool[n, N]`` (static). Returns one-hot matrices
    ``[n, k_adv, N]`` and ``[n, k_good, N]``, slots in distance
    order (``bool``)."""
    b = before(d) & not_self[:, :, None]  # only other agents count as "before"
    adv_cand = jnp.asarray(is_adv)[None, :] & not_self
    adv_rank = jnp.sum(b & adv_cand[:, :, None], axis=1)
    to_adv = adv_cand & (adv_rank < k_adv)
    if quirk:
        good_cand = not_self & ~to_adv
    else:
        good_cand = jnp.asarray(~is_adv)[None, :] & not_self
    good_rank = jnp.sum(b & good_cand[:, :, None], axis=1)
    to_good = good_cand & (good_rank < k_good)
    return slots_onehot(to_adv, adv_rank, k_adv), slots_onehot(to_good, good_rank, k_good)


# ------------------------------------------------------------------ base class
class MPEEnv(MultiAgentEnv[MPEState, MPEParams]):
    """Base of every particle scenario.

    Subclasses set the static structure in ``__init__`` via ``_setup`` and
    implement ``observe(state, params) -> obs`` and
    ``rewards_and_benchmark(state, params) -> (rewards, benchmark)``.
    Teams are contiguous blocks of agents, listed in ``teams`` in world order.
    """

    def _setup(
        self,
        *,
        teams: tuple[str, ...],
        team_sizes: tuple[int, ...],
        num_landmarks: int,
        obs_dims: tuple[int, ...],
        agent_collide: np.ndarray,
        landmark_collide: np.ndarray,
        integration: Integration,
        action_sign: ActionSign,
        discrete: bool,
        has_goal: bool,
    ) -> None:
        if integration not in _INTEGRATIONS:
            raise ValueError(f"{self.name}: integration must be one of {_INTEGRATIONS}, got {integration!r}")
        self.teams = teams
        self._team_sizes = dict(zip(teams, team_sizes))
        self._obs_dims = dict(zip(teams, obs_dims))
        starts = np.cumsum((0,) + team_sizes)
        #: ``team -> slice`` of that team's agents in world order
        self.team_slices = {t: slice(int(s), int(s + n)) for t, s, n in zip(teams, starts, team_sizes)}
        self.n_landmarks = int(num_landmarks)
        self.n_entities = self.total_agents + self.n_landmarks
        self.integration: Integration = integration
        self.action_sign: ActionSign = action_sign
        self.discrete = bool(discrete)
        self.has_goal = bool(has_goal)
        # Static collision structure: which agents feel contact forces and
        # which entities exert them. Keeping it static lets XLA skip, e.g., all
        # landmark pairs in cooperative navigation.
        collide = np.concatenate([agent_collide, landmark_collide]).astype(bool)
        ca, cs = np.flatnonzero(agent_collide), np.flatnonzero(collide)
        self._n_colliding_agents, self._n_colliders = len(ca), len(cs)
        self._colliding_agents, self._colliders = _as_index(ca), _as_index(cs)
        self._collide_self = ca[:, None] == cs[None, :]

    # ------------------------------------------------------------ structure
    def num_agents(self, team: str) -> int:
        self._check_team(team)
        return self._team_sizes[team]

    def observation_space(self, team: str) -> Box:
        self._check_team(team)
        return Box(-np.inf, np.inf, (self._obs_dims[team],), jnp.float32)

    def action_space(self, team: str) -> Box | Discrete:
        self._check_team(team)
        if self.discrete:
            return Discrete(ACTION_DIM)
        return Box(0.0, 1.0, (ACTION_DIM,), jnp.float32)

    def sample_actions(self, key: jax.Array) -> dict[str, jax.Array]:
        """Uniform random actions for every team (``[n_team, 5]`` in ``[0, 1)`` or
        ``int32[n_team]`` in ``0..4``), the distribution of ``action_space(team).sample``.

        All teams share one action space, so a single random draw serves every
        agent; this is several times cheaper under ``vmap`` than one draw per agent.
        Discrete indices are ``floor(5 u)`` of a float32 uniform ``u`` (bias below 1e-7)."""
        if self.discrete:
            u = jax.random.uniform(key, (self.total_agents,), jnp.float32)
            a = jnp.minimum(jnp.floor(u * ACTION_DIM), ACTION_DIM - 1).astype(jnp.int32)
        else:
            a = jax.random.uniform(key, (self.total_agents, ACTION_DIM), jnp.float32)
        return self.split_teams(a)

    def make_params(self, **kwargs: Any) -> MPEParams:
        """The scenario's params; subclasses define the keyword arguments."""
        raise NotImplementedError

    @property
    def default_params(self) -> MPEParams:
        return self.make_params()

    def _check_team(self, team: str) -> None:
        if team not in self.teams:
            raise ValueError(f"{self.name}: unknown team {team!r}; teams are {list(self.teams)}")

    # ------------------------------------------------------------ dynamics
    def reset_env(self, key: jax.Array, params: MPEParams) -> tuple[Obs, MPEState]:
        """Agents at ``U(-agent_spawn, agent_spawn)^2``, landmarks at
        ``U(-landmark_spawn, landmark_spawn)^2``, zero velocities, and a
        uniformly drawn goal landmark where the scenario has one."""
        # one draw for everything: each jax.random call is a separate threefry
        # kernel, and reset runs on every auto-resetting step
        u = jax.random.uniform(key, (2 * self.n_entities + 1,), jnp.float32)
        spawn = jnp.concatenate(
            [
                jnp.full((self.total_agents, 1), params.agent_spawn, jnp.float32),
                jnp.full((self.n_landmarks, 1), params.landmark_spawn, jnp.float32),
            ]
        )
        p_pos = (2.0 * u[:-1].reshape(self.n_entities, 2) - 1.0) * spawn
        if self.has_goal:
            goal = jnp.minimum(jnp.floor(u[-1] * self.n_landmarks), self.n_landmarks - 1).astype(jnp.int32)
        else:
            goal = jnp.zeros((), jnp.int32)
        state = MPEState(
            step=jnp.zeros((), jnp.int32),
            p_pos=p_pos,
            p_vel=jnp.zeros((self.n_entities, 2), jnp.float32),
            goal=goal,
        )
        return self.observe(state, params), state

    def step_env(
        self, key: jax.Array, state: MPEState, actions: dict[str, jax.Array], params: MPEParams
    ) -> tuple[Obs, MPEState, Rewards, jax.Array, jax.Array, Info]:
        """One transition (no auto-reset). ``info["benchmark"]`` holds the
        scenario's per-agent benchmark quantities ``{team: {name: float32[n_team]}}``."""
        del key  # the particle worlds are deterministic given the actions
        actions = self.check_actions(actions)
        p_pos, p_vel = self.world_step(state, actions, params)
        state = state.replace(p_pos=p_pos, p_vel=p_vel, step=state.step + 1)
        obs = self.observe(state, params)
        rewards, bench = self.rewards_and_benchmark(state, params)
        terminated = jnp.zeros((), bool)
        truncated = state.step >= params.max_steps
        return obs, state, rewards, terminated, truncated, {"benchmark": bench}

    def world_step(
        self, state: MPEState, actions: dict[str, jax.Array], params: MPEParams
    ) -> tuple[jax.Array, jax.Array]:
        """Apply forces and integrate; returns the new ``p_pos, p_vel: [E, 2]``."""
        n = self.total_agents
        a = jnp.concatenate([actions[t] for t in self.teams], axis=0)
        force = decode_actions(a, params.accel, self.action_sign, self.discrete)
        if self._n_colliding_agents and self._n_colliders > 1:
            ca, cs = self._colliding_agents, self._colliders
            contact = contact_forces(
                state.p_pos[ca],
                state.p_pos[cs],
                params.size[ca],
                params.size[cs],
                jnp.asarray(self._collide_self),
                params.contact_force,
                params.contact_margin,
            )
            if self._n_colliding_agents == n:
                force = force + contact
            else:
                force = force.at[ca].add(contact)
        p, v = integrate(state.p_pos[:n], state.p_vel[:n], force, params, self.integration)
        return (
            jnp.concatenate([p, state.p_pos[n:]], axis=0),
            jnp.concatenate([v, state.p_vel[n:]], axis=0),
        )

    # ------------------------------------------------------------ scenario
    def observe(self, state: MPEState, params: MPEParams) -> Obs:
        raise NotImplementedError

    def rewards_and_benchmark(
        self, state: MPEState, params: MPEParams
    ) -> tuple[Rewards, dict[str, dict[str, jax.Array]]]:
        raise NotImplementedError

    def split_teams(self, x: jax.Array) -> dict[str, jax.Array]:
        """Split a world-order per-agent array ``[N, ...]`` into ``{team: [n_team, ...]}``."""
        return {t: x[s] for t, s in self.team_slices.items()}


def _as_index(idx: np.ndarray) -> slice | np.ndarray:
    """A contiguous index array as a slice (a cheap XLA slice instead of a gather)."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0] + len(idx)))
    return idx


def lookup_config(name: str, args: str, key: tuple, table: dict) -> dict:
    """``table[key]``, or a ``ValueError`` naming the arguments and the supported values."""
    if key not in table:
        raise ValueError(
            f"{name}: {args}={key} is not supported; expected one of {list(table)} "
            "(the original scenarios' sizes and neighbour counts)"
        )
    return table[key]


def check_choice(name: str, arg: str, value: Any, allowed: Any) -> None:
    """Raise a ``ValueError`` naming the environment, argument and allowed values."""
    if value not in allowed:
        raise ValueError(f"{name}: {arg}={value!r} is not supported; expected one of {list(allowed)}")
