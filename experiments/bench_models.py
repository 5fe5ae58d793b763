"""Time every communication architecture at the shapes the trainers use.

Two workloads per model, at the default (paper) widths:

- **update**: a ``lax.scan`` unroll over ``T`` steps of ``B`` sequences of
  ``N`` agents with ``train=True`` (dropout / gate noise on), the TD3 update
  shape (256 × 10 × 6); timed forward only and forward + backward
  (``value_and_grad`` of a scalar of the logits and values w.r.t. the params).
- **act**: one step for ``E`` environments × ``N`` agents (200 × 6), the
  acting shape; timed forward (``train=False``) and forward + backward.

Every function is jitted and compiled before timing; a timing is the median
of ``--repeats`` calls, each ended by ``block_until_ready``. Usage::

    python experiments/bench_models.py [--repeats 20] [--out experiments/results/bench_models]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from datetime import datetime, timezone

import jax
import jax.numpy as jnp

from experiments._timing import time_calls
from sarnet_jax import models

MODELS = {
    "sarnet": {},
    "tarmac": {},
    "commnet": {},
    "ic3net": {"gate": "learned", "gate_mode": "gumbel"},
    "rmaddpg": {},
}


def unroll_loss(model, params, carry, obs, alive, key, train):
    """``obs: [T, B, N, O]`` -> scalar; a stand-in for an actor loss over a sequence."""

    def body(carry, inputs):
        obs_t, key_t = inputs
        carry, out = model.apply(params, carry, obs_t, alive, key_t, train)
        return carry, jnp.mean(out.logits**2) + jnp.mean(out.value**2)

    keys = jax.random.split(key, obs.shape[0])
    _, losses = jax.lax.scan(body, carry, (obs, keys))
    return jnp.mean(losses)


def _time(fn, args, repeats):
    """``(compile wall s, median wall s, median process CPU s)`` per call.

    The CPU time counts every thread of this process; on a shared host it is
    the less contention-sensitive of the two."""
    t = time_calls(fn, *args, repeats=repeats)
    return t.first_call_s, t.median_wall, t.median_cpu


def bench_model(name, kwargs, obs_dim, action_dim, num_agents, batch, steps, envs, repeats):
    model = models.make(name, **kwargs)
    key = jax.random.key(0)
    params = model.init(key, obs_dim, action_dim, num_agents)
    num_params = sum(x.size for x in jax.tree.leaves(params))
    obs = jax.random.normal(key, (steps, batch, num_agents, obs_dim))
    alive = jnp.ones((batch, num_agents), bool)
    carry = model.initial_carry((batch,), num_agents)

    fwd = jax.jit(lambda p, c, o, k: unroll_loss(model, p, c, o, alive, k, True))
    fwd_bwd = jax.jit(jax.value_and_grad(lambda p, c, o, k: unroll_loss(model, p, c, o, alive, k, True)))
    act_obs = jax.random.normal(jax.random.fold_in(key, 1), (envs, num_agents, obs_dim))
    act_alive = jnp.ones((envs, num_agents), bool)
    act_carry = model.initial_carry((envs,), num_agents)
    act = jax.jit(lambda p, c, o: model.apply(p, c, o, act_alive, None, False))
    act_loss = lambda p, c, o: jnp.mean(model.apply(p, c, o, act_alive, None, False)[1].logits ** 2)  # noqa: E731
    act_fwd_bwd = jax.jit(jax.value_and_grad(act_loss))

    row = {"model": name, "config": kwargs, "num_params": int(num_params)}
    for label, fn, args in [
        ("update_fwd", fwd, (params, carry, obs, key)),
        ("update_fwd_bwd", fwd_bwd, (params, carry, obs, key)),
        ("act_fwd", act, (params, act_carry, act_obs)),
        ("act_fwd_bwd", act_fwd_bwd, (params, act_carry, act_obs)),
    ]:
        row[f"{label}_compile_s"], row[f"{label}_s"], row[f"{label}_cpu_s"] = _time(fn, args, repeats)
    return row


def to_markdown(result):
    meta = result["meta"]
    lines = [
        "# Model forward/backward timings",
        "",
        f"Device: {meta['device']} ({meta['platform']}, {meta['cpu_count']} CPU cores visible); "
        f"jax {meta['jax']}; {meta['date']}.",
        f"Shapes: update = {meta['batch']} sequences × {meta['steps']} steps × {meta['num_agents']} agents "
        f"(lax.scan, train=True); act = {meta['envs']} envs × {meta['num_agents']} agents (one step). "
        f"obs_dim {meta['obs_dim']}, {meta['action_dim']} actions, default widths. "
        f"Median of {meta['repeats']} calls after compilation, in milliseconds. "
        f"Host 1-minute load average {meta['load_avg_1m_start']:.1f} at the start, "
        f"{meta['load_avg_1m_end']:.1f} at the end (the host is shared: above the core count, timings are inflated).",
        "",
        "Each cell is wall ms / process-CPU ms (CPU time sums all threads of the process).",
        "",
        "| model | params | update fwd | update fwd+bwd | act fwd | act fwd+bwd | compile update fwd+bwd (s) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    cell = lambda row, label: f"{1e3 * row[label + '_s']:.1f} / {1e3 * row[label + '_cpu_s']:.1f}"  # noqa: E731
    for row in result["rows"]:
        lines.append(
            f"| {row['model']} | {row['num_params']:,} | {cell(row, 'update_fwd')} | {cell(row, 'update_fwd_bwd')} | "
            f"{cell(row, 'act_fwd')} | {cell(row, 'act_fwd_bwd')} | {row['update_fwd_bwd_compile_s']:.1f} |"
        )
    if meta.get("note"):
        lines += ["", meta["note"]]
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", default=",".join(MODELS), help="comma-separated subset of " + ",".join(MODELS))
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--envs", type=int, default=200)
    parser.add_argument("--num-agents", type=int, default=6)
    parser.add_argument("--obs-dim", type=int, default=18, help="18 = cooperative navigation with 6 agents")
    parser.add_argument("--action-dim", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--note", default="", help="free text appended to the markdown table")
    parser.add_argument("--out", default="experiments/results/bench_models", help="writes OUT.json and OUT.md")
    args = parser.parse_args()

    names = args.models.split(",")
    unknown = [n for n in names if n not in MODELS]
    if unknown:
        parser.error(f"unknown --models {unknown}; choose from {list(MODELS)}")
    device = jax.devices()[0]
    meta = {
        "device": getattr(device, "device_kind", str(device)),
        "platform": device.platform,
        "cpu_count": os.cpu_count(),
        "host": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "batch": args.batch,
        "steps": args.steps,
        "envs": args.envs,
        "num_agents": args.num_agents,
        "obs_dim": args.obs_dim,
        "action_dim": args.action_dim,
        "repeats": args.repeats,
        "note": args.note,
        "load_avg_1m_start": os.getloadavg()[0],
    }
    rows = []
    for name in names:
        row = bench_model(
            name,
            MODELS[name],
            args.obs_dim,
            args.action_dim,
            args.num_agents,
            args.batch,
            args.steps,
            args.envs,
            args.repeats,
        )
        print(json.dumps(row), flush=True)
        rows.append(row)
    meta["load_avg_1m_end"] = os.getloadavg()[0]
    result = {"meta": meta, "rows": rows}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out + ".json", "w") as f:
        json.dump(result, f, indent=2)
    with open(args.out + ".md", "w") as f:
        f.write(to_markdown(result))
    print(to_markdown(result))


if __name__ == "__main__":
    main()
