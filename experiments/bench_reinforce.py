"""Env-steps per second of REINFORCE training on the traffic junction.

For every (environment, model) pair: build the ``sarnet`` preset (50
environments, one whole episode per update, the models' default widths),
compile ``train_segment`` (``--updates`` updates, no evaluation episodes), then
time ``--repeats`` warm segments and report the best and median env steps per
second (an env step = one step of one environment, all its car slots).

Also timed, to justify differentiating the rollout in place (see
:mod:`sarnet_jax.algos.reinforce.train`): the rollout alone without gradients
(``rollout_only``), and a forward pass of the model alone over one update's
observations (``model_forward``), the extra work a trainer that re-runs the
model over stored observations would do on top of the rollout and backward.

``--layouts onehot,compact`` times each pair on both observation layouts, one
right after the other (``compact_obs=True``: the model's first layer gathers
kernel rows instead of multiplying the one-hot vector; the same function).

Usage::

    python experiments/bench_reinforce.py --out experiments/results/bench_reinforce
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
from pathlib import Path

import jax
import jax.numpy as jnp

from experiments._timing import time_calls
from sarnet_jax.algos.reinforce import make_trainer, sarnet_preset
from sarnet_jax.algos.reinforce.rollout import act_policy, rollout_episodes
from sarnet_jax.algos.td3.config import TeamModel


def bench_one(env: str, model: str, num_envs: int, updates: int, repeats: int, layout: str = "onehot") -> dict:
    cfg = sarnet_preset(
        env=env,
        env_kwargs={"compact_obs": layout == "compact"},
        model=TeamModel(model),
        num_envs=num_envs,
        updates_per_epoch=updates,
        num_epochs=1,
        eval_envs=0,
    )
    trainer = make_trainer(cfg)
    ctx = trainer.context
    runner = jax.jit(trainer.init)(jax.random.key(0))
    segment = jax.jit(trainer.train_segment)
    seg = time_calls(segment, runner, repeats=repeats, chain=lambda out: (out[0],))
    compile_s, seg_times, runner = seg.first_call_s, list(seg.wall), seg.last[0]
    steps = ctx.steps_per_update * updates

    params = runner.train.params
    act = functools.partial(act_policy, ctx, True, False)
    rollout = jax.jit(lambda p, k: rollout_episodes(ctx, act, p, ctx.env_params, k, num_envs, 1).log_prob)
    rollout_s = time_calls(rollout, params, jax.random.key(2), repeats=repeats).wall

    obs = jax.random.uniform(jax.random.key(3), (ctx.episode_len, num_envs, ctx.num_agents, ctx.obs_dim))
    alive = jnp.ones(obs.shape[:-1], bool)

    @jax.jit
    def model_forward(p, obs, alive, key):
        def body(carry, xs):
            o, a, k = xs
            carry, out = ctx.model.apply(p, carry, o, a, k, True)
            return carry, out.logits

        keys = jax.random.split(key, obs.shape[0])
        return jax.lax.scan(body, ctx.model.initial_carry((num_envs,), ctx.num_agents), (obs, alive, keys))[1]

    forward_s = time_calls(model_forward, params, obs, alive, jax.random.key(5), repeats=repeats).wall
    update_s = statistics.median(seg_times) / updates
    return {
        "env": env,
        "model": model,
        "layout": layout,
        "obs_dim": ctx.obs_dim,
        "num_envs": num_envs,
        "episode_len": ctx.episode_len,
        "num_cars": ctx.num_agents,
        "steps_per_update": ctx.steps_per_update,
        "updates_per_segment": updates,
        "compile_s": round(compile_s, 2),
        "segment_s": [round(t, 4) for t in seg_times],
        "env_steps_per_s_best": round(steps / min(seg_times), 1),
        "env_steps_per_s_median": round(steps / statistics.median(seg_times), 1),
        "update_s_median": round(update_s, 5),
        "rollout_only_s_median": round(statistics.median(rollout_s), 5),
        "model_forward_s_median": round(statistics.median(forward_s), 5),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="tj6,tj10,tj20")
    parser.add_argument("--models", default="sarnet,commnet")
    parser.add_argument("--num-envs", type=int, default=50)
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--layouts", default="onehot", help="comma-separated subset of onehot,compact")
    parser.add_argument("--out", default="experiments/results/bench_reinforce")
    parser.add_argument(
        "--markdown-only", action="store_true", help="rewrite the .md from the existing .json without benchmarking"
    )
    args = parser.parse_args()
    if args.markdown_only:
        saved = json.loads(Path(args.out).with_suffix(".json").read_text())
        settings = saved.get("settings", {"num_envs": args.num_envs, "updates": args.updates, "repeats": args.repeats})
        write_markdown(Path(args.out), saved["meta"], settings, saved["rows"])
        return
    rows = []
    for env in args.envs.split(","):
        for model in args.models.split(","):
            for layout in args.layouts.split(","):
                if layout not in ("onehot", "compact"):
                    parser.error(f"--layouts: unknown layout {layout!r} (onehot, compact)")
                row = bench_one(env, model, args.num_envs, args.updates, args.repeats, layout)
                print(json.dumps(row), flush=True)
                rows.append(row)
    meta = {
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_after": os.getloadavg(),
        "preset": "sarnet (Adam, gamma 0.96, pre-step alive mask), model default widths, no eval episodes",
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    settings = {"num_envs": args.num_envs, "updates": args.updates, "repeats": args.repeats}
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "settings": settings, "rows": rows}, indent=2) + "\n")
    write_markdown(out, meta, settings, rows)


def write_markdown(out: Path, meta: dict, settings: dict, rows: list[dict]) -> None:
    lines = [
        "# REINFORCE training throughput (traffic junction)",
        "",
        f"`python experiments/bench_reinforce.py` on {meta['backend']} ({meta['cpu_count']} CPU cores, "
        f"load average after the run {', '.join(f'{x:.1f}' for x in meta['load_average_after'])}; "
        "the machine was shared with other jobs, so these are lower bounds). "
        f"{settings['num_envs']} environments, one whole episode per update, {settings['updates']} updates "
        f"per timed segment, {settings['repeats']} repeats.",
        "",
        "| env | model | layout (obs width) | cars | T | env steps / update | env steps/s (median) | best "
        "| compile s | update s | rollout only s | model forward s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['model']} | {r.get('layout', 'onehot')} ({r.get('obs_dim', '?')}) "
            f"| {r['num_cars']} | {r['episode_len']} | {r['steps_per_update']} "
            f"| {r['env_steps_per_s_median']:.0f} | {r['env_steps_per_s_best']:.0f} | {r['compile_s']:.0f} "
            f"| {r['update_s_median']:.4f} | {r['rollout_only_s_median']:.4f} | {r['model_forward_s_median']:.4f} |"
        )
    extra = [r["model_forward_s_median"] / r["update_s_median"] for r in rows]
    lines += [
        "",
        "`update s`: one whole update (rollout inside `value_and_grad`, returns, loss, optimiser step). "
        "`rollout only s`: the same rollout without gradients. `model forward s`: the model alone "
        "over one update's observations, the work a re-running trainer would add per update.",
        "",
        f"Differentiating the rollout in place avoids that second forward pass: a re-running trainer "
        f"would need {100 * min(extra):.0f}–{100 * max(extra):.0f} % more time per update on these "
        "settings (model forward / update).",
        "",
    ]
    pairs = {(r["env"], r["model"]): r for r in rows if r.get("layout") == "onehot"}
    for r in rows:
        base = pairs.get((r["env"], r["model"])) if r.get("layout") == "compact" else None
        if base is not None:
            ratio = base["update_s_median"] / r["update_s_median"]
            lines.append(f"- {r['env']} {r['model']}: the compact layout trains {ratio:.2f}× as fast per update.")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
