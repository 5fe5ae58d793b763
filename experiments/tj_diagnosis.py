"""Why policy-gradient training collapses to always-GAS on the easy traffic junction.

Three measurements, each written to ``<out>/<name>.json`` and summarised in
``<out>/README.md`` (hand-written analysis after the generated part):

- ``advantages``: the value of braking by state, under a scripted policy that
  brakes with probability ``q`` everywhere. For each state class — the car's
  route position, whether a car of the *other* route is at the same position
  (a junction *conflict* under GAS), whether the car *shares its cell* with a
  car of its own route (a rear-end *merge*) — the mean discounted individual
  return (γ, cut at the car's exit, as the trainer's returns) after BRAKE and
  after GAS. This is the advantage a policy gradient sees.
- ``represent``: whether the model can represent the conflict at all — the
  policy network trained by supervised cross-entropy to output "conflict" on
  always-GAS rollouts (recall on conflict states per step).
- ``train``: a trainer configuration trained for a few segments, and after each
  its P(BRAKE) in conflict vs non-conflict states and in merged vs lone states
  (sampled training rollouts). A learner that uses what the model can
  represent would brake more where braking pays.

Usage::

    python -m experiments.tj_diagnosis advantages --q 0.05 0.15 --add-rate 0.1 0.3
    python -m experiments.tj_diagnosis represent --steps 300
    python -m experiments.tj_diagnosis train --config experiments/sweeps/tj/easy_commnet.json \
        --set '{"entropy_coeff": 0.05, "normalize_advantages": true}'
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sarnet_jax.rollout import reset_envs, step_envs

EASY = {"difficulty": "easy", "num_cars": 5, "dim": 6, "max_steps": 20}
JUNCTION_POS = 3  # route position of the junction cell on the easy routes (7 cells each)


def _env(add_rate: float):
    import envs

    return envs.make("traffic_junction", **EASY, add_rate_min=add_rate, add_rate_max=add_rate)


def state_classes(
    route_id: np.ndarray, route_pos: np.ndarray, alive: np.ndarray, junction_pos: int = JUNCTION_POS
) -> dict[str, np.ndarray]:
    """Boolean masks ``[..., N]`` of the state classes of every alive car.

    ``conflict``: a car of the other route stands at the same route position
    before the junction (route position ``junction_pos``; under GAS both reach
    the junction together);
    ``merged``: another car of the same route shares the cell (a rear-end
    collision, which repeats at every step while both press GAS)."""
    other_route = route_id[..., None, :] == 1 - route_id[..., :, None]
    same_route = route_id[..., None, :] == route_id[..., :, None]
    same_pos = route_pos[..., None, :] == route_pos[..., :, None]
    others = alive[..., None, :]
    conflict = (others & other_route & same_pos).any(-1) & alive & (route_pos < junction_pos) & (route_pos >= 0)
    merged = ((others & same_route & same_pos).sum(-1) >= 2) & alive & (route_pos >= 0)
    return {"conflict": conflict, "merged": merged}


def individual_returns(rewards: np.ndarray, completed: np.ndarray, gamma: float) -> np.ndarray:
    """``[T, E, N]`` discounted individual returns cut at the car's exit and at
    the episode end (the trainer's ``mean_ratio = 0`` returns)."""
    out = np.zeros_like(rewards)
    nxt = np.zeros(rewards.shape[1:], rewards.dtype)
    for t in reversed(range(rewards.shape[0])):
        out[t] = rewards[t] + gamma * nxt * (1.0 - completed[t]) * (t < rewards.shape[0] - 1)
        nxt = out[t]
    return out


def measure_advantages(q: float, add_rate: float, num_envs: int, gamma: float, seed: int) -> dict[str, Any]:
    env, params = _env(add_rate)
    steps = int(params.max_steps)

    def roll(key):
        k0, ks = jax.random.split(key)
        _, state = reset_envs(env, params, k0, num_envs)

        def body(state, k):
            ka, ke = jax.random.split(k)
            action = (jax.random.uniform(ka, state.alive.shape) < q).astype(jnp.int32)
            seen = (action, state.route_id, state.route_pos, state.alive)
            step = step_envs(env, params, state, {"agents": action}, ke)
            return step.state, seen + (step.rewards["agents"], step.info["is_completed"], step.info["success"])

        _, seen = jax.lax.scan(body, state, jax.random.split(ks, steps))
        # the step auto-resets after the last one: the episode's success is the last step's info
        return seen[:-1], jnp.mean(seen[-1][-1].astype(jnp.float32))

    seen, success = jax.jit(roll)(jax.random.key(seed))
    action, rid, pos, alive, rew, done = (np.asarray(x) for x in seen)
    ret = individual_returns(rew, done.astype(np.float32), gamma)
    classes = state_classes(rid, pos, alive)
    rows = []

    def row(name: str, sel: np.ndarray) -> None:
        b, g = sel & (action == 1), sel & (action == 0)
        rows.append(
            {
                "state": name,
                "n_brake": int(b.sum()),
                "n_gas": int(g.sum()),
                "return_brake": float(ret[b].mean()) if b.any() else None,
                "return_gas": float(ret[g].mean()) if g.any() else None,
                "brake_minus_gas": float(ret[b].mean() - ret[g].mean()) if b.any() and g.any() else None,
            }
        )

    for p in range(JUNCTION_POS):
        at = alive & (pos == p)
        row(f"pos {p}, conflict", at & classes["conflict"])
        row(f"pos {p}, no conflict", at & ~classes["conflict"] & ~classes["merged"])
    row("merged (any pos)", classes["merged"])
    return {
        "q": q,
        "add_rate": add_rate,
        "num_envs": num_envs,
        "gamma": gamma,
        "seed": seed,
        "success": float(success),
        "rows": rows,
    }


def measure_representation(
    model_name: str,
    add_rate: float,
    steps: int,
    num_envs: int,
    seed: int,
    env_name: str | None = None,
    label: str = "conflict",
    route_onehot: bool = False,
) -> dict[str, Any]:
    """Whether ``model_name`` can be trained, by supervised cross-entropy on
    always-GAS rollouts, to output a state class from its observations and
    messages: recall on the class and the false-positive rate elsewhere,
    every ``steps // 10`` Adam steps.

    ``label``: ``"conflict"`` (the easy junction's :func:`state_classes`,
    the default environment), ``"contested"`` (any junction, e.g.
    ``env_name="tj10"``: another car would enter the same next cell under
    GAS; :func:`envs.traffic_junction.teacher.next_cell_conflicts`) or ``"rule"``:
    BRAKE where the centralised :func:`envs.traffic_junction.teacher.yield_rule`
    brakes, on rollouts that follow the rule (imitation of a policy that
    solves the junction); then the trained model's argmax policy is also
    evaluated in closed loop (``closed_loop``: crash-free rate and crashes
    over ``num_envs`` episodes, the rule's own next to it).

    ``route_onehot``: append a one-hot of the route id to every observation
    (the observation keeps IC3Net's ``route_id / (npath − 1)`` scalar, which
    holds the same information in one number): whether the layout of that
    information, not its presence, is what the model finds hard."""
    import optax

    import envs
    from envs.traffic_junction.teacher import next_cell_conflicts, yield_rule
    from sarnet_jax import models

    if env_name is None:
        env, params = _env(add_rate)
    else:
        env, params = envs.make(env_name, add_rate_min=add_rate, add_rate_max=add_rate)
    if label == "conflict" and getattr(env, "difficulty", None) != "easy":
        raise ValueError("label 'conflict' is defined on the easy junction only; use 'contested'")
    model = models.make(model_name)
    n = int(env.num_agents("agents"))
    obs_dim = int(env.observation_space("agents").shape[0])
    see = functools.partial(_with_route_onehot, env) if route_onehot else (lambda obs, alive: obs)
    theta = model.init(jax.random.key(seed), obs_dim + (env.npath if route_onehot else 0), 2, n)
    opt = optax.adam(1e-3)
    opt_state = opt.init(theta)
    horizon = int(params.max_steps)

    def target(state):
        if label == "rule":
            return (yield_rule(env, state) == 1) & state.alive
        if label == "contested":
            return next_cell_conflicts(env, state.car_loc, state.alive, state.route_id, state.route_pos)["contested"]
        return state_classes(state.route_id, state.route_pos, state.alive)["conflict"]

    def loss_fn(theta, key):
        k0, ks = jax.random.split(key)
        obs, state = reset_envs(env, params, k0, num_envs)
        carry = model.initial_carry((num_envs,), n)

        def body(c, k):
            state, obs, carry = c
            km, ke = jax.random.split(k)
            carry, out = model.apply(theta, carry, see(obs["agents"], state.alive), state.alive, km, False)
            # `y`, not `label`: the rollout below branches on the label's name
            y = target(state).astype(jnp.int32)
            nll = -jnp.take_along_axis(jax.nn.log_softmax(out.logits, -1), y[..., None], -1)[..., 0]
            said = (jnp.argmax(out.logits, -1) == 1) & state.alive
            negative = state.alive & (y == 0)
            counts = (
                jnp.sum(said * y),
                jnp.sum(y),
                jnp.sum(said & negative),
                jnp.sum(negative),
            )
            action = yield_rule(env, state) if label == "rule" else jnp.zeros((num_envs, n), jnp.int32)
            step = step_envs(env, params, state, {"agents": action}, ke)
            weight = state.alive.astype(jnp.float32)  # the cars that acted
            obs, state = step.obs, step.state
            return (state, obs, carry), (jnp.sum(nll * weight), jnp.sum(weight)) + counts

        _, (nll, count, hits, labels, false_pos, negatives) = jax.lax.scan(
            body, (state, obs, carry), jax.random.split(ks, horizon)
        )
        rates = (
            jnp.sum(hits) / jnp.maximum(jnp.sum(labels), 1),
            jnp.sum(false_pos) / jnp.maximum(jnp.sum(negatives), 1),
            jnp.sum(labels) / jnp.maximum(jnp.sum(labels) + jnp.sum(negatives), 1),
        )
        return jnp.sum(nll) / jnp.sum(count), rates

    @jax.jit
    def step(theta, opt_state, key):
        (loss, rates), grads = jax.value_and_grad(loss_fn, has_aux=True)(theta, key)
        updates, opt_state = opt.update(grads, opt_state, theta)
        return jax.tree.map(lambda p, u: p + u, theta, updates), opt_state, loss, rates

    key = jax.random.key(seed + 1)
    curve = []
    for i in range(steps + 1):
        key, k = jax.random.split(key)
        theta, opt_state, loss, (recall, fpr, base) = step(theta, opt_state, k)
        if i % max(1, steps // 10) == 0:
            curve.append(
                {
                    "step": i,
                    "loss": float(loss),
                    "recall": float(recall),
                    "false_positive_rate": float(fpr),
                    "positive_share": float(base),
                }
            )
            print(json.dumps(curve[-1]), flush=True)
    result = {
        "model": model_name,
        "env": env_name or "easy (IC3Net README)",
        "label": label,
        "route_onehot": route_onehot,
        "add_rate": add_rate,
        "num_envs": num_envs,
        "seed": seed,
        "curve": curve,
    }
    if label == "rule":
        result["closed_loop"] = {
            who: _closed_loop(env, params, model, theta, who, jax.random.key(seed + 2), num_envs, see)
            for who in ("model", "rule")
        }
    return result


def _with_route_onehot(env: Any, obs: jax.Array, alive: jax.Array) -> jax.Array:
    """``[..., N, O] -> [..., N, O + npath]``: the observation with a one-hot of
    the route id (decoded from IC3Net's ``route_id / (npath − 1)`` scalar,
    column 1) appended; zeros for dead slots."""
    route = jnp.round(obs[..., 1] * (env.npath - 1)).astype(jnp.int32)
    onehot = jax.nn.one_hot(route, env.npath, dtype=obs.dtype) * alive[..., None]
    return jnp.concatenate([obs, onehot], axis=-1)


def _closed_loop(env, params, model, theta, who: str, key, num_envs: int, see) -> dict[str, float]:
    """Crash-free rate and crashed cars per episode of one episode in
    ``num_envs`` environments acted by the model's argmax (``who="model"``) or
    by the yielding rule (:func:`experiments.tj_crashes.rollout`)."""
    from experiments import tj_crashes

    n = int(env.num_agents("agents"))
    if who == "rule":
        act, carry0 = tj_crashes.actor(None, "rule", env)
    else:

        def act(carry, obs, state, key):
            carry, out = model.apply(theta, carry, see(obs, state.alive), state.alive, key, False)
            return carry, jnp.argmax(out.logits, -1).astype(jnp.int32), out.logits[..., 1] - out.logits[..., 0]

        carry0 = lambda e: model.initial_carry((e,), n)  # noqa: E731
    rec = tj_crashes.rollout(env, params, act, carry0, key, num_envs)
    return {
        "success": float(rec["success"][-1].mean()),
        "crashed_cars_per_episode": float(rec["crashes"].sum(0).mean()),
    }


def measure_training(config_path: str, overrides: dict[str, Any], seed: int, diag_envs: int) -> dict[str, Any]:
    from sarnet_jax.algos.reinforce import ReinforceConfig, make_trainer

    config = ReinforceConfig.from_json(Path(config_path).read_text()).replace(**overrides)
    trainer = make_trainer(config)
    ctx = trainer.context
    segment = jax.jit(trainer.train_segment)

    def probe(theta, key):
        k0, ks = jax.random.split(key)
        obs, state = jax.vmap(ctx.env.reset, in_axes=(0, None))(jax.random.split(k0, diag_envs), ctx.env_params)
        carry = ctx.model.initial_carry((diag_envs,), ctx.num_agents)

        def body(c, k):
            state, obs, carry = c
            ka, km, ke = jax.random.split(k, 3)
            carry, out = ctx.model.apply(theta, carry, obs[ctx.team], state.alive, km, True)
            p_brake = jax.nn.softmax(out.logits, -1)[..., 1]
            action = jax.random.categorical(ka, out.logits).astype(jnp.int32)
            seen = (p_brake, state.route_id, state.route_pos, state.alive)
            obs, state, *_ = jax.vmap(ctx.env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ke, diag_envs), state, {ctx.team: action}, ctx.env_params
            )
            return (state, obs, carry), seen

        return jax.lax.scan(body, (state, obs, carry), jax.random.split(ks, ctx.episode_len))[1]

    probe = jax.jit(probe)
    runner = trainer.init(jax.random.key(seed))
    rows = []
    start = time.time()
    for s in range(config.num_segments):
        runner, metrics = segment(runner)
        p_brake, rid, pos, alive = (np.asarray(x) for x in probe(runner.train.params, jax.random.key(10_000 + s)))
        cls = state_classes(rid, pos, alive)
        near = alive & (pos == JUNCTION_POS - 1)
        mean = lambda m: float(p_brake[m].mean()) if m.any() else None  # noqa: E731
        rows.append(
            {
                "segment": s,
                "env_steps": int(metrics["env_steps"]),
                "wall_s": round(time.time() - start, 1),
                "train_success": float(metrics["train/success"]),
                "entropy": float(metrics["entropy"]),
                "eval_success": float(metrics["eval/success"]) if "eval/success" in metrics else None,
                "eval_steps_before_first_crash": (
                    float(metrics["eval/steps_before_first_crash"])
                    if "eval/steps_before_first_crash" in metrics
                    else None
                ),
                "p_brake_conflict_pos2": mean(near & cls["conflict"]),
                "p_brake_no_conflict_pos2": mean(near & ~cls["conflict"] & ~cls["merged"]),
                "p_brake_merged": mean(cls["merged"]),
                "p_brake_lone": mean(alive & ~cls["merged"]),
                "n_merged": int(cls["merged"].sum()),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return {"config": json.loads(config.to_json()), "seed": seed, "rows": rows}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    a = sub.add_parser("advantages")
    a.add_argument("--q", type=float, nargs="+", default=[0.0, 0.02, 0.05, 0.15])
    a.add_argument("--add-rate", type=float, nargs="+", default=[0.1, 0.3])
    a.add_argument("--envs", type=int, default=20_000)
    a.add_argument("--gamma", type=float, default=0.96)
    r = sub.add_parser("represent")
    r.add_argument("--model", default="commnet")
    r.add_argument("--add-rate", type=float, default=0.3)
    r.add_argument("--steps", type=int, default=300)
    r.add_argument("--envs", type=int, default=256)
    r.add_argument("--env", default=None, help="registered junction (e.g. tj10); default the easy README one")
    r.add_argument("--label", choices=("conflict", "contested", "rule"), default="conflict")
    r.add_argument("--route-onehot", action="store_true", help="append a one-hot of the route id to the observation")
    t = sub.add_parser("train")
    t.add_argument("--config", required=True)
    t.add_argument("--set", default="{}", help="JSON object of config overrides")
    t.add_argument("--envs", type=int, default=400)
    t.add_argument("--name", default="train")
    for p in (a, r, t):
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default="experiments/results/tj_diagnosis")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    if args.what == "advantages":
        result = {
            "runs": [
                measure_advantages(q, rate, args.envs, args.gamma, args.seed) for rate in args.add_rate for q in args.q
            ]
        }
        name = "advantages"
    elif args.what == "represent":
        result = measure_representation(
            args.model, args.add_rate, args.steps, args.envs, args.seed, args.env, args.label, args.route_onehot
        )
        name = f"represent_{args.model}" + (f"_{args.env}_{args.label}" if args.env else "")
        name += "_route_onehot" if args.route_onehot else ""
    else:
        result = measure_training(args.config, json.loads(args.set), args.seed, args.envs)
        name = args.name
    import datetime

    from sarnet_jax import rundir

    result["provenance"] = {
        "command": rundir.command_line("python -m experiments.tj_diagnosis", argv),
        "git_commit": rundir.git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": "2-core development CPU",
        "wall_s": round(time.time() - start, 1),
    }
    (out / f"{name}.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {out / f'{name}.json'}")


if __name__ == "__main__":
    main()
