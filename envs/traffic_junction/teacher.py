"""What lies ahead of every car, and a centralised rule that yields on it.

Both read the whole junction state (every car's cell, route and progress), so
no car could compute them from its own observation; they serve as labels and
as a teacher in training (``ReinforceConfig.teacher``: a privileged signal of
centralised training, never an input at execution) and as the diagnostics'
reference policy (``experiments/tj_crashes.py``). Everything is ``jnp`` and
takes any leading axes, so it runs inside a jitted, vmapped rollout.

Shapes: ``N`` car slots; ``[..., N]`` any leading (environment, time) axes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def next_cells(env: Any, car_loc, alive, route_id, route_pos) -> dict[str, jax.Array]:
    """Flat cell indices ``int[..., N]`` of every car's ``current`` cell and of
    the ``next`` cell of its route, and ``last: bool[..., N]``, whether its next
    GAS is the exit (dead slots: clipped indices, ``last`` False)."""
    size = env.size
    cells = jnp.asarray(env.route_cells)
    lengths = jnp.asarray(env.route_lengths)
    rid = jnp.clip(route_id, 0, cells.shape[0] - 1)
    pos = jnp.clip(route_pos, 0, cells.shape[1] - 1)
    nxt = cells[rid, jnp.minimum(pos + 1, lengths[rid] - 1)]
    return {
        "current": car_loc[..., 0] * size + car_loc[..., 1],
        "next": nxt[..., 0] * size + nxt[..., 1],
        "last": alive & (pos + 1 >= lengths[rid]),
    }


def next_cell_conflicts(env: Any, car_loc, alive, route_id, route_pos) -> dict[str, jax.Array]:
    """What lies ahead of every car under GAS, ``bool[..., N]`` each:

    - ``occupied``: an alive car stands on the next cell of the car's route
      (False on the route's last cell, whose next move is the exit);
    - ``contested``: another alive car, on another cell now, would enter the
      same next cell if both pressed GAS: a crash only a brake avoids (the
      junction's crossing conflicts and the merges after a turn)."""
    ahead = next_cells(env, car_loc, alive, route_id, route_pos)
    nxt, flat = ahead["next"], ahead["current"]
    moving = alive & ~ahead["last"]
    occupied = ((nxt[..., :, None] == flat[..., None, :]) & alive[..., None, :]).any(-1) & moving
    contested = (
        (nxt[..., :, None] == nxt[..., None, :])
        & moving[..., :, None]
        & moving[..., None, :]
        & (flat[..., :, None] != flat[..., None, :])
    ).any(-1)
    return {"occupied": occupied, "contested": contested}


def yield_rule(env: Any, state: Any) -> jax.Array:
    """``int32[..., N]``: the actions (0 GAS, 1 BRAKE) of a centralised
    yielding rule on the junction state ``state`` (a
    :class:`~envs.traffic_junction.TrafficJunctionState`, any leading axes).

    Cars rank by how far along their route they are (ties: the lower slot).
    A car presses GAS unless its next cell is held by a car that stands, or is
    also the next cell of a higher-ranked car that moves; the standing set is
    found by iterating that test ``N`` times (a queue of ``N`` cars settles).
    It cannot keep an arriving car off an occupied entry cell. Dead slots get
    GAS (their action is ignored). On TJ10 at add rate 0.2 it is crash-free in
    1,000 of 1,000 episodes (``experiments/results/tj_diagnosis`` §5)."""
    ahead = next_cells(env, state.car_loc, state.alive, state.route_id, state.route_pos)
    nxt, cur, last, alive = ahead["next"], ahead["current"], ahead["last"], state.alive
    n = alive.shape[-1]
    slot = jnp.arange(n)
    rank = state.route_pos * n - slot  # higher moves first
    outranks = rank[..., None, :] > rank[..., :, None]  # [.., i, j]: j outranks i
    others = ~jnp.eye(n, dtype=bool)
    same_next = (nxt[..., :, None] == nxt[..., None, :]) & others
    onto = (nxt[..., :, None] == cur[..., None, :]) & others
    moving = alive
    for _ in range(n):  # a fixed point over the queue, not a loop over agents: each pass is vectorised
        movers = moving & ~last  # exits free no cell
        standing = alive & ~moving
        blocked = (onto & standing[..., None, :]).any(-1) | (same_next & movers[..., None, :] & outranks).any(-1)
        moving = alive & (last | ~blocked)
    return jnp.where(moving, 0, 1).astype(jnp.int32)


#: the teachers a trainer can name (``ReinforceConfig.teacher``): ``fn(env, state) -> int32[..., N]``
TEACHERS = {"yield_rule": yield_rule}
