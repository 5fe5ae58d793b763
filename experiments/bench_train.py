"""Throughput of the full TD3 loop (acting + updates) and its matmul roofline.

Measures, on this machine:

1. the float32 matmul throughput (best GFLOP/s over square and update-shaped
   ``jnp.dot``s): the roofline;
2. the time of one *chunk round* of acting (``num_envs × chunk_len`` env steps
   with the actors and critic states stepped alongside), of one update round
   (critic-only and critic+actor, which alternate with ``policy_delay = 2``),
   and of a whole ``train_segment`` (acting + updates at the paper's ratio):
   environment steps per second of the full loop;
3. the matmul FLOPs of each program, counted exactly from its jaxpr
   (``dot_general`` FLOPs, scans multiplied by their length; XLA's
   ``cost_analysis`` counts a loop body once, so it is reported only for
   reference), and the fraction of the roofline each program reaches;
4. the projected wall time of a paper-budget run (``total_env_steps``).

Usage: ``python experiments/bench_train.py [--num-agents 6] [--capacity 100000]
[--segment-chunks 2] [--out experiments/results/bench_train.json]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jax.extend import core as jcore

from experiments._timing import time_calls
from sarnet_jax.algos.td3 import TD3Config, TeamModel, make_trainer
from sarnet_jax.algos.td3 import train as td3_train
from sarnet_jax.algos.td3 import update as td3_update
from sarnet_jax.algos.td3.replay import replay_gather, replay_sample_indices


# ------------------------------------------------------------ FLOP counting
def _dot_flops(eqn) -> int:
    (lhs_contract, _), (lhs_batch, _) = eqn.params["dimension_numbers"]
    lhs, rhs = (v.aval.shape for v in eqn.invars)
    out = eqn.outvars[0].aval.shape
    contract = math.prod(lhs[d] for d in lhs_contract)
    return 2 * contract * math.prod(out)


def matmul_flops(jaxpr, cond_branch: str = "max") -> int:
    """``dot_general`` FLOPs of a closed jaxpr; scans count ``length`` times,
    while loops once, conds their most expensive branch."""
    total = 0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            total += _dot_flops(eqn)
            continue
        subs = [v for v in eqn.params.values() if isinstance(v, (jcore.ClosedJaxpr, jcore.Jaxpr))]
        subs += [
            b
            for v in eqn.params.values()
            if isinstance(v, (tuple, list))
            for b in v
            if isinstance(b, (jcore.ClosedJaxpr, jcore.Jaxpr))
        ]
        if not subs:
            continue
        inner = [matmul_flops(s.jaxpr if isinstance(s, jcore.ClosedJaxpr) else s, cond_branch) for s in subs]
        if name == "scan":
            total += eqn.params["length"] * sum(inner)
        elif name == "cond":
            total += max(inner) if cond_branch == "max" else min(inner)
        else:
            total += sum(inner)
    return total


def count(fn, *args, cond_branch: str = "max") -> int:
    return matmul_flops(jax.make_jaxpr(fn)(*args).jaxpr, cond_branch)


# ------------------------------------------------------------------ timing
def timeit(fn, *args, repeats: int = 3) -> float:
    """Best wall time of ``fn(*args)`` (already compiled), blocking."""
    return time_calls(fn, *args, repeats=repeats, first_call=False).min_wall


def time_chained(fn, state, repeats: int):
    """Best wall time of ``state = fn(state)[0]`` for a function that donates
    its state (so the replay buffer is updated in place, as in training)."""
    t = time_calls(fn, state, repeats=repeats, chain=lambda out: (out[0],), first_call=False)
    return t.min_wall, t.last[0]


def matmul_roofline() -> dict[str, float]:
    shapes = [(1024, 1024, 1024), (2048, 2048, 2048), (2560, 512, 768), (2560, 256, 512)]
    out = {}
    for m, k, n in shapes:
        a = jax.random.normal(jax.random.key(0), (m, k))
        b = jax.random.normal(jax.random.key(1), (k, n))
        f = jax.jit(jnp.dot)
        f(a, b).block_until_ready()
        out[f"{m}x{k}x{n}"] = 2 * m * k * n / timeit(f, a, b, repeats=5) / 1e9
    return out


def profile_update(ctx, runner, peak: float) -> dict[str, dict[str, float]]:
    """Time and FLOPs of the three parts of an update round on one batch."""
    cfg = ctx.config
    indices = replay_sample_indices(runner.buffer, jax.random.key(2), cfg.batch_size, cfg.prioritized)
    batch = td3_update.make_batch(ctx, replay_gather(runner.buffer, indices), jnp.ones(indices.shape))
    train, hp, key = runner.train, runner.hparams, jax.random.key(3)
    # everything is passed as an argument: closed-over parameters would be
    # compile-time constants, which XLA folds and lays out differently
    y = jax.jit(lambda t, h, b, k: td3_update.critic_targets(ctx, t, h, b, k))(train, hp, batch, key)
    parts = {
        "critic_targets": lambda t, h, b, k, y: td3_update.critic_targets(ctx, t, h, b, k),
        "critic_update": lambda t, h, b, k, y: td3_update.critic_update(ctx, t, h, b, y)[:2],
        "actor_update": lambda t, h, b, k, y: td3_update.actor_update(ctx, t, h, b, k),
    }
    out = {}
    for name, fn in parts.items():
        args = (train, hp, batch, key, y)
        compiled = jax.jit(fn).lower(*args).compile()
        jax.block_until_ready(compiled(*args))
        seconds = timeit(compiled, *args, repeats=3)
        flops = count(fn, *args)
        out[name] = {
            "s": seconds,
            "matmul_flops": flops,
            "gflops": flops / seconds / 1e9,
            "roofline_fraction": flops / seconds / 1e9 / peak,
        }
        print(name, out[name], flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-agents", type=int, default=6)
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--segment-chunks", type=int, default=2)
    parser.add_argument("--out", default="experiments/results/bench_train.json")
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also time the parts of an update round (targets, critic step, actor step)",
    )
    args = parser.parse_args()

    result: dict = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
            "load_average_at_start": os.getloadavg(),
        }
    }
    roof = matmul_roofline()
    peak = max(roof.values())
    result["matmul_gflops"] = roof
    result["roofline_gflops"] = peak
    print("matmul GFLOP/s", roof, flush=True)

    # the paper's configuration (learning_starts only shortens the warm-up:
    # per-update cost does not depend on it)
    cfg = TD3Config(
        env="cooperative_navigation",
        env_kwargs={"num_agents": args.num_agents},
        model=TeamModel("sarnet"),
        buffer_capacity=args.capacity,
        learning_starts=256 * 4,
        segment_chunks=args.segment_chunks,
    )
    trainer = make_trainer(cfg)
    ctx = trainer.context
    item_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(td3_train._empty_chunk(ctx)))
    result["config"] = cfg.to_dict()
    result["replay_bytes"] = item_bytes * cfg.buffer_capacity

    t = time.perf_counter()
    runner = jax.jit(trainer.init)(jax.random.key(0))
    runner = jax.jit(trainer.warmup)(runner)
    jax.block_until_ready(runner)
    result["init_and_warmup_s_incl_compile"] = time.perf_counter() - t

    measured_updates = int(runner.train.updates)
    flop_runner = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), runner)
    collect = jax.jit(functools.partial(td3_train.collect_round, ctx), donate_argnums=0)
    update = jax.jit(lambda r, k: td3_update.update_round(ctx, r.hparams, (r.train, r.buffer), k))
    segment = jax.jit(trainer.train_segment, donate_argnums=0)
    timings = {}
    for name, fn, fargs in [
        ("update_round", update, (runner, jax.random.key(1))),
        ("collect_round", collect, (runner,)),
        ("train_segment", segment, (runner,)),
    ]:
        t = time.perf_counter()
        compiled = fn.lower(*fargs).compile()
        timings[f"{name}_compile_s"] = time.perf_counter() - t
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        timings[f"{name}_xla_cost_flops_loop_bodies_once"] = float(cost.get("flops", float("nan")))
        if name == "update_round":
            jax.block_until_ready(compiled(*fargs))
            timings[f"{name}_s"] = timeit(compiled, *fargs, repeats=3)
        else:
            runner = jax.block_until_ready(compiled(runner))[0]
            timings[f"{name}_s"], runner = time_chained(compiled, runner, 3 if name == "collect_round" else 2)
        print(name, timings[f"{name}_s"], flush=True)
    result["timings"] = timings

    # update rounds alternate critic-only / critic+actor (policy_delay 2)
    f_collect = count(functools.partial(td3_train.collect_round, ctx), flop_runner)
    upd = lambda r, k: td3_update.update_round(ctx, r.hparams, (r.train, r.buffer), k)
    f_update_actor = count(upd, flop_runner, jax.random.key(1), cond_branch="max")
    f_update_critic = count(upd, flop_runner, jax.random.key(1), cond_branch="min")
    f_update_mean = 0.5 * (f_update_actor + f_update_critic)
    rounds = cfg.segment_chunks
    f_segment = rounds * (f_collect + cfg.updates_per_chunk * f_update_mean)
    steps_per_segment = rounds * cfg.steps_per_round
    seg_s = timings["train_segment_s"]
    result["flops"] = {
        "collect_round": f_collect,
        "update_round_critic_only": f_update_critic,
        "update_round_with_actor": f_update_actor,
        "train_segment": f_segment,
    }
    # the measured update_round ran the branch its update counter selected
    ran_actor = (measured_updates + 1) % cfg.policy_delay == 0
    f_measured_update = f_update_actor if ran_actor else f_update_critic
    result["throughput"] = {
        "env_steps_per_s_full_loop": steps_per_segment / seg_s,
        "env_steps_per_s_acting_only": cfg.steps_per_round / timings["collect_round_s"],
        "update_round_gflops": f_measured_update / timings["update_round_s"] / 1e9,
        "update_round_roofline_fraction": f_measured_update / timings["update_round_s"] / 1e9 / peak,
        "full_loop_gflops": f_segment / seg_s / 1e9,
        "full_loop_roofline_fraction": f_segment / seg_s / 1e9 / peak,
        "paper_budget_env_steps": cfg.total_env_steps,
        "paper_budget_hours": cfg.total_env_steps / (steps_per_segment / seg_s) / 3600,
        "time_share": {
            "acting": rounds * timings["collect_round_s"] / seg_s,
            "updates": rounds * cfg.updates_per_chunk * timings["update_round_s"] / seg_s,
        },
    }
    result["targets"] = {
        "roofline_fraction_ge_0.4": result["throughput"]["full_loop_roofline_fraction"] >= 0.4,
        "paper_budget_le_2h": result["throughput"]["paper_budget_hours"] <= 2.0,
    }
    if args.profile:
        result["update_breakdown"] = profile_update(ctx, runner, result["roofline_gflops"])
    result["machine"]["load_average_at_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=float))
    print(json.dumps(result["throughput"], indent=2, default=float))


if __name__ == "__main__":
    main()
