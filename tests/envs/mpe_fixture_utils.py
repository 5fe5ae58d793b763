"""Loading the original-code MPE golden traces (``tests/fixtures/mpe_*.json.gz``)
and the float64 near-tie analysis used to tolerate float32 decision flips.

See ``/work/shared/fixtures/FORMAT.md`` §2 and §4 for the format and why
float32 replays may flip discrete decisions whose float64 margin is tiny."""

from __future__ import annotations

import gzip
import json
from functools import lru_cache
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from envs.mpe import MPEState

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"

#: float64 margin below which a float32 replay may legitimately flip a decision
NEAR_TIE = 1e-5


@lru_cache(maxsize=None)
def load(name: str) -> dict:
    """Parse ``tests/fixtures/<name>.json.gz`` (cached; treat as read-only)."""
    with gzip.open(FIXTURES / f"{name}.json.gz", "rt") as f:
        return json.load(f)


def episode_arrays(ep: dict) -> dict[str, np.ndarray]:
    """float64 arrays of one episode: ``pos``/``vel`` ``[T+1, E, 2]`` (initial state
    first), ``actions [T, N, 5]``, ``rewards [T, N]``; ``obs`` is a list over
    agents of ``[T, obs_dim_i]`` and ``initial_obs`` a list of ``[obs_dim_i]``."""
    steps = ep["steps"]
    n = ep["num_agents"]
    return {
        "pos": np.array([ep["initial"]["p_pos"]] + [s["p_pos"] for s in steps], np.float64),
        "vel": np.array([ep["initial"]["p_vel"]] + [s["p_vel"] for s in steps], np.float64),
        "actions": np.array([s["actions"] for s in steps], np.float64),
        "rewards": np.array([s["rewards"] for s in steps], np.float64),
        "obs": [np.array([s["obs"][i] for s in steps], np.float64) for i in range(n)],
        "initial_obs": [np.array(o, np.float64) for o in ep["initial_obs"]],
        "bench": [[s["benchmark"][i] for s in steps] for i in range(n)],
    }


def decision_margins(ep: dict, thresholds: list[float]) -> np.ndarray:
    """Per recorded state (``[T+1]``, initial first): the smallest float64 margin of
    any discrete decision the scenarios take from it.

    Covered: every agent-agent and agent-landmark distance against each pairwise
    contact radius ``r_a + r_b`` and each scalar threshold in ``thresholds``
    (occupancy, benchmark cut-offs), and the gap between consecutive sorted
    distances of each observer (neighbour choice and order)."""
    n = ep["num_agents"]
    sizes = np.array([a["size"] for a in ep["agents"]] + [lm["size"] for lm in ep["landmarks"]])
    pos = np.array([ep["initial"]["p_pos"]] + [s["p_pos"] for s in ep["steps"]], np.float64)
    out = np.full(len(pos), np.inf)
    goal = ep.get("goal_index")
    for t, p in enumerate(pos):
        d = np.sqrt(np.sum(np.square(p[:n, None, :] - p[None, :, :]), axis=-1))  # [N, E]
        off = ~np.eye(n, len(p), dtype=bool)
        dm = d[off]
        m = np.min(np.abs(dm - (sizes[:n, None] + sizes[None, :])[off]))
        for thr in thresholds:
            m = min(m, np.min(np.abs(dm - thr)))
            if goal is not None:
                m = min(m, np.min(np.abs(d[:, n + goal] - thr)))
        for i in range(n):
            for block in (d[i, :n][np.arange(n) != i], d[i, n:]):
                s = np.sort(block)
                if len(s) > 1:
                    m = min(m, np.min(np.diff(s)))
        out[t] = m
    return out


def mpe_state(pos, vel, step, goal) -> MPEState:
    """An injected ``MPEState`` (float32 positions/velocities, int32 step/goal);
    leading axes of the inputs become leading axes of the state."""
    return MPEState(
        step=jnp.asarray(step, jnp.int32),
        p_pos=jnp.asarray(pos, jnp.float32),
        p_vel=jnp.asarray(vel, jnp.float32),
        goal=jnp.asarray(goal, jnp.int32),
    )
