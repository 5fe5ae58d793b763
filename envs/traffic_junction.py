"""Traffic junction, a pure-JAX rewrite exact to IC3Net's ``TrafficJunctionEnv``.

The behaviour follows ``ic3net-envs`` (IC3Net/IC3Net @ 69b7e0c), which IC3Net,
MAGIC and SARNet all use; ``shared/reference/traffic_junction.md`` §1 is the
specification and the recorded traces in ``tests/fixtures/tj_*.json`` are
replayed bit-for-bit by the tests.

Up to ``num_cars`` cars (one slot each, the team ``"agents"``) drive along
fixed routes through a junction grid. Each step a car either presses GAS
(action 0, advance one cell along its route) or BRAKE (action 1, stay); any
other integer (negative, or 2 and above: outside the ``Discrete(2)`` space)
is taken as BRAKE, the safe action (the original accepted such values as an
unlabelled stay that left ``last_act`` unchanged; valid actions, and so the
recorded traces, behave exactly as there). New
cars enter at each entry point with probability ``add_rate``. Cars that share a
cell crash (−10 each); every alive car pays ``−0.01 · wait`` per step, where
``wait`` is the number of steps since it entered. Episodes have a fixed length
(``max_steps``), never terminate early, and start with no car on the grid.

One step, in the original order (``step_with_arrivals`` is the deterministic
transition, ``sample_arrivals`` the only randomness):

1. Action phase (``move_cars``): every alive car counts one more step of
   ``wait``; BRAKE sets ``last_act = 1``; GAS advances ``route_pos`` and, after
   ``len(route)`` GAS actions (i.e. one GAS on the last cell), the car exits:
   it becomes dead at (0, 0) with ``wait = 0`` and ``is_completed = 1`` and its
   ``last_act`` is left as it was; otherwise it moves and ``last_act = 0``.
2. Arrivals, entry by entry in the fixed entry order: while fewer than
   ``num_cars`` cars are alive, with probability ``add_rate`` a uniformly random
   dead slot enters on a uniformly random route of that entry (at most one car
   per entry per step). A slot that exited in this step can re-enter in the same
   step; it then has ``is_completed = 1`` and ``alive = 1``.
3. Observation of the post-arrival state.
4. Rewards and collisions of the post-arrival state (so a car that enters onto
   a cell held by a braking car crashes at once). ``has_failed`` is sticky and
   ``success = not has_failed``.

Observation per slot (IC3Net's ``vocab_type='bool'``), ``float32[obs_dim]`` with
``obs_dim = 2 + (2·vision+1)² · vocab_size``::

    [last_act / (2 − 1), route_id / (npath − 1), window.flatten()]

``window`` is the ``(2v+1, 2v+1, vocab_size)`` block, centred on the car, of
the one-hot label grid padded by ``vision`` cells of ``OUTSIDE``; channel
``CAR_CLASS`` holds the *number* of car slots on each cell (dead slots are
counted at (0, 0), as in the original). Dead slots observe all zeros. With
vision 0 this is ``[last_act, route_norm, one_hot(label) + count·e_CAR]`` and
``obs_dim`` is 17 / 61 / 149 for easy-6 / medium-14 / hard-18.

Cell labels (the one-hot index of a cell) come from numbering the road blocks
row-major, block after block, with later blocks overwriting earlier ones at the
junctions. ``BASE`` (= ``OUTSIDE_CLASS``) is ``2·dim``, ``4·dim`` or ``8·dim``
for easy / medium / hard, with the *un-enlarged* ``dim``; ``CAR_CLASS = BASE+2``.
Label quirks reproduced on purpose: on easy the labels run to ``2·dim+1`` while
``BASE = 2·dim``, so the second-to-last cell of the vertical road has the
``OUTSIDE`` label and the last one label ``BASE+1``; the easy junction cell has
the vertical road's label. ``route_id/(npath−1)`` is in ``{0, 1}`` on easy.

Grids and routes (square, ``dim`` from the factory):

- easy: ``(dim+1)²`` grid, one-way roads on row and column ``(dim+1)//2``;
  entries TOP, LEFT, one straight route each (``npath = 2``).
- medium: ``dim²`` grid, two two-way roads (rows/cols ``dim/2−1, dim/2``),
  right-hand traffic; entries TOP, BOTTOM, LEFT, RIGHT with routes (straight,
  right, left) each (``npath = 12``).
- hard: ``dim²`` grid, four two-way roads (rows/cols ``dim/3−2, dim/3−1`` and
  ``2dim/3, 2dim/3+1``), four junctions; 8 entries (TOP-left, TOP-right,
  LEFT-top, LEFT-bottom, BOTTOM-left, BOTTOM-right, RIGHT-top, RIGHT-bottom)
  with 7 routes each (``npath = 56``): a decision (straight / right / left) at
  the first junction and, if the route meets another junction, a second
  decision there; after two decisions the car goes straight.

Route ``k`` of entry ``e`` has global id ``e · routes_per_entry + k``.

Add-rate curriculum (IC3Net's ``curriculum``): ``EnvParams.epoch`` selects an
entry of ``EnvParams.add_rate_schedule`` (tabulated in float64 by the factory,
with the original's float accumulation and floor to 0.01, so easy 0.1 → 0.3
over epochs 250 → 1250 ends at 0.29). The rate is latched into the state at
``reset``: as in the original, a new epoch takes effect at the next episode.
A trainer sets it with ``params.replace(epoch=jnp.int32(e))``.
"""

from __future__ import annotations

import math
from dataclasses import field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import EnvParams, EnvState, MultiAgentEnv
from envs.registry import register
from envs.spaces import Box, Discrete

GAS = 0
BRAKE = 1
NUM_ACTIONS = 2
TIMESTEP_PENALTY = -0.01
CRASH_PENALTY = -10.0

DIFFICULTIES = ("easy", "medium", "hard")
#: number of one-way lanes entering the grid (entry points) per difficulty
_N_ENTRIES = {"easy": 2, "medium": 4, "hard": 8}
#: BASE = _BASE_FACTOR · 2 · dim (IC3Net's ``base``; un-enlarged dim on easy)
_BASE_FACTOR = {"easy": 1, "medium": 2, "hard": 4}
#: README defaults: dim, num_cars, max_steps; add rate = the curriculum's final
#: value (IC3Net README), used fixed when no rate is given
_DEFAULTS = {
    "easy": dict(dim=6, num_cars=5, max_steps=20, add_rate=0.3),
    "medium": dict(dim=14, num_cars=10, max_steps=40, add_rate=0.2),
    "hard": dict(dim=18, num_cars=20, max_steps=80, add_rate=0.05),
}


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
    add_rate_schedule: jax.Array = field(
        default_factory=lambda: jnp.asarray([0.3], jnp.float32)
    )
    epoch: jax.Array = field(default_factory=lambda: jnp.asarray(0, jnp.int32))

    def add_rate(self) -> jax.Array:
        """The add rate the curriculum gives at ``self.epoch`` (float32 scalar)."""
        k = self.add_rate_schedule.shape[-1]
        return self.add_rate_schedule[..., jnp.clip(self.epoch, 0, k - 1)]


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


# --------------------------------------------------------------------------- #
# Static structure: label grid and routes
# --------------------------------------------------------------------------- #
def _road_blocks(difficulty: str, size: int) -> list[tuple[slice, slice]]:
    """Road blocks (row slice, col slice) in IC3Net's labelling order."""
    h = w = size
    full = slice(0, size)
    if difficulty == "easy":
        return [(slice(h // 2, h // 2 + 1), full), (full, slice(w // 2, w // 2 + 1))]
    if difficulty == "medium":
        return [(slice(h // 2 - 1, h // 2 + 1), full), (full, slice(w // 2 - 1, w // 2 + 1))]
    a, b = h // 3 - 2, 2 * h // 3
    return [
        (slice(a, a + 2), full),
        (slice(b, b + 2), full),
        (full, slice(a, a + 2)),
        (full, slice(b, b + 2)),
    ]


def build_label_grid(difficulty: str, size: int, outside: int) -> np.ndarray:
    """``int32[size, size]`` one-hot index of every cell (unpadded).

    Each road block is numbered row-major, continuing across blocks; later
    blocks overwrite earlier ones where they cross (the junctions)."""
    grid = np.full((size, size), outside, np.int32)
    start = 0
    for rows, cols in _road_blocks(difficulty, size):
        block = grid[rows, cols]
        grid[rows, cols] = np.arange(start, start + block.size).reshape(block.shape)
        start += block.size
    return grid


def _right(heading: tuple[int, int]) -> tuple[int, int]:
    # rows grow downwards: S=(1,0) -> W=(0,-1) -> N=(-1,0) -> E=(0,1) -> S
    return (heading[1], -heading[0])


def _left(heading: tuple[int, int]) -> tuple[int, int]:
    return (-heading[1], heading[0])


def build_routes(difficulty: str, dim: int) -> list[list[list[tuple[int, int]]]]:
    """Routes per entry point, in IC3Net's entry and route order.

    Returns ``routes[entry][k]``: the list of (row, col) cells of route ``k`` of
    ``entry``, from the entry cell to the exit cell.

    Medium and hard roads are two lanes wide with right-hand traffic: on a
    horizontal road (rows r, r+1) row r runs west and row r+1 east; on a
    vertical road (cols c, c+1) col c runs south and col c+1 north. A route
    follows its lane; at a junction it goes straight, or turns into the lane
    of the crossing road that heads right / left of it, at the cell where the
    two lanes cross (the near cell for a right turn, the far one for a left).
    Route order per entry: first decision straight, right, left; for each, the
    second decision straight, right, left at the next junction, or a single
    route if the lane leads out of the grid without another junction.
    """
    if difficulty == "easy":
        size = dim + 1
        mid = size // 2
        top = [(r, mid) for r in range(size)]
        left = [(mid, c) for c in range(size)]
        return [[top], [left]]

    size = dim
    if difficulty == "medium":
        road_starts = [size // 2 - 1]
        n_decisions = 1
    else:
        road_starts = [size // 3 - 2, 2 * size // 3]
        n_decisions = 2
    south, north, east, west = (1, 0), (-1, 0), (0, 1), (0, -1)

    def lane(heading: tuple[int, int], road: int) -> int:
        """The fixed coordinate of the lane of ``road`` that runs ``heading``
        (its row for E/W headings, its column for N/S)."""
        return road + (1 if heading in (east, north) else 0)

    # Entry lanes: (heading, road index); the entry cell is the lane's border cell.
    if difficulty == "medium":
        entries = [(south, 0), (north, 0), (east, 0), (west, 0)]
    else:
        entries = [
            (south, 0), (south, 1), (east, 0), (east, 1),
            (north, 0), (north, 1), (west, 0), (west, 1),
        ]

    def entry_cell(heading: tuple[int, int], road: int) -> tuple[int, int]:
        fixed = lane(heading, road_starts[road])
        border = 0 if heading in (south, east) else size - 1
        return (border, fixed) if heading[0] != 0 else (fixed, border)

    def drive(start: tuple[int, int], heading: tuple[int, int], decisions: list[str]):
        """Follow the lane from ``start`` taking ``decisions`` at the junctions
        met in turn (straight after they run out); returns (cells, number of
        decisions used)."""
        cells = [start]
        pos = start
        used = 0

        def advance_to(axis: int, coord: int) -> None:
            nonlocal pos
            while pos[axis] != coord:
                pos = (pos[0] + heading[0], pos[1] + heading[1])
                cells.append(pos)

        while True:
            axis = 0 if heading[0] != 0 else 1  # the coordinate that changes
            sign, here = heading[axis], pos[axis]
            # crossing roads strictly ahead; the one being crossed is excluded
            ahead = [s for s in road_starts if not s <= here <= s + 1 and (s - here) * sign > 0]
            if not ahead:
                advance_to(axis, size - 1 if sign > 0 else 0)
                return cells, used
            road = min(ahead, key=lambda s: abs(s - here))
            decision = decisions[used] if used < len(decisions) else "straight"
            used = min(used + 1, len(decisions))
            if decision == "straight":
                advance_to(axis, road + 1 if sign > 0 else road)
            else:
                new_heading = _right(heading) if decision == "right" else _left(heading)
                advance_to(axis, lane(new_heading, road))
                heading = new_heading

    choices = ["straight", "right", "left"]
    routes = []
    for heading, road in entries:
        start = entry_cell(heading, road)
        paths = []
        for first in choices:
            for second in choices[: (3 if n_decisions == 2 else 1)]:
                cells, used = drive(start, heading, [first, second][:n_decisions])
                paths.append(cells)
                if used == 1:
                    break
        routes.append(paths)
    return routes


def add_rate_schedule(
    add_rate_min: float, add_rate_max: float, curr_start: int, curr_end: int
) -> np.ndarray:
    """``float64[K]``: the add rate after ``reset(epoch=e)`` for ``e = 0..K−1``.

    Replicates IC3Net's ``curriculum``: applied only when
    ``curr_end > curr_start`` and ``add_rate_max > add_rate_min``; epoch 0 never
    updates; each epoch ``curr_start <= e < curr_end`` adds
    ``(max − min)/(curr_end − curr_start)`` to an exact rate accumulated in
    float64, and the rate is ``0.01 · (exact // 0.01)``. Assumes ``reset`` is
    called at every epoch (IC3Net's trainer does). Later epochs keep the last
    entry."""
    rate = exact = float(add_rate_min)
    if not (curr_end - curr_start > 0 and add_rate_max - add_rate_min > 0):
        return np.asarray([rate], np.float64)
    step = (add_rate_max - add_rate_min) / (curr_end - curr_start)
    out = [rate]
    for epoch in range(1, int(curr_end) + 1):
        if curr_start <= epoch < curr_end:
            exact = exact + step
            rate = 0.01 * (exact // 0.01)
        out.append(rate)
    return np.asarray(out, np.float64)


# --------------------------------------------------------------------------- #
# Environment
# --------------------------------------------------------------------------- #
class TrafficJunction(MultiAgentEnv[TrafficJunctionState, TrafficJunctionParams]):
    """IC3Net's traffic junction (see the module docstring for the semantics).

    Static structure only: difficulty, grid, routes, vision and slot count.
    Observations ``{"agents": float32[N, obs_dim]}``, actions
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
    ):
        """``num_cars``/``dim`` default per difficulty (5/6, 10/14, 20/18);
        ``default_params`` (used when ``reset``/``step`` get no params) default
        to the difficulty's ``max_steps`` and fixed add rate. Prefer
        ``make_traffic_junction``, which also validates the add-rate settings."""
        if difficulty in _DEFAULTS:
            num_cars = _DEFAULTS[difficulty]["num_cars"] if num_cars is None else num_cars
            dim = _DEFAULTS[difficulty]["dim"] if dim is None else dim
        _check_structure(difficulty, num_cars, dim, vision)
        self.difficulty = difficulty
        self.num_cars = int(num_cars)
        self.dim = int(dim)
        self.vision = int(vision)
        self.size = dim + 1 if difficulty == "easy" else dim
        self.base = _BASE_FACTOR[difficulty] * 2 * dim
        self.outside_class = self.base
        self.car_class = self.base + 2
        self.vocab_size = self.base + 3
        self.n_entries = _N_ENTRIES[difficulty]
        self.npath = math.perm(self.n_entries, 2)
        self.window = 2 * vision + 1
        self.obs_dim = 2 + self.window**2 * self.vocab_size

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
            table[i, len(p):] = p[-1]  # padding, never read
        #: ``int32[npath, max_len, 2]`` route cells, padded with the exit cell
        self.route_cells = table
        #: ``int32[size, size]`` unpadded label grid
        self.label_grid = build_label_grid(difficulty, self.size, self.outside_class)
        #: ``int32[size+2v, size+2v]`` label grid padded with OUTSIDE
        self.padded_labels = np.pad(
            self.label_grid, vision, constant_values=self.outside_class
        )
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
        table = np.zeros((self.size, self.size, self.obs_dim), np.float32)
        for r in range(self.size):
            for c in range(self.size):
                table[r, c, 2:] = onehot[r : r + self.window, c : c + self.window].ravel()
        #: ``float32[size², obs_dim]`` observation of a lone car with
        #: ``last_act = route_id = 0`` on each cell, car counts left out
        self.obs_table = table.reshape(self.size**2, self.obs_dim)
        #: ``float32[K, obs_dim]`` where window cell k's car count goes
        self.count_mask = np.zeros((k, self.obs_dim), np.float32)
        self.count_mask[np.arange(k), 2 + np.arange(k) * self.vocab_size + self.car_class] = 1.0
        self._padded_size = padded_size
        if default_params is None:
            default_params = TrafficJunctionParams(
                max_steps=_DEFAULTS[difficulty]["max_steps"],
                add_rate_schedule=jnp.asarray([_DEFAULTS[difficulty]["add_rate"]], jnp.float32),
            )
        self._default_params = default_params

    # ----------------------------------------------------------------- structure
    def num_agents(self, team: str) -> int:
        self._check_team(team)
        return self.num_cars

    def observation_space(self, team: str) -> Box:
        self._check_team(team)
        # one-hot entries and normalised scalars are in [0, 1]; the car-count
        # channel can reach num_cars when every car sits on one cell
        return Box(0.0, float(max(1, self.num_cars)), (self.obs_dim,), jnp.float32)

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
        # no car exists at reset, so every slot observes zeros (== observe(state))
        return {"agents": jnp.zeros((n, self.obs_dim), jnp.float32)}, state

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

    def sample_arrivals(
        self, key: jax.Array, state: TrafficJunctionState, params: TrafficJunctionParams
    ) -> Arrivals:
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
        order = jnp.argsort(priority).astype(jnp.int32)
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
        reward = TIMESTEP_PENALTY * state.wait.astype(jnp.float32) + jnp.where(
            crash, CRASH_PENALTY, 0.0
        )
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
        """``float32[N, obs_dim]`` observation of every slot (zeros when dead)."""
        v, p = self.vision, self._padded_size
        loc = state.car_loc
        # flat padded-grid index of every slot's cell; a car's window starts
        # (top-left) at its own unpadded coordinates in the padded grid
        cell = (loc[:, 0] + v) * p + (loc[:, 1] + v)
        corner = loc[:, 0] * p + loc[:, 1]
        window = corner[:, None] + jnp.asarray(self.window_offsets)[None, :]  # [N, K]
        # number of slots (alive or dead, as in the original) on each window cell
        count = jnp.sum(window[:, :, None] == cell[None, None, :], axis=-1).astype(jnp.float32)
        e_act = jnp.zeros((self.obs_dim,), jnp.float32).at[0].set(1.0)
        e_route = jnp.zeros((self.obs_dim,), jnp.float32).at[1].set(1.0)
        obs = (
            jnp.asarray(self.obs_table)[loc[:, 0] * self.size + loc[:, 1]]
            + (state.last_act.astype(jnp.float32) / (NUM_ACTIONS - 1))[:, None] * e_act
            + (state.route_id.astype(jnp.float32) / (self.npath - 1))[:, None] * e_route
            + jnp.sum(count[:, :, None] * jnp.asarray(self.count_mask)[None], axis=1)
        )
        return jnp.where(state.alive[:, None], obs, 0.0)


# --------------------------------------------------------------------------- #
# Validation and factory
# --------------------------------------------------------------------------- #
def _check_structure(difficulty: Any, num_cars: Any, dim: Any, vision: Any) -> None:
    if difficulty not in DIFFICULTIES:
        raise ValueError(
            f"traffic_junction: difficulty must be one of {DIFFICULTIES}, got {difficulty!r}"
        )
    for name, value, low in (("num_cars", num_cars, 1), ("dim", dim, 1), ("vision", vision, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(
                f"traffic_junction: {name} must be an integer >= {low}, got {value!r}"
            )
    if difficulty in ("easy", "medium"):
        if dim % 2 != 0:
            raise ValueError(
                f"traffic_junction: dim must be even for difficulty {difficulty!r}, got {dim}"
            )
        if dim < 4 + vision:
            raise ValueError(
                f"traffic_junction: dim must be >= 4 + vision = {4 + vision} for difficulty "
                f"{difficulty!r} (the original's limit), got dim={dim}"
            )
    else:
        if dim < 9 or dim % 3 != 0:
            raise ValueError(
                f"traffic_junction: dim must be a multiple of 3 and >= 9 for difficulty "
                f"'hard', got {dim}"
            )


def _check_rate(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"traffic_junction: {name} must be a number in [0, 1], got {value!r}")
    if not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"traffic_junction: {name} must be in [0, 1], got {value}")
    return float(value)


def make_traffic_junction(
    difficulty: str = "easy",
    num_cars: int | None = None,
    dim: int | None = None,
    vision: int = 0,
    add_rate: float | None = None,
    add_rate_min: float | None = None,
    add_rate_max: float | None = None,
    curr_start: int = 0,
    curr_end: int = 0,
    max_steps: int | None = None,
) -> tuple[TrafficJunction, TrafficJunctionParams]:
    """Build the environment and its params.

    Defaults per difficulty (IC3Net README): easy dim 6 (7×7 grid), 5 cars,
    20 steps; medium dim 14, 10 cars, 40 steps; hard dim 18, 20 cars, 80 steps.

    The add rate is either fixed (``add_rate``) or a curriculum from
    ``add_rate_min`` to ``add_rate_max`` over epochs ``curr_start`` →
    ``curr_end`` (see ``add_rate_schedule``); with neither, it is fixed at the
    curriculum's final value: 0.3 / 0.2 / 0.05. Giving ``add_rate`` together
    with ``add_rate_min``/``add_rate_max`` is an error, as is
    ``add_rate_max < add_rate_min`` (the original silently disables the
    curriculum then; IC3Net's README medium line has that typo).
    """
    if difficulty not in DIFFICULTIES:
        raise ValueError(
            f"traffic_junction: difficulty must be one of {DIFFICULTIES}, got {difficulty!r}"
        )
    defaults = _DEFAULTS[difficulty]
    num_cars = defaults["num_cars"] if num_cars is None else num_cars
    dim = defaults["dim"] if dim is None else dim
    max_steps = defaults["max_steps"] if max_steps is None else max_steps
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"traffic_junction: max_steps must be an integer >= 1, got {max_steps!r}")
    for name, value in (("curr_start", curr_start), ("curr_end", curr_end)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"traffic_junction: {name} must be an integer >= 0, got {value!r}")
    if curr_end < curr_start:
        raise ValueError(
            f"traffic_junction: curr_end ({curr_end}) must be >= curr_start ({curr_start})"
        )

    if add_rate is not None:
        if add_rate_min is not None or add_rate_max is not None:
            raise ValueError(
                "traffic_junction: give either add_rate (fixed) or add_rate_min/add_rate_max "
                "(curriculum), not both"
            )
        schedule = np.asarray([_check_rate("add_rate", add_rate)])
    elif add_rate_min is None and add_rate_max is None:
        schedule = np.asarray([defaults["add_rate"]])
    else:
        if add_rate_min is None or add_rate_max is None:
            raise ValueError(
                "traffic_junction: a curriculum needs both add_rate_min and add_rate_max"
            )
        lo = _check_rate("add_rate_min", add_rate_min)
        hi = _check_rate("add_rate_max", add_rate_max)
        if hi < lo:
            raise ValueError(
                f"traffic_junction: add_rate_max ({hi}) must be >= add_rate_min ({lo})"
            )
        schedule = add_rate_schedule(lo, hi, curr_start, curr_end)

    params = TrafficJunctionParams(
        max_steps=int(max_steps),
        add_rate_schedule=jnp.asarray(schedule, jnp.float32),
        epoch=jnp.asarray(0, jnp.int32),
    )
    env = TrafficJunction(difficulty, num_cars, dim, vision, default_params=params)
    return env, params


def _preset(difficulty: str, num_cars: int, add_rate: float):
    def factory(**overrides: Any):
        kwargs: dict[str, Any] = dict(
            difficulty=difficulty, num_cars=num_cars, vision=0, add_rate=add_rate
        )
        if "add_rate_min" in overrides or "add_rate_max" in overrides:
            kwargs.pop("add_rate")
        kwargs.update(overrides)
        return make_traffic_junction(**kwargs)

    return factory


register("traffic_junction", make_traffic_junction)
#: the SARNet paper's three settings (vision 0, fixed add rates). tj6 is
#: SARNet's own TJ command (easy, 6 cars, add rate 0.3 fixed); tj10/tj20 use
#: IC3Net's medium/hard settings at the final curriculum add rate (0.2 / 0.05,
#: also MAGIC's fixed rates), since SARNet gives its TJ6 rate as the easy
#: curriculum's maximum and no command for N = 10, 20.
register("tj6", _preset("easy", 6, 0.3))
register("tj10", _preset("medium", 10, 0.2))
register("tj20", _preset("hard", 20, 0.05))

__all__ = [
    "Arrivals",
    "TrafficJunction",
    "TrafficJunctionParams",
    "TrafficJunctionState",
    "add_rate_schedule",
    "build_label_grid",
    "build_routes",
    "make_traffic_junction",
]
