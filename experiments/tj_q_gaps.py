"""What a Monte-Carlo control run's action values say about braking, by state class.

For each trained traffic-junction run (``update="mc_control"``: the logits are
action values ``Q(s, ·)``), the greedy policy is rolled out at the run's
evaluation add rate. Each alive car's ``Q(s, BRAKE) − Q(s, GAS)`` is averaged
by the classes of :func:`experiments.tj_diagnosis.state_classes`, measured one
cell before the junction: a *conflict* (a car of the other route at the same
position, so both reach the junction together under GAS) or none. A policy that
yields brakes where the gap is positive. A gap that is less negative in conflict
states than elsewhere means the values separate the conflict (the information
reaches the head) but still rank GAS first.

Usage::

    python -m experiments.tj_q_gaps RUN_DIR [RUN_DIR ...] --out results.json
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from experiments.tj_diagnosis import state_classes
from sarnet_jax import rundir
from sarnet_jax.evaluate import protocol_env_params
from sarnet_jax.rollout import reset_envs, step_envs
from sarnet_jax.runs import load


def q_gaps(run_dir: str, num_envs: int, seed: int) -> dict[str, Any]:
    """The mean ``Q(brake) − Q(gas)`` by state class over ``num_envs`` greedy
    episodes of the run's latest checkpoint (seed index 0)."""
    run = load(run_dir)
    if getattr(run.config, "update", None) != "mc_control":
        raise ValueError(f"{run_dir}: not a Monte-Carlo control run (its logits are not action values)")
    env, env_params = run.env
    env_params = protocol_env_params(env_params)
    if getattr(env, "difficulty", None) != "easy":
        raise ValueError(f"{run_dir}: the state classes are defined on the easy junction's two routes only")
    junction = env.dim // 2  # the routes cross at the grid's middle cell
    (team,) = env.teams
    model = run.policy.models[team]
    params = run.seed_params(0)[team]
    num_agents = env.num_agents(team)

    def rollout(key):
        k0, ks = jax.random.split(key)
        obs, state = reset_envs(env, env_params, k0, num_envs)
        carry = model.initial_carry((num_envs,), num_agents)

        def body(c, k):
            state, obs, carry = c
            km, ke = jax.random.split(k)
            carry, out = model.apply(params, carry, obs[team], state.alive, km, False)
            gap = out.logits[..., 1] - out.logits[..., 0]
            action = jnp.argmax(out.logits, axis=-1).astype(jnp.int32)
            seen = (gap, state.route_id, state.route_pos, state.alive)
            step = step_envs(env, env_params, state, {team: action}, ke)
            return (step.state, step.obs, carry), seen

        return jax.lax.scan(body, (state, obs, carry), jax.random.split(ks, env_params.max_steps))[1]

    gap, rid, pos, alive = (np.asarray(x) for x in jax.jit(rollout)(jax.random.key(seed)))
    cls = state_classes(rid, pos, alive, junction)
    near = alive & (pos == junction - 1)

    def stats(mask: np.ndarray) -> dict[str, Any]:
        g = gap[mask]
        if not g.size:
            return {"n": 0}
        return {"n": int(g.size), "mean_gap": float(g.mean()), "share_brake_preferred": float((g > 0).mean())}

    return {
        "run_dir": str(run_dir),
        "model": run.config.model.name,
        "model_kwargs": dict(run.config.model.kwargs),
        "checkpoint_step": run.step,
        "num_envs": num_envs,
        "conflict_before_junction": stats(near & cls["conflict"]),
        "no_conflict_before_junction": stats(near & ~cls["conflict"] & ~cls["merged"]),
        "all_alive": stats(alive & (pos >= 0)),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="trained run directories (Monte-Carlo control)")
    parser.add_argument("--num-envs", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="JSON file to write")
    args = parser.parse_args(argv)
    start = time.time()
    rows = [q_gaps(r, args.num_envs, args.seed) for r in args.runs]
    for row in rows:
        print(json.dumps(row))
    rundir.write_record(args.out, "python -m experiments.tj_q_gaps", argv, start, rows=rows)


if __name__ == "__main__":
    main()
