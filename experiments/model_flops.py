"""FLOPs a model costs per environment step on the traffic junction, and the
throughput bound they set at a measured matmul roofline.

``python -m experiments.model_flops --out experiments/results/model_flops``
compiles one step of each model over ``--num-envs`` environments of each
junction preset (all ``N`` car slots; the models compute every slot, alive or
not) and reads XLA's cost analysis of two programs: the forward step (acting,
evaluation) and its gradient with respect to the parameters and the carry (a
training step of the on-policy trainer, which differentiates the rollout in
place: forward and backward, no second forward). No loop is in either program,
so the count is exact (XLA counts a ``while`` body once).

The bound: a training step cannot run faster than ``roofline / FLOPs per env
step`` environment steps per second. ``--roofline-gflops`` is the best matmul
rate measured on the machine (``experiments/results/bench_train.md``: 177
GFLOP/s, 2 cores, idle).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

import envs
from sarnet_jax import models

#: (label, model name, config, compact observation) at the paper's widths (128, the ``tj_fast``
#: preset) and the fast ones (64); ``compact``: the env's ``compact_obs=True``, read by the model's
#: first layer as a gather
MODELS: tuple[tuple[str, str, dict[str, Any], bool], ...] = (
    ("SARNet 128", "sarnet", {}, False),
    ("SARNet 128, compact obs", "sarnet", {}, True),
    ("TarMAC 128", "tarmac", {}, False),
    ("CommNet 128", "commnet", {}, False),
    ("IC3Net 128 (forced gate)", "ic3net", {"gate": "always"}, False),
    ("SARNet 64", "sarnet", {"encoder_units": 64, "lstm_units": 64, "action_units": 64}, False),
    ("CommNet 64", "commnet", {"encoder_units": 64, "lstm_units": 64}, False),
)


def _flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    return float((cost[0] if isinstance(cost, list) else cost)["flops"])


def step_flops(
    model_name: str, config: dict[str, Any], env_name: str, num_envs: int, compact: bool = False
) -> dict[str, float]:
    """``{"forward", "train"}``: FLOPs per environment step (all ``N`` slots)
    of one model step and of its gradient, at ``num_envs`` environments."""
    env, _ = envs.make(env_name, compact_obs=compact)
    n, obs_dim = env.num_cars, env.obs_dim
    layout = env.compact_layout()
    model = models.make(model_name, **config, **({} if layout is None else {"obs_layout": layout}))
    params = model.init(jax.random.key(0), obs_dim, 2, n)
    carry = model.initial_carry((num_envs,), n)
    obs = jnp.ones((num_envs, n, obs_dim))
    alive = jnp.ones((num_envs, n), bool)

    def forward(p, c, o):
        return model.apply(p, c, o, alive, jax.random.key(1), True)[1].logits

    def loss(p, c, o):
        c2, out = model.apply(p, c, o, alive, jax.random.key(1), True)
        return jnp.sum(out.logits) + jnp.sum(out.value) + sum(jnp.sum(x) for x in jax.tree.leaves(c2))

    train = jax.grad(loss, argnums=(0, 1))
    return {
        "forward": _flops(forward, params, carry, obs) / num_envs,
        "train": _flops(train, params, carry, obs) / num_envs,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="tj6,tj10,tj20")
    parser.add_argument("--num-envs", type=int, default=400, help="environments per step (the tj_fast preset's 400)")
    parser.add_argument("--roofline-gflops", type=float, default=177.0)
    parser.add_argument(
        "--only", default=None, help="only the models whose label contains one of these (comma-separated)"
    )
    parser.add_argument("--out", default=None, help="write OUT.json and OUT.md")
    args = parser.parse_args(argv)
    rows = []
    for env_name in args.envs.split(","):
        for label, name, config, compact in MODELS:
            if args.only and not any(part in label for part in args.only.split(",")):
                continue
            f = step_flops(name, config, env_name, args.num_envs, compact)
            rows.append(
                {
                    "env": env_name,
                    "model": label,
                    "forward_mflop_per_env_step": f["forward"] / 1e6,
                    "train_mflop_per_env_step": f["train"] / 1e6,
                    "bound_env_steps_per_s": args.roofline_gflops * 1e9 / f["train"],
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    result = {"num_envs": args.num_envs, "roofline_gflops": args.roofline_gflops, "rows": rows}
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
        out.with_suffix(".md").write_text(markdown(result, " ".join(argv or [])))
    return result


def markdown(result: dict[str, Any], argv: str) -> str:
    lines = [
        "# Model FLOPs per traffic-junction step, and the throughput bound they set",
        "",
        f"`python -m experiments.model_flops {argv}`: XLA's cost analysis of one model step over "
        f"{result['num_envs']} environments (every car slot), forward and forward + backward (a training step "
        "of the on-policy trainer, which differentiates the rollout in place). The bound is "
        f"{result['roofline_gflops']:.0f} GFLOP/s (the best matmul rate measured on this 2-core machine, "
        "`bench_train.md`) over the training FLOPs: no training run of that model can step faster.",
        "",
        "| env | model | forward MFLOP / env step | train MFLOP / env step | bound (env steps/s) |",
        "|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['env']} | {r['model']} | {r['forward_mflop_per_env_step']:.2f} "
            f"| {r['train_mflop_per_env_step']:.2f} | {r['bound_env_steps_per_s']:,.0f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
