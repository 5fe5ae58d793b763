"""Pure-JAX multi-agent particle environments (MPE).

One physics core (``core``), the SARNet scenarios (``sarnet``: cooperative
navigation, predator-prey, physical deception, as the original code behaves)
and mpe2-compatible scenarios (``mpe2``: simple_spread, simple_tag,
simple_adversary). Importing this package registers them with ``envs.make``.
"""

from envs.mpe.core import MPEEnv, MPEParams, MPEState
from envs.mpe.mpe2 import (
    SimpleAdversary,
    SimpleSpread,
    SimpleSpreadParams,
    SimpleTag,
    SimpleTagParams,
    make_simple_adversary,
    make_simple_spread,
    make_simple_tag,
)
from envs.mpe.sarnet import (
    CooperativeNavigation,
    CooperativeNavigationParams,
    PhysicalDeception,
    PhysicalDeceptionParams,
    PredatorPrey,
    PredatorPreyParams,
    make_cooperative_navigation,
    make_physical_deception,
    make_predator_prey,
)
from envs.registry import register

register("cooperative_navigation", make_cooperative_navigation)
register("predator_prey", make_predator_prey)
register("physical_deception", make_physical_deception)
register("simple_spread", make_simple_spread)
register("simple_tag", make_simple_tag)
register("simple_adversary", make_simple_adversary)

__all__ = [
    "CooperativeNavigation",
    "CooperativeNavigationParams",
    "MPEEnv",
    "MPEParams",
    "MPEState",
    "PhysicalDeception",
    "PhysicalDeceptionParams",
    "PredatorPrey",
    "PredatorPreyParams",
    "SimpleAdversary",
    "SimpleSpread",
    "SimpleSpreadParams",
    "SimpleTag",
    "SimpleTagParams",
    "make_cooperative_navigation",
    "make_physical_deception",
    "make_predator_prey",
    "make_simple_adversary",
    "make_simple_spread",
    "make_simple_tag",
]
