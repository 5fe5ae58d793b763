"""How often a trained cooperative-navigation policy ends an episode with every
landmark covered: the "agents spread to distinct landmarks" of a solved task,
which the paper's per-step benchmark sums do not show directly.

For a run directory (``sarnet-jax train``'s, any cooperative-navigation run),
plays ``--episodes`` episodes with the run's evaluation policy and reports, at
the last step of each episode, how many landmarks have an agent within
``r_agent + r_landmark`` (the environment's own "on a landmark" distance,
0.2 for N = 3) and the fraction of episodes in which all of them do (a run
of several seeds: every seed's episodes pooled, and each seed's on its own).
The same for uniformly random actions, for scale. A final state, not a sum: an agent
passing through a landmark mid-episode does not count.

    python -m experiments.cn_coverage runs/quickstart --out coverage.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import envs
from sarnet_jax import rundir, runs
from sarnet_jax.evaluate import Policy, record_episode


def covered_landmarks(agent_pos: jax.Array, landmark_pos: jax.Array, radius: float) -> jax.Array:
    """``int32[...]``: landmarks with some agent within ``radius``
    (``agent_pos: [..., N, 2]``, ``landmark_pos: [..., L, 2]``)."""
    d = jnp.linalg.norm(agent_pos[..., :, None, :] - landmark_pos[..., None, :, :], axis=-1)  # [..., N, L]
    return jnp.sum(jnp.min(d, axis=-2) < radius, axis=-1)


def final_coverage(env: Any, env_params: Any, policy: Policy, params: Any, key: jax.Array, episodes: int) -> np.ndarray:
    """Covered landmarks at the last step of ``episodes`` episodes, ``int[episodes]``
    (:func:`~sarnet_jax.evaluate.record_episode` vmapped over episode keys; its
    ``final_state`` is the episode's own, before any reset)."""
    n = env.total_agents
    final = jax.jit(jax.vmap(lambda k: record_episode(env, env_params, policy, params, k).final_state))(
        jax.random.split(key, episodes)
    )
    radius = float(env_params.occupancy_dist)
    return np.asarray(covered_landmarks(final.p_pos[:, :n], final.p_pos[:, n:], radius))


def summary(covered: np.ndarray, num_landmarks: int) -> dict[str, float]:
    return {
        "episodes": int(covered.size),
        "mean_covered_landmarks": float(np.mean(covered)),
        "all_covered_fraction": float(np.mean(covered == num_landmarks)),
        "histogram": [int(np.sum(covered == k)) for k in range(num_landmarks + 1)],
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m experiments.cn_coverage", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--episodes", type=int, default=800)
    p.add_argument("--seed", type=int, default=0, help="evaluation key")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    run = runs.load(args.run_dir)
    if run.config.env != "cooperative_navigation":
        raise SystemExit(f"cn_coverage: {args.run_dir} trained {run.config.env!r}, not cooperative_navigation")
    env, env_params = envs.make(run.config.env, **dict(run.config.env_kwargs))
    key = jax.random.key(args.seed)
    # random actions: a uniformly random one-hot soft action (the network is ignored), which moves the
    # agents as a uniformly random one of the five discrete actions does
    box_env, box_params = envs.make(run.config.env, **{**dict(run.config.env_kwargs), "discrete_actions": False})
    uniform = Policy(run.policy.models, {t: "uniform" for t in run.policy.teams})
    out = {
        "command": rundir.command_line("python -m experiments.cn_coverage", argv),
        "run_dir": str(args.run_dir),
        "checkpoint": run.step,
        "git_commit": rundir.git_commit(),
        "radius": float(env_params.occupancy_dist),
        "seeds": list(run.seeds),
    }
    # one evaluation per trained seed (a run of several seeds stacks their parameters)
    per_seed = [
        final_coverage(env, env_params, run.policy, run.seed_params(i), key, args.episodes)
        for i in range(len(run.seeds))
    ]
    out["trained"] = summary(np.concatenate(per_seed), env.total_agents)  # all seeds' episodes pooled
    if len(per_seed) > 1:
        out["trained_per_seed"] = [summary(c, env.total_agents) for c in per_seed]
    out["random"] = summary(
        final_coverage(box_env, box_params, uniform, run.seed_params(0), key, args.episodes), env.total_agents
    )
    print(json.dumps(out, indent=1))
    if args.out is not None:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":  # pragma: no cover
    main()
