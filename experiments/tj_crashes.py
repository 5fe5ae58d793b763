"""Where and how a traffic-junction policy crashes, and where it brakes.

For a trained run (any on-policy update: REINFORCE, PPO or Monte-Carlo
control) and for the fixed baselines, one episode is rolled out in
``num_envs`` environments at the run's evaluation add rate (or ``--add-rate``),
on any junction (easy, medium, hard). Every crashed car-step (an alive car that
shares its cell with another after the step; the ``crashes`` the evaluation
counts) is put in one class by what the cars on that cell did in the step:

- ``arrival``: a car entered the grid onto a cell that was occupied;
- ``into_standing``: a car that pressed GAS moved onto a car that braked
  (rear-end, or a car that stopped inside the junction);
- ``standing_together``: every car on the cell braked, so a crash of the last
  step is counted again;
- ``moving_together``: every car on the cell moved and they shared a cell
  before the step too (a merged pair driving on in lockstep);
- ``met_moving``: every car on the cell moved and they did not share a cell
  before (two routes meeting in the junction or where a turn merges).

Each class is split by where the cell lies on the crashed car's route:
``before`` the junction, ``junction`` (the cells where the roads cross) or
``after``. The braking side: P(BRAKE) of alive cars by the same location and
by whether the next cell of the car's route is occupied, and by whether it is
*contested* (another car would enter it too under GAS: the one place a brake
prevents a crash; :func:`next_cell_conflicts`). A policy that yields brakes in
contested states and drives on elsewhere; one that brakes as often with a free,
uncontested road ahead only slows the traffic down. For a Monte-Carlo control
run the mean action-value gap ``Q(BRAKE) − Q(GAS)`` (reward-scaled units) is
given per class too: whether the values tell the classes apart at all. Last, the
share of car-steps in a standing streak of at least 5 steps (queues and
deadlocks).

Usage::

    python -m experiments.tj_crashes RUN_DIR [RUN_DIR ...] --policies greedy behaviour gas random \
        --num-envs 1000 --out results.json
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.traffic_junction.teacher import next_cell_conflicts, yield_rule
from sarnet_jax import rundir
from sarnet_jax.evaluate import protocol_env_params
from sarnet_jax.rollout import reset_envs
from sarnet_jax.runs import load

POLICIES = ("greedy", "behaviour", "sample", "gas", "random", "rule")
CLASSES = ("arrival", "into_standing", "standing_together", "moving_together", "met_moving")
PLACES = ("before", "junction", "after")
STREAK = 5  # a standing streak this long counts as queued


def junction_cells(env: Any) -> np.ndarray:
    """``bool[size, size]``: the cells where the roads cross (the easy
    junction's middle cell; the 2×2 block of medium; the 2×2 blocks of hard).

    A cell is a junction cell when routes of a horizontal and of a vertical
    lane both pass it as their first move direction out of the entry: read
    off the route table, so it holds for every difficulty."""
    cells = np.asarray(env.route_cells)
    lengths = np.asarray(env.route_lengths)
    horiz = np.zeros((env.size, env.size), bool)
    vert = np.zeros((env.size, env.size), bool)
    for route, n in zip(cells, lengths):
        path = route[:n]
        # the straight stretch from the entry: the cells before the first turn
        step = path[1] - path[0]
        k = 1
        while k < n and np.array_equal(path[k] - path[k - 1], step):
            k += 1
        target = horiz if step[0] == 0 else vert
        target[path[:k, 0], path[:k, 1]] = True
    return horiz & vert


def route_places(env: Any) -> np.ndarray:
    """``int8[npath, max_len]``: 0 before the junction, 1 on a junction cell,
    2 after the route's last junction cell (padding: 2)."""
    junction = junction_cells(env)
    cells = np.asarray(env.route_cells)
    on = junction[cells[..., 0], cells[..., 1]]  # [P, L]
    place = np.zeros(on.shape, np.int8)
    for p, n in enumerate(np.asarray(env.route_lengths)):
        idx = np.flatnonzero(on[p, :n])
        first, last = (idx[0], idx[-1]) if idx.size else (n, n)
        place[p, first : last + 1] = 1
        place[p, last + 1 :] = 2
        place[p, n:] = 2
    return place


def actor(run: Any, policy: str, env: Any):
    """``act(carry, obs, state, key) -> (carry, actions int32[E, N], gap
    float32[E, N])`` and the initial carry builder, for one of
    :data:`POLICIES`; ``gap`` is the logit of BRAKE minus that of GAS (the
    action-value gap of a Monte-Carlo control run; NaN for the baselines,
    which need no ``run``)."""
    (team,) = env.teams
    n = env.num_agents(team)
    if policy in ("gas", "random", "rule"):

        def act_fixed(carry, obs, state, key):
            shape = state.alive.shape
            gap = jnp.full(shape, jnp.nan)
            if policy == "gas":
                return carry, jnp.zeros(shape, jnp.int32), gap
            if policy == "rule":
                return carry, yield_rule(env, state), gap
            return carry, jax.random.randint(key, shape, 0, 2, jnp.int32), gap

        return act_fixed, lambda e: jnp.zeros((e,))
    model = run.policy.models[team]
    params = run.seed_params(0)[team]
    config = run.config
    if policy == "behaviour" and getattr(config, "update", None) != "mc_control":
        raise ValueError(f"{run.run_dir}: 'behaviour' needs a Monte-Carlo control run; use 'sample'")
    from sarnet_jax.algos.reinforce.rollout import behaviour_logits

    # the behaviour policy at the end of its anneals (the run's final acting policy)
    temp = config.q_temperature_final if config.q_temperature_anneal_updates else config.q_temperature
    eps = config.explore_eps_final if config.explore_anneal_updates else config.explore_eps

    def act_model(carry, obs, state, key):
        km, ka = jax.random.split(key)
        carry, out = model.apply(params, carry, obs, state.alive, km, False)
        gap = out.logits[..., 1] - out.logits[..., 0]
        if policy == "greedy":
            return carry, jnp.argmax(out.logits, axis=-1).astype(jnp.int32), gap
        logits = behaviour_logits(out.logits, temp, eps) if policy == "behaviour" else out.logits
        return carry, jax.random.categorical(ka, logits, axis=-1).astype(jnp.int32), gap

    return act_model, lambda e: model.initial_carry((e,), n)


def rollout(env: Any, env_params: Any, act, carry0, key: jax.Array, num_envs: int) -> dict[str, np.ndarray]:
    """One episode (``max_steps`` steps, no reset) in ``num_envs`` environments:
    per step ``[T, E, N]`` arrays of the state before and after, the action,
    and whether the slot entered in this step."""
    (team,) = env.teams
    step_env = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    move = jax.vmap(env.move_cars)

    def run(key):
        k0, ks = jax.random.split(key)
        obs, state = reset_envs(env, env_params, k0, num_envs)

        def body(c, k):
            state, obs, carry = c
            ka, ke = jax.random.split(k)
            carry, action, gap = act(carry, obs[team], state, ka)
            mid, _ = move(state, {team: action})
            obs, new, reward, *_, info = step_env(jax.random.split(ke, num_envs), state, {team: action}, env_params)
            seen = {
                "alive_before": state.alive,
                "loc_before": state.car_loc,
                "action": action,
                "gap": gap,
                "moved": state.alive & mid.alive & (action == 0),
                "arrived": new.alive & ~mid.alive,
                "alive": new.alive,
                "loc": new.car_loc,
                "route_id": new.route_id,
                "route_pos": new.route_pos,
                "route_id_before": state.route_id,
                "route_pos_before": state.route_pos,
                "reward": reward[team],
                "success": info["success"],
                "crashes": info["crashes"],
                "exited": state.alive & ~mid.alive,
            }
            return (new, obs, carry), seen

        return jax.lax.scan(body, (state, obs, carry0(num_envs)), jax.random.split(ks, env_params.max_steps))[1]

    return {k: np.asarray(v) for k, v in jax.jit(run)(key).items()}


def classify(env: Any, rec: dict[str, np.ndarray]) -> dict[str, Any]:
    """The crash classes, braking statistics and episode totals of a
    :func:`rollout` record."""
    size = env.size
    place_table = route_places(env)
    alive, alive_b = rec["alive"], rec["alive_before"]
    flat = rec["loc"][..., 0] * size + rec["loc"][..., 1]  # [T, E, N]
    flat_b = rec["loc_before"][..., 0] * size + rec["loc_before"][..., 1]
    n = flat.shape[-1]
    eye = np.eye(n, dtype=bool)
    same = (flat[..., :, None] == flat[..., None, :]) & alive[..., :, None] & alive[..., None, :] & ~eye
    crashed = same.any(-1)  # [T, E, N]
    # together before the step: both alive before, same cell before, not re-entered
    together_b = (
        (flat_b[..., :, None] == flat_b[..., None, :])
        & alive_b[..., :, None]
        & alive_b[..., None, :]
        & ~rec["arrived"][..., :, None]
        & ~rec["arrived"][..., None, :]
    )
    arrived, moved = rec["arrived"], rec["moved"]
    stood = alive & ~arrived & ~moved
    # what the cars on each crashed car's cell did (the car itself included)
    on_cell = same | (eye & crashed[..., None])
    any_arrived = (on_cell & arrived[..., None, :]).any(-1)
    any_stood = (on_cell & stood[..., None, :]).any(-1)
    all_moved = ~(on_cell & ~moved[..., None, :]).any(-1)
    all_stood = ~(on_cell & ~stood[..., None, :]).any(-1)
    was_together = (same & together_b).any(-1)
    cls = np.full(crashed.shape, -1, np.int8)
    cls[crashed & all_moved & ~was_together] = 4
    cls[crashed & all_moved & was_together] = 3
    cls[crashed & all_stood] = 2
    cls[crashed & any_stood & ~all_stood & ~any_arrived] = 1
    cls[crashed & any_arrived] = 0
    assert not (crashed & (cls < 0)).any(), "every crashed car-step has a class"

    rid = np.clip(rec["route_id"], 0, place_table.shape[0] - 1)
    pos = np.clip(rec["route_pos"], 0, place_table.shape[1] - 1)
    place = place_table[rid, pos]  # [T, E, N] of the post-step cell
    crashes = {}
    total = int(crashed.sum())
    for c, name in enumerate(CLASSES):
        m = cls == c
        crashes[name] = {"share": float(m.sum() / max(total, 1))} | {
            p: float((m & (place == i)).sum() / max(total, 1)) for i, p in enumerate(PLACES)
        }

    # braking: of the cars alive before the step (their own decision)
    rid_b = np.clip(rec["route_id_before"], 0, place_table.shape[0] - 1)
    pos_b = np.clip(rec["route_pos_before"], 0, place_table.shape[1] - 1)
    place_b = place_table[rid_b, pos_b]
    ahead = {
        k: np.asarray(v)
        for k, v in next_cell_conflicts(
            env, rec["loc_before"], alive_b, rec["route_id_before"], rec["route_pos_before"]
        ).items()
    }
    occupied, contested = ahead["occupied"], ahead["contested"]
    brake = alive_b & (rec["action"] != 0)
    gap = rec["gap"]

    def p_brake(mask: np.ndarray) -> dict[str, Any]:
        m = alive_b & mask
        k = int(m.sum())
        if not k:
            return {"n": 0, "p_brake": None, "mean_gap": None}
        g = gap[m]
        return {
            "n": k,
            "p_brake": float((brake & mask).sum() / k),
            "mean_gap": None if np.isnan(g).all() else float(np.nanmean(g)),
        }

    # standing streaks: consecutive braked steps of the same car
    streak = np.zeros(brake.shape[1:], np.int32)
    queued = 0
    for t in range(brake.shape[0]):
        streak = np.where(brake[t], streak + 1, 0)
        queued += int((streak >= STREAK).sum())
    episode_reward = rec["reward"].sum(axis=(0, 2))
    assert total == int(rec["crashes"].sum()), "the classes cover the crashes the environment counts"
    return {
        "success": float(rec["success"][-1].mean()),
        "team_return": float(episode_reward.mean()),
        "crashed_car_steps_per_episode": total / crashed.shape[1],
        "exits_per_episode": float(rec["exited"].sum() / crashed.shape[1]),
        "mean_alive": float(alive.sum(-1).mean()),
        "crash_classes": crashes,
        "braking": {
            "all": p_brake(np.ones_like(brake)),
            **{p: p_brake(place_b == i) for i, p in enumerate(PLACES)},
            "next_cell_occupied": p_brake(occupied),
            "next_cell_free": p_brake(~occupied),
            "contested": p_brake(contested),
            "contested_before_junction": p_brake(contested & (place_b == 0)),
            "uncontested_free_before_junction": p_brake(~contested & ~occupied & (place_b == 0)),
            "next_cell_free_before_junction": p_brake(~occupied & (place_b == 0)),
            "next_cell_free_in_junction": p_brake(~occupied & (place_b == 1)),
            "next_cell_free_after_junction": p_brake(~occupied & (place_b == 2)),
        },
        f"share_in_standing_streak_ge{STREAK}": queued / max(int(alive_b.sum()), 1),
    }


def diagnose(run_dir: str, policy: str, num_envs: int, seed: int, add_rate: float | None) -> dict[str, Any]:
    run = load(run_dir)
    env, env_params = run.env
    env_params = protocol_env_params(env_params)
    if add_rate is not None:
        env_params = env_params.fixed_rate(add_rate)
    act, carry0 = actor(run, policy, env)
    rec = rollout(env, env_params, act, carry0, jax.random.key(seed), num_envs)
    return {
        "run_dir": str(run_dir),
        "model": run.config.model.name,
        "update": getattr(run.config, "update", None),
        "checkpoint_step": run.step,
        "policy": policy,
        "difficulty": env.difficulty,
        "add_rate": float(env_params.add_rate()),
        "num_envs": num_envs,
    } | classify(env, rec)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="trained traffic-junction run directories")
    parser.add_argument("--policies", nargs="+", choices=POLICIES, default=["greedy", "gas", "random"])
    parser.add_argument("--num-envs", type=int, default=1000)
    parser.add_argument("--add-rate", type=float, default=None, help="fixed add rate (default: the run's evaluation)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="JSON file to write")
    args = parser.parse_args(argv)
    start = time.time()
    rows = []
    for r in args.runs:
        for p in args.policies:
            if p in ("gas", "random", "rule") and r != args.runs[0]:
                continue  # the baselines do not depend on the run
            rows.append(diagnose(r, p, args.num_envs, args.seed, args.add_rate))
            print(json.dumps(rows[-1]))
    rundir.write_record(args.out, "python -m experiments.tj_crashes", argv, start, rows=rows)


if __name__ == "__main__":
    main()
