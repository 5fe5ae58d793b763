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

``compact_obs=True`` emits the same information in ``2 + 2K`` numbers
(``K = (2v+1)²``): ``[last_act, route_norm, label of each window cell, car
count on each window cell]``, labels ``-1`` for a dead slot (4 numbers instead
of 149 on the hard junction). ``TrafficJunction.expand_observation`` turns it
back into the one-hot layout, equal bit for bit. The models read it directly:
``TrafficJunction.compact_layout`` describes it, and their first dense layer
gathers the kernel rows the one-hot entries would select (the same function of
the same parameters, without the one-hot vector).

``route_onehot=True`` (a deviation from IC3Net, off by default) appends a
one-hot of the route id to either layout (the compact one as one more indexed
column): the same information as the ``route_norm`` scalar, in a form a first
dense layer reads directly. On the medium junction a supervised probe learns
the "contested next cell" class with it and barely without it
(``experiments/results/tj_diagnosis/``).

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

from envs.traffic_junction.env import Arrivals, TrafficJunction, TrafficJunctionParams, TrafficJunctionState
from envs.traffic_junction.layout import (
    BRAKE,
    CRASH_PENALTY,
    DIFFICULTIES,
    GAS,
    NUM_ACTIONS,
    TIMESTEP_PENALTY,
    add_rate_schedule,
    build_label_grid,
    build_routes,
)
from envs.traffic_junction.presets import make_traffic_junction

__all__ = [
    "Arrivals",
    "BRAKE",
    "CRASH_PENALTY",
    "DIFFICULTIES",
    "GAS",
    "NUM_ACTIONS",
    "TIMESTEP_PENALTY",
    "TrafficJunction",
    "TrafficJunctionParams",
    "TrafficJunctionState",
    "add_rate_schedule",
    "build_label_grid",
    "build_routes",
    "make_traffic_junction",
]
