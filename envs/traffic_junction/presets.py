"""The traffic junction's factory (add-rate settings validated, the curriculum
tabulated) and its registered presets: ``traffic_junction`` and the SARNet
paper's ``tj6``, ``tj10``, ``tj20``."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from envs.registry import register
from envs.traffic_junction.env import TrafficJunction, TrafficJunctionParams
from envs.traffic_junction.layout import DEFAULTS, add_rate_schedule, resolve_structure

# --------------------------------------------------------------------------- #
# Validation and factory
# --------------------------------------------------------------------------- #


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
    compact_obs: bool = False,
    route_onehot: bool = False,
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

    ``compact_obs``: emit each car's window as cell labels and car counts
    (``2 + 2K`` numbers, :meth:`TrafficJunction.observe_compact`) instead of
    IC3Net's one-hot layout; the dynamics are the same.

    ``route_onehot``: also give the route id as a one-hot (a documented
    deviation from IC3Net's observation, see :class:`TrafficJunction`).
    """
    num_cars, dim, vision = resolve_structure(difficulty, num_cars, dim, vision)
    defaults = DEFAULTS[difficulty]
    max_steps = defaults["max_steps"] if max_steps is None else max_steps
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"traffic_junction: max_steps must be an integer >= 1, got {max_steps!r}")
    for name, value in (("curr_start", curr_start), ("curr_end", curr_end)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"traffic_junction: {name} must be an integer >= 0, got {value!r}")
    for name, value in (("compact_obs", compact_obs), ("route_onehot", route_onehot)):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"traffic_junction: {name} must be True or False, got {value!r}")
    if curr_end < curr_start:
        raise ValueError(f"traffic_junction: curr_end ({curr_end}) must be >= curr_start ({curr_start})")

    if add_rate is not None:
        if add_rate_min is not None or add_rate_max is not None:
            raise ValueError(
                "traffic_junction: give either add_rate (fixed) or add_rate_min/add_rate_max (curriculum), not both"
            )
        schedule = np.asarray([_check_rate("add_rate", add_rate)])
    elif add_rate_min is None and add_rate_max is None:
        schedule = np.asarray([defaults["add_rate"]])
    else:
        if add_rate_min is None or add_rate_max is None:
            raise ValueError("traffic_junction: a curriculum needs both add_rate_min and add_rate_max")
        lo = _check_rate("add_rate_min", add_rate_min)
        hi = _check_rate("add_rate_max", add_rate_max)
        if hi < lo:
            raise ValueError(f"traffic_junction: add_rate_max ({hi}) must be >= add_rate_min ({lo})")
        schedule = add_rate_schedule(lo, hi, curr_start, curr_end)

    params = TrafficJunctionParams(
        max_steps=int(max_steps),
        add_rate_schedule=jnp.asarray(schedule, jnp.float32),
        epoch=jnp.asarray(0, jnp.int32),
    )
    env = TrafficJunction(
        difficulty,
        num_cars,
        dim,
        vision,
        default_params=params,
        compact_obs=bool(compact_obs),
        route_onehot=bool(route_onehot),
    )
    return env, params


def _preset(difficulty: str, num_cars: int, add_rate: float):
    def factory(**overrides: Any):
        kwargs: dict[str, Any] = dict(difficulty=difficulty, num_cars=num_cars, vision=0, add_rate=add_rate)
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
