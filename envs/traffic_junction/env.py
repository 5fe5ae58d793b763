"""The traffic junction's pytrees and its pure-JAX dynamics (semantics: the
package docstring)."""

from __future__ import annotations

import math
from dataclasses import field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import EnvParams, EnvState, MultiAgentEnv
from envs.spaces import Box, Discrete
from envs.traffic_junction.layout import (
    BASE_FACTOR,
    BRAKE,
    CRASH_PENALTY,
    DEFAULTS,
    GAS,
    N_ENTRIES,
    NUM_ACTIONS,
    TIMESTEP_PENALTY,
    build_label_grid,
    build_routes,
    resolve_structure,
)


# --------------------------------------------------------------------------- #
# Pytrees
# --------------------------------------------------------------------------- #
@struct.dataclass
class TrafficJunctionParams(EnvParams):
    """Traced parameters (vmappable; a batch must share the schedule length).

    - ``max_steps``: episode length (transitions); the episode is truncated
      after exactly this many steps.
    - ``add_rate_schedule``: ``float32[K]``, the add rate in force after
      ``reset`` at epoch ``e`` is ``add_rate_schedule[clip(e, 0, K−1)]``;
      ``K = 1`` for a fixed add rate.
    - ``epoch``: ``int32`` scalar, the curriculum epoch (0-based, as in
      IC3Net's main loop). Set with ``params.replace(epoch=jnp.int32(e))``.
    """

    max_steps: Any = 20
    add_rate_schedule: jax.Array = field(default_factory=lambda: jnp.asarray([0.3], jnp.float32))
    epoch: jax.Array = field(default_factory=lambda: jnp.asarray(0, jnp.int32))

    def add_rate(self) -> jax.Array:
        """The add rate the curriculum gives at ``self.epoch`` (float32 scalar)."""
        k = self.add_rate_schedule.shape[-1]
        return self.add_rate_schedule[..., jnp.clip(self.epoch, 0, k - 1)]

    def final_stage(self) -> TrafficJunctionParams:
        """These params at the curriculum's last epoch (its final add rate;
        unchanged for a fixed rate): the setting a curriculum trains toward."""
        return self.replace(epoch=jnp.asarray(self.add_rate_schedule.shape[-1] - 1, jnp.int32))

    def fixed_rate(self, rate: float) -> TrafficJunctionParams:
        """These params with the add rate fixed at ``rate`` (no curriculum)."""
        return self.replace(add_rate_schedule=jnp.asarray([rate], jnp.float32), epoch=jnp.asarray(0, jnp.int32))


@struct.dataclass
class TrafficJunctionState(EnvState):
    """Dynamic state of one environment (``N = num_cars`` slots).

    - ``car_loc``: ``int32[N, 2]`` (row, col); dead slots sit at (0, 0).
    - ``alive``: ``bool[N]`` which slots hold a car on the grid.
    - ``wait``: ``int32[N]`` steps since the car entered; 0 when dead.
    - ``route_id``: ``int32[N]`` global route id, −1 until the slot's first
      arrival; kept after the car exits (as in the original).
    - ``route_pos``: ``int32[N]`` index of the car's cell on its route; −1
      before the first arrival, ``len(route)`` after an exit.
    - ``last_act``: ``int32[N]`` last action (0 GAS / 1 BRAKE) of an alive car;
      not reset on exit or re-entry.
    - ``has_failed``: ``bool`` a collision happened in this episode (sticky).
    - ``add_rate``: ``float32`` the add rate of this episode, latched at reset.
    - ``step``: ``int32`` transitions taken in this episode.
    """

    car_loc: jax.Array
    alive: jax.Array
    wait: jax.Array
    route_id: jax.Array
    route_pos: jax.Array
    last_act: jax.Array
    has_failed: jax.Array
    add_rate: jax.Array


@struct.dataclass
class Arrivals:
    """The random part of one step: arrivals per entry point, in entry order.

    - ``added``: ``bool[n_entries]`` whether a car enters at entry ``e``.
    - ``slot``: ``int32[n_entries]`` the (dead) slot it takes; −1 if not added.
    - ``route``: ``int32[n_entries]`` its global route id (a route of entry
      ``e``); −1 if not added.

    Entries are applied in order, so if two added entries name the same slot
    the later one wins (``sample_arrivals`` never produces that).
    """

    added: jax.Array
    slot: jax.Array
    route: jax.Array


def stable_argsort(x: jax.Array) -> jax.Array:
    """``int32[n]``: ``jnp.argsort(x, stable=True)`` of a short vector, by
    comparisons instead of a sort.

    Slot i's rank is the number of entries before it in the stable order
    (smaller, or equal with a smaller index); the result holds, at position r,
    the slot of rank r. ``n²`` comparisons, which at the junction's 5–20 slots
    run about 1.4× faster per environment step (tj20, 4096 environments) than
    XLA's batched sort on CPU, with the same permutation."""
    n = x.shape[-1]
    idx = jnp.arange(n, dtype=jnp.int32)
    before = (x[None, :] < x[:, None]) | ((x[None, :] == x[:, None]) & (idx[None, :] < idx[:, None]))
    rank = jnp.sum(before, axis=-1, dtype=jnp.int32)  # [n] rank of slot i
    return jnp.argmax(rank[None, :] == idx[:, None], axis=-1).astype(jnp.int32)


# --------------------------------------------------------------------------- #
# Environment
# --------------------------------------------------------------------------- #
class TrafficJunction(MultiAgentEnv[TrafficJunctionState, TrafficJunctionParams]):
    """IC3Net's traffic junction (see the module docstring for the semantics).

    Static structure only: difficulty, grid, routes, vision, slot count and
    the observation layout. Observations ``{"agents": float32[N, obs_dim]}``:
    IC3Net's one-hot layout (``obs_dim = onehot_dim``), or with
    ``compact_obs=True`` its ``2 + 2K`` numbers (see :meth:`observe_compact`;
    :meth:`expand_observation` turns them back into the one-hot layout,
    exactly). Actions
    ``{"agents": int32[N]}`` (0 = GAS, 1 = BRAKE; any other value brakes), rewards
    ``{"agents": float32[N]}``. ``terminated`` is always False; ``truncated``
    after ``params.max_steps`` steps.
    """

    teams = ("agents",)
    name = "traffic_junction"

    def __init__(
        self,
        difficulty: str = "easy",
        num_cars: int | None = None,
        dim: int | None = None,
        vision: int = 0,
        default_params: TrafficJunctionParams | None = None,
        compact_obs: bool = False,
        route_onehot: bool = False,
    ):
        """``num_cars``/``dim`` default per difficulty (5/6, 10/14, 20/18);
        ``default_params`` (used when ``reset``/``step`` get no params) default
        to the difficulty's ``max_steps`` and fixed add rate. Prefer
        ``make_traffic_junction``, which also validates the add-rate settings.

        ``route_onehot`` (a deviation from IC3Net, off by default): append a
        one-hot of the car's route id (``npath`` entries, zeros when dead) to
        the observation, next to IC3Net's ``route_id / (npath − 1)`` scalar.
        The same information, laid out so that a first dense layer reads the
        route (and so the turn) without carving a 12- or 56-level scalar; the
        compact layout carries it as one more indexed column."""
        num_cars, dim, vision = resolve_structure(difficulty, num_cars, dim, vision)
        self.difficulty = difficulty
        self.num_cars = int(num_cars)
        self.dim = int(dim)
        self.vision = int(vision)
        self.size = dim + 1 if difficulty == "easy" else dim
        self.base = BASE_FACTOR[difficulty] * 2 * dim
        self.outside_class = self.base
        self.car_class = self.base + 2
        self.vocab_size = self.base + 3
        self.n_entries = N_ENTRIES[difficulty]
        self.npath = math.perm(self.n_entries, 2)
        self.window = 2 * vision + 1
        self.route_onehot = bool(route_onehot)
        #: width of IC3Net's one-hot observation, ``2 + K·vocab_size``
        self.ic3net_dim = 2 + self.window**2 * self.vocab_size
        #: width of the one-hot layout: IC3Net's, then ``npath`` route
        #: entries when ``route_onehot``
        self.onehot_dim = self.ic3net_dim + (self.npath if self.route_onehot else 0)
        self.compact_obs = bool(compact_obs)
        #: width of the observation this env emits (``2 + 2K`` when compact,
        #: one more column with ``route_onehot``)
        self.compact_dim = 2 + 2 * self.window**2 + (1 if self.route_onehot else 0)
        self.obs_dim = self.compact_dim if self.compact_obs else self.onehot_dim

        routes = build_routes(difficulty, dim)
        per_entry = {len(r) for r in routes}
        assert len(per_entry) == 1, "every entry must have the same number of routes"
        self.routes_per_entry = per_entry.pop()
        flat = [p for r in routes for p in r]
        assert len(flat) == self.npath, (len(flat), self.npath)
        self.route_lengths = np.asarray([len(p) for p in flat], np.int32)
        max_len = int(self.route_lengths.max())
        table = np.zeros((self.npath, max_len, 2), np.int32)
        for i, p in enumerate(flat):
            table[i, : len(p)] = p
            table[i, len(p) :] = p[-1]  # padding, never read
        #: ``int32[npath, max_len, 2]`` route cells, padded with the exit cell
        self.route_cells = table
        #: ``int32[size, size]`` unpadded label grid
        self.label_grid = build_label_grid(difficulty, self.size, self.outside_class)
        #: ``int32[size+2v, size+2v]`` label grid padded with OUTSIDE
        self.padded_labels = np.pad(self.label_grid, vision, constant_values=self.outside_class)
        # Observation tables. A car's observation is the row of its cell in
        # `obs_table` (the one-hot window, with zeros in the two scalar slots
        # and the car-count channels) plus the scalars and the car counts,
        # each added through a constant mask: a gather and one fused
        # elementwise pass, no per-step one-hot comparison or concatenation.
        padded_size = self.size + 2 * vision
        k = self.window**2
        dr, dc = np.meshgrid(np.arange(self.window), np.arange(self.window), indexing="ij")
        #: ``int32[K]`` window cells (row-major) in flat padded-grid coordinates,
        #: relative to the window's top-left cell (``K = (2v+1)²``)
        self.window_offsets = (dr.ravel() * padded_size + dc.ravel()).astype(np.int32)
        onehot = np.eye(self.vocab_size, dtype=np.float32)[self.padded_labels]  # [P, P, V]
        table = np.zeros((self.size, self.size, self.onehot_dim), np.float32)
        for r in range(self.size):
            for c in range(self.size):
                table[r, c, 2 : self.ic3net_dim] = onehot[r : r + self.window, c : c + self.window].ravel()
        #: ``float32[size², onehot_dim]`` observation of a lone car with
        #: ``last_act = route_id = 0`` on each cell, car counts left out
        self.obs_table = table.reshape(self.size**2, self.onehot_dim)
        #: ``float32[K, onehot_dim]`` where window cell k's car count goes
        self.count_mask = np.zeros((k, self.onehot_dim), np.float32)
        self.count_mask[np.arange(k), 2 + np.arange(k) * self.vocab_size + self.car_class] = 1.0
        self._padded_size = padded_size
        if default_params is None:
            default_params = TrafficJunctionParams(
                max_steps=DEFAULTS[difficulty]["max_steps"],
                add_rate_schedule=jnp.asarray([DEFAULTS[difficulty]["add_rate"]], jnp.float32),
            )
        self._default_params = default_params

    # ----------------------------------------------------------------- structure
    def num_agents(self, team: str) -> int:
        self._check_team(team)
        return self.num_cars

    def observation_space(self, team: str) -> Box:
        self._check_team(team)
        # one-hot entries and normalised scalars are in [0, 1]; the car-count
        # channel can reach num_cars when every car sits on one cell; compact
        # labels run from -1 (a dead slot) to vocab_size - 1
        high = float(max(1, self.num_cars, self.vocab_size - 1 if self.compact_obs else 1))
        if self.compact_obs and self.route_onehot:
            high = max(high, float(self.npath - 1))
        return Box(-1.0 if self.compact_obs else 0.0, high, (self.obs_dim,), jnp.float32)

    def action_space(self, team: str) -> Discrete:
        self._check_team(team)
        return Discrete(NUM_ACTIONS)

    @property
    def default_params(self) -> TrafficJunctionParams:
        return self._default_params

    def alive(self, state: TrafficJunctionState) -> dict[str, jax.Array]:
        return {"agents": state.alive}

    def _check_team(self, team: str) -> None:
        if team != "agents":
            raise ValueError(f"{self.name}: unknown team {team!r}; the only team is 'agents'")

    # ------------------------------------------------------------------ reset
    def reset_env(
        self, key: jax.Array, params: TrafficJunctionParams
    ) -> tuple[dict[str, jax.Array], TrafficJunctionState]:
        """Empty grid (no car at t = 0, so the observation is all zeros); the
        add rate of ``params.epoch`` is latched into the state. ``key`` is
        unused (the reset is deterministic) but kept for the common API."""
        del key
        n = self.num_cars
        state = TrafficJunctionState(
            step=jnp.zeros((), jnp.int32),
            car_loc=jnp.zeros((n, 2), jnp.int32),
            alive=jnp.zeros((n,), bool),
            wait=jnp.zeros((n,), jnp.int32),
            route_id=jnp.full((n,), -1, jnp.int32),
            route_pos=jnp.full((n,), -1, jnp.int32),
            last_act=jnp.zeros((n,), jnp.int32),
            has_failed=jnp.zeros((), bool),
            add_rate=jnp.asarray(params.add_rate(), jnp.float32),
        )
        # no car exists at reset, so every slot observes a dead slot (== observe(state))
        return {"agents": jnp.broadcast_to(self._dead_observation(), (n, self.obs_dim))}, state

    # ------------------------------------------------------------ transitions
    def move_cars(
        self, state: TrafficJunctionState, actions: dict[str, jax.Array]
    ) -> tuple[TrafficJunctionState, jax.Array]:
        """The action phase of a step: ``(state after moves, is_completed bool[N])``.

        Dead slots ignore their action. Any action other than GAS (0), i.e.
        BRAKE (1) and out-of-space values, brakes."""
        act = jnp.asarray(actions["agents"])
        route_len = jnp.asarray(self.route_lengths)
        routes = jnp.asarray(self.route_cells)
        alive = state.alive
        gas = alive & (act == GAS)
        brake = alive & (act != GAS)
        route_pos = state.route_pos + gas.astype(jnp.int32)
        rid = jnp.clip(state.route_id, 0, self.npath - 1)
        exited = gas & (route_pos == route_len[rid])
        moved = gas & ~exited
        cell = routes[rid, jnp.clip(route_pos, 0, routes.shape[1] - 1)]
        car_loc = jnp.where(moved[:, None], cell, state.car_loc)
        car_loc = jnp.where(exited[:, None], 0, car_loc)
        wait = jnp.where(exited, 0, state.wait + alive.astype(jnp.int32))
        last_act = jnp.where(brake, BRAKE, jnp.where(moved, GAS, state.last_act))
        new = state.replace(
            car_loc=car_loc,
            alive=alive & ~exited,
            wait=wait,
            route_pos=route_pos,
            last_act=last_act,
        )
        return new, exited

    def sample_arrivals(self, key: jax.Array, state: TrafficJunctionState, params: TrafficJunctionParams) -> Arrivals:
        """Draw this step's arrivals against ``state``, the state **after the
        action phase** (``move_cars``), whose dead slots and alive count they
        depend on; ``state.add_rate`` is the rate (``params`` is unused, the
        rate having been latched at reset).

        Entry by entry: while fewer than ``num_cars`` cars are alive, a car
        enters with probability ``add_rate`` (``u ≤ add_rate``, ``u ~ U[0, 1)``)
        in a uniformly random dead slot (distinct across entries) on a uniformly
        random route of that entry."""
        del params
        key_u, key_slot, key_route = jax.random.split(key, 3)
        n, n_entries = self.num_cars, self.n_entries
        u = jax.random.uniform(key_u, (n_entries,))
        want = u <= state.add_rate
        free = n - jnp.sum(state.alive.astype(jnp.int32))
        # the original stops adding once the cap is reached, so the added
        # entries are the first `free` of those that drew an arrival
        added = want & (jnp.cumsum(want.astype(jnp.int32)) <= free)
        # uniform choice without replacement among dead slots == a uniformly
        # random order of the dead slots, consumed in entry order
        priority = jnp.where(state.alive, 2.0, jax.random.uniform(key_slot, (n,)))
        order = stable_argsort(priority)
        rank = jnp.cumsum(added.astype(jnp.int32)) - 1
        slot = jnp.where(added, order[jnp.clip(rank, 0, n - 1)], -1)
        k = jax.random.randint(key_route, (n_entries,), 0, self.routes_per_entry, jnp.int32)
        route = jnp.arange(n_entries, dtype=jnp.int32) * self.routes_per_entry + k
        return Arrivals(added=added, slot=slot, route=jnp.where(added, route, -1))

    def step_with_arrivals(
        self,
        state: TrafficJunctionState,
        actions: dict[str, jax.Array],
        arrivals: Arrivals,
        params: TrafficJunctionParams | None = None,
    ):
        """Deterministic transition: actions, then the given arrivals, then
        observation, rewards and collisions. Returns what ``step_env`` returns
        (no auto-reset); see ``step_env`` for ``info``."""
        params = self.default_params if params is None else params
        actions = self.check_actions(actions)
        moved, is_completed = self.move_cars(state, actions)
        return self._finish(moved, is_completed, arrivals, params)

    def step_env(
        self,
        key: jax.Array,
        state: TrafficJunctionState,
        actions: dict[str, jax.Array],
        params: TrafficJunctionParams,
    ):
        """One transition without auto-reset: ``(obs, state, rewards,
        terminated, truncated, info)``.

        ``info``:

        - ``alive``: ``bool[N]`` the post-step alive mask (after arrivals);
        - ``is_completed``: ``bool[N]`` the slot's car exited in this step (can
          be True together with ``alive`` when the slot re-entered);
        - ``crashes``: ``int32`` number of alive cars sharing their cell with
          another car after this step (each costs −10);
        - ``success``: ``bool`` no collision so far in this episode;
        - ``add_rate``: ``float32`` the episode's add rate.
        """
        moved, is_completed = self.move_cars(state, actions)
        arrivals = self.sample_arrivals(key, moved, params)
        return self._finish(moved, is_completed, arrivals, params)

    def _finish(
        self,
        state: TrafficJunctionState,
        is_completed: jax.Array,
        arrivals: Arrivals,
        params: TrafficJunctionParams,
    ):
        n = self.num_cars
        routes = jnp.asarray(self.route_cells)
        slots = jnp.arange(n, dtype=jnp.int32)
        # hit[e, i]: entry e places a car in slot i; a later entry wins a tie
        hit = arrivals.added[:, None] & (arrivals.slot[:, None] == slots[None, :])
        arrive = jnp.any(hit, axis=0)
        entry_idx = jnp.arange(self.n_entries, dtype=jnp.int32)
        last_entry = jnp.max(jnp.where(hit, entry_idx[:, None], -1), axis=0)
        new_route = arrivals.route[jnp.clip(last_entry, 0, self.n_entries - 1)]
        start = routes[jnp.clip(new_route, 0, self.npath - 1), 0]
        state = state.replace(
            alive=state.alive | arrive,
            route_id=jnp.where(arrive, new_route, state.route_id),
            route_pos=jnp.where(arrive, 0, state.route_pos),
            car_loc=jnp.where(arrive[:, None], start, state.car_loc),
        )

        # collisions: two or more alive cars on the same cell (dead slots sit
        # at (0, 0), which is never a road cell, so they never collide)
        flat = state.car_loc[:, 0] * self.size + state.car_loc[:, 1]
        same = (flat[:, None] == flat[None, :]) & state.alive[:, None] & state.alive[None, :]
        same = same & ~jnp.eye(n, dtype=bool)
        crash = jnp.any(same, axis=1)
        reward = TIMESTEP_PENALTY * state.wait.astype(jnp.float32) + jnp.where(crash, CRASH_PENALTY, 0.0)
        reward = jnp.where(state.alive, reward, 0.0).astype(jnp.float32)
        has_failed = state.has_failed | jnp.any(crash)
        state = state.replace(has_failed=has_failed, step=state.step + 1)

        obs = self.observe(state)
        info = {
            "alive": state.alive,
            "is_completed": is_completed,
            "crashes": jnp.sum(crash.astype(jnp.int32)),
            "success": ~has_failed,
            "add_rate": state.add_rate,
        }
        terminated = jnp.zeros((), bool)
        truncated = state.step >= params.max_steps
        return {"agents": obs}, state, {"agents": reward}, terminated, truncated, info

    # ------------------------------------------------------------ observation
    def observe(self, state: TrafficJunctionState) -> jax.Array:
        """``float32[N, obs_dim]`` observation of every slot, in this env's layout."""
        return self.observe_compact(state) if self.compact_obs else self.observe_onehot(state)

    def _window_cells(self, state: TrafficJunctionState) -> tuple[jax.Array, jax.Array]:
        """``(window [N, K], count float32[N, K])``: each slot's window cells as
        flat padded-grid indices, and the number of slots (alive or dead, as
        in the original) on each of them."""
        v, p = self.vision, self._padded_size
        loc = state.car_loc
        # flat padded-grid index of every slot's cell; a car's window starts
        # (top-left) at its own unpadded coordinates in the padded grid
        cell = (loc[:, 0] + v) * p + (loc[:, 1] + v)
        corner = loc[:, 0] * p + loc[:, 1]
        window = corner[:, None] + jnp.asarray(self.window_offsets)[None, :]  # [N, K]
        count = jnp.sum(window[:, :, None] == cell[None, None, :], axis=-1).astype(jnp.float32)
        return window, count

    def _scalars(self, state: TrafficJunctionState) -> tuple[jax.Array, jax.Array]:
        """``(last_act / (A − 1), route_id / (npath − 1))``, each ``float32[N]``."""
        return (
            state.last_act.astype(jnp.float32) / (NUM_ACTIONS - 1),
            state.route_id.astype(jnp.float32) / (self.npath - 1),
        )

    def observe_onehot(self, state: TrafficJunctionState) -> jax.Array:
        """``float32[N, onehot_dim]``: IC3Net's one-hot observation (zeros when dead)."""
        loc = state.car_loc
        _, count = self._window_cells(state)
        act, route = self._scalars(state)
        e_act = jnp.zeros((self.onehot_dim,), jnp.float32).at[0].set(1.0)
        e_route = jnp.zeros((self.onehot_dim,), jnp.float32).at[1].set(1.0)
        obs = (
            jnp.asarray(self.obs_table)[loc[:, 0] * self.size + loc[:, 1]]
            + act[:, None] * e_act
            + route[:, None] * e_route
            + jnp.sum(count[:, :, None] * jnp.asarray(self.count_mask)[None], axis=1)
        )
        if self.route_onehot:
            rid = jnp.clip(state.route_id, 0, self.npath - 1)
            obs = obs + jax.nn.one_hot(self.ic3net_dim + rid, self.onehot_dim, dtype=jnp.float32)
        return jnp.where(state.alive[:, None], obs, 0.0)

    def observe_compact(self, state: TrafficJunctionState) -> jax.Array:
        """``float32[N, 2 + 2K]``: ``[last_act / (A − 1), route_id / (npath − 1),
        label of window cell 0 … K−1, car count on window cell 0 … K−1]``.

        The same information as the one-hot layout in ``2 + 2K`` numbers
        instead of ``2 + K·vocab_size`` (4 instead of 149 on the hard junction
        at vision 0): labels are integers in ``[0, vocab_size)`` stored as
        floats, and a dead slot is ``[0, 0, -1 …, 0 …]``. A first dense layer
        could read it as a gather of the kernel rows the one-hot entries
        select: the models do (``PreEncoder`` with the layout of
        :meth:`compact_layout`); :meth:`expand_observation` is the reference."""
        window, count = self._window_cells(state)
        act, route = self._scalars(state)
        labels = jnp.asarray(self.padded_labels.ravel())[window].astype(jnp.float32)  # [N, K]
        parts = [act[:, None], route[:, None], labels, count]
        if self.route_onehot:
            parts.append(state.route_id[:, None].astype(jnp.float32))
        obs = jnp.concatenate(parts, axis=-1)
        return jnp.where(state.alive[:, None], obs, self._dead_observation())

    def compact_layout(self) -> dict[str, Any] | None:
        """How the compact layout stands for the one-hot one, as plain data
        (the fields of ``sarnet_jax.models.layers.ObsLayout``), or None when
        this env emits the one-hot layout (overrides
        :meth:`MultiAgentEnv.compact_layout`).

        Columns ``0, 1`` (last action, route) scale one-hot entries ``0, 1``;
        window cell ``k``'s label (column ``2 + k``) selects one of the
        ``vocab_size`` entries of block ``k`` (at ``2 + k·vocab_size``), and its
        car count (column ``2 + K + k``) scales that block's car entry."""
        if not self.compact_obs:
            return None
        k, vocab = self.window**2, self.vocab_size
        blocks = [2 + i * vocab for i in range(k)]
        indexed = tuple((2 + i, b, vocab) for i, b in enumerate(blocks))
        if self.route_onehot:
            indexed += ((2 + 2 * k, self.ic3net_dim, self.npath),)
        return {
            "width": self.obs_dim,
            "onehot_dim": self.onehot_dim,
            "scaled": ((0, 0), (1, 1)) + tuple((2 + k + i, b + self.car_class) for i, b in enumerate(blocks)),
            "indexed": indexed,
        }

    def _dead_observation(self) -> jax.Array:
        """``float32[obs_dim]``: what a dead slot observes in this env's layout."""
        if not self.compact_obs:
            return jnp.zeros((self.obs_dim,), jnp.float32)
        k = self.window**2
        parts = [jnp.zeros((2,)), jnp.full((k,), -1.0), jnp.zeros((k,))]
        if self.route_onehot:
            parts.append(jnp.full((1,), -1.0))
        return jnp.concatenate(parts).astype(jnp.float32)

    def expand_observation(self, obs: jax.Array) -> jax.Array:
        """``float32[..., 2 + 2K] -> float32[..., onehot_dim]``: a compact
        observation in IC3Net's one-hot layout, equal bit for bit to what
        :meth:`observe_onehot` gives for the same state."""
        k, vocab = self.window**2, self.vocab_size
        if obs.shape[-1] != self.compact_dim:
            raise ValueError(
                f"{self.name}: a compact observation has {self.compact_dim} entries, got shape {obs.shape}"
            )
        labels = obs[..., 2 : 2 + k].astype(jnp.int32)
        count = obs[..., 2 + k : 2 + 2 * k]
        window = jax.nn.one_hot(labels, vocab, dtype=jnp.float32)  # label -1 (dead): all zeros
        window = window + count[..., None] * jax.nn.one_hot(self.car_class, vocab, dtype=jnp.float32)
        parts = [obs[..., :2], window.reshape(*obs.shape[:-1], k * vocab)]
        if self.route_onehot:  # route -1 (dead): all zeros
            parts.append(jax.nn.one_hot(obs[..., 2 + 2 * k].astype(jnp.int32), self.npath, dtype=jnp.float32))
        return jnp.concatenate(parts, axis=-1)
