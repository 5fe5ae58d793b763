"""The traffic junction's static structure, in numpy: the action and reward
constants, the per-difficulty defaults, the label grid, the routes and the
add-rate curriculum table (semantics: the package docstring)."""

from __future__ import annotations

from typing import Any

import numpy as np

GAS = 0
BRAKE = 1
NUM_ACTIONS = 2
TIMESTEP_PENALTY = -0.01
CRASH_PENALTY = -10.0

DIFFICULTIES = ("easy", "medium", "hard")
#: number of one-way lanes entering the grid (entry points) per difficulty
N_ENTRIES = {"easy": 2, "medium": 4, "hard": 8}
#: BASE = BASE_FACTOR · 2 · dim (IC3Net's ``base``; un-enlarged dim on easy)
BASE_FACTOR = {"easy": 1, "medium": 2, "hard": 4}
#: README defaults: dim, num_cars, max_steps; add rate = the curriculum's final
#: value (IC3Net README), used fixed when no rate is given
DEFAULTS = {
    "easy": dict(dim=6, num_cars=5, max_steps=20, add_rate=0.3),
    "medium": dict(dim=14, num_cars=10, max_steps=40, add_rate=0.2),
    "hard": dict(dim=18, num_cars=20, max_steps=80, add_rate=0.05),
}


def _check_sizes(difficulty: str, num_cars: Any, dim: Any, vision: Any) -> None:
    for name, value, low in (("num_cars", num_cars, 1), ("dim", dim, 1), ("vision", vision, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"traffic_junction: {name} must be an integer >= {low}, got {value!r}")
    if difficulty in ("easy", "medium"):
        if dim % 2 != 0:
            raise ValueError(f"traffic_junction: dim must be even for difficulty {difficulty!r}, got {dim}")
        if dim < 4 + vision:
            raise ValueError(
                f"traffic_junction: dim must be >= 4 + vision = {4 + vision} for difficulty "
                f"{difficulty!r} (the original's limit), got dim={dim}"
            )
    else:
        if dim < 9 or dim % 3 != 0:
            raise ValueError(f"traffic_junction: dim must be a multiple of 3 and >= 9 for difficulty 'hard', got {dim}")


def resolve_structure(difficulty: Any, num_cars: Any = None, dim: Any = None, vision: Any = 0) -> tuple[int, int, int]:
    """``(num_cars, dim, vision)`` with the difficulty's defaults (:data:`DEFAULTS`)
    for the ones not given, checked against the original's size rules (an even
    ``dim`` ≥ 4 + vision on easy and medium, a multiple of 3 ≥ 9 on hard)."""
    if difficulty not in DIFFICULTIES:
        raise ValueError(f"traffic_junction: difficulty must be one of {DIFFICULTIES}, got {difficulty!r}")
    num_cars = DEFAULTS[difficulty]["num_cars"] if num_cars is None else num_cars
    dim = DEFAULTS[difficulty]["dim"] if dim is None else dim
    _check_sizes(difficulty, num_cars, dim, vision)
    return int(num_cars), int(dim), int(vision)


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
            (south, 0),
            (south, 1),
            (east, 0),
            (east, 1),
            (north, 0),
            (north, 1),
            (west, 0),
            (west, 1),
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


def add_rate_schedule(add_rate_min: float, add_rate_max: float, curr_start: int, curr_end: int) -> np.ndarray:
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
