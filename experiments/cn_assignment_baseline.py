"""A hand-written reference for cooperative navigation: what a policy that sends every agent to its own
landmark scores on the paper's benchmark (not a learned policy; it reads the full state).

At reset the agents are assigned to landmarks by the permutation of least total distance (brute force,
``N!`` permutations), then each agent is steered by a PD rule ``f = kp (p_goal - p) - kd v`` turned into
the environment's action: with Box actions the soft vector ``(0, f_x^+, f_x^-, f_y^+, f_y^-)`` clipped to
``[0, 1]`` (the "openai" sign, ``u = (a1 - a2, a3 - a4)``); with ``discrete_actions=True`` the index of the
dominant force component, or no-op when it is below a dead band. The benchmark sums are the paper's
(per agent and 100-step episode, mean over ``--episodes`` episodes and the agents).

    python -m experiments.cn_assignment_baseline --num-agents 3
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp

import envs
from sarnet_jax import rundir

OUT = Path(__file__).resolve().parent / "results" / "quickstart" / "assignment_baseline.json"


def assignment(p_agents: jax.Array, p_landmarks: jax.Array) -> jax.Array:
    """``int[N]``: the landmark of each agent, the permutation of least total distance."""
    n = p_agents.shape[0]
    perms = jnp.array(list(itertools.permutations(range(n))))
    d = jnp.linalg.norm(p_agents[:, None] - p_landmarks[None], axis=-1)  # [agent, landmark]
    return perms[jnp.argmin(d[jnp.arange(n)[None], perms].sum(-1))]


def pd_action(p: jax.Array, v: jax.Array, goal: jax.Array, kp: float, kd: float, discrete: bool, dead_band: float):
    """The environment action steering agents at ``p`` (velocity ``v``) to ``goal``, all ``[N, 2]``."""
    f = kp * (goal - p) - kd * v
    if discrete:
        axis = jnp.argmax(jnp.abs(f), axis=-1)
        comp = jnp.take_along_axis(f, axis[:, None], axis=1)[:, 0]
        # the original's discrete input (decode_actions): 1 -x, 2 +x, 3 -y, 4 +y
        index = jnp.where(comp < 0, 1 + 2 * axis, 2 + 2 * axis)
        return jnp.where(jnp.abs(comp) < dead_band, 0, index).astype(jnp.int32)
    f = jnp.clip(f, -1.0, 1.0)
    zero = jnp.zeros(f.shape[0])
    return jnp.stack(
        [zero, jnp.maximum(f[:, 0], 0), jnp.maximum(-f[:, 0], 0), jnp.maximum(f[:, 1], 0), jnp.maximum(-f[:, 1], 0)],
        axis=-1,
    )


def evaluate(
    num_agents: int, discrete: bool, episodes: int, kp: float, kd: float, dead_band: float, seed: int = 0
) -> dict[str, float]:
    env, params = envs.make("cooperative_navigation", num_agents=num_agents, discrete_actions=discrete)
    n = num_agents

    def episode(key: jax.Array) -> dict[str, jax.Array]:
        key_reset, key_steps = jax.random.split(key)
        _, state = env.reset(key_reset, params)
        goal = state.p_pos[n:][assignment(state.p_pos[:n], state.p_pos[n:])]

        def body(state, k):
            a = pd_action(state.p_pos[:n], state.p_vel[:n], goal, kp, kd, discrete, dead_band)
            _, state, _, _, _, info = env.step_env(k, state, {"agents": a}, params)
            return state, info["benchmark"]["agents"]

        _, bench = jax.lax.scan(body, state, jax.random.split(key_steps, int(params.max_steps)))
        return jax.tree.map(lambda x: jnp.mean(jnp.sum(x, axis=0)), bench)

    out = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.key(seed), episodes))
    return {f"agents/{k}": float(jnp.mean(v)) for k, v in sorted(out.items())}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        prog="python -m experiments.cn_assignment_baseline", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--num-agents", type=int, default=3)
    p.add_argument("--episodes", type=int, default=800)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    result = {
        "command": rundir.command_line("python -m experiments.cn_assignment_baseline", argv or []),
        "num_agents": args.num_agents,
        "episodes": args.episodes,
        "soft_actions": {"kp": 2.0, "kd": 0.5, **evaluate(args.num_agents, False, args.episodes, 2.0, 0.5, 0.0)},
        "discrete_actions": {
            "kp": 2.0,
            "kd": 0.5,
            "dead_band": 0.1,
            **evaluate(args.num_agents, True, args.episodes, 2.0, 0.5, 0.1),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":  # pragma: no cover
    main()
