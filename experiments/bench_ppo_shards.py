"""Data-parallel PPO: one run's ``train_segment`` with its environments in 1, 2,
... shards (``ReinforceConfig.env_shards``), side by side in one process.

The config is the quickstart's (:func:`experiments.configs.quickstart_config`:
SARNet, discrete CN N = 3, 64 environments × one 100-step episode per update,
4 epochs × 4 minibatches, 2 epochs of 10 updates per segment) with only
``env_shards`` changed. Each variant is compiled and warmed up first (compile
time reported, not timed), then the variants' segments are timed in turns,
``--repeats`` rounds of one segment each (ABAB..., so that a slow spell of a
shared machine hits every variant), each ended by ``block_until_ready``; the
table gives the median and the ratio to one shard measured in the same run.
With ``S`` shards and at least ``S`` devices (``sharding.use_cpu_cores()``
shows JAX one device per CPU core, as the ``sarnet-jax`` command does) the
shards run under ``shard_map``; with fewer they are vmapped on one device (the
same numbers, no speed-up).

Usage::

    python -m experiments.bench_ppo_shards --out experiments/results/bench_ppo_shards
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any, Sequence


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_ppo_shards", description=__doc__.split("\n\n")[0])
    p.add_argument("--shards", default="1,2", help="comma-separated env_shards values (default 1,2)")
    p.add_argument("--repeats", type=int, default=5, help="timed rounds (one segment per variant each)")
    p.add_argument("--out", type=Path, default=Path("experiments/results/bench_ppo_shards"))
    p.add_argument("--quick", action="store_true", help="smoke mode: the preset's tiny sizes")
    args = p.parse_args(argv)
    shards = [int(s) for s in args.shards.split(",")]

    import jax

    from experiments import configs
    from sarnet_jax import rundir, runs
    from sarnet_jax.sharding import env_shard_mesh

    base = (
        configs.fast_ppo_config(configs.QUICKSTART_ENV, "sarnet", budget=0, quick=True)
        if args.quick
        else configs.quickstart_config()
    )
    variants = {}
    for s in shards:
        cfg = base.replace(env_shards=s)
        comp = runs.compiled(cfg, 1)
        start = time.perf_counter()
        state = comp.init(jax.random.key(0))
        state, _ = comp.train_segment(state)
        jax.block_until_ready(state)
        variants[s] = {
            "comp": comp,
            "state": state,
            "compile_s": time.perf_counter() - start,
            "wall": [],
            "mapped": "shard_map" if env_shard_mesh(s) is not None else ("vmap" if s > 1 else "-"),
        }
    for _ in range(args.repeats):
        for v in variants.values():
            start = time.perf_counter()
            v["state"], _ = v["comp"].train_segment(v["state"])
            jax.block_until_ready(v["state"])
            v["wall"].append(time.perf_counter() - start)
    steps = configs.env_steps_of(base) // base.num_segments
    one = statistics.median(variants[shards[0]]["wall"])
    rows = [
        {
            "env_shards": s,
            "mapped": v["mapped"],
            "compile_and_first_segment_s": v["compile_s"],
            "segment_s_median": statistics.median(v["wall"]),
            "segment_s": v["wall"],
            "env_steps_per_s": steps / statistics.median(v["wall"]),
            "speedup_vs_first": one / statistics.median(v["wall"]),
        }
        for s, v in variants.items()
    ]
    report = {
        "command": rundir.command_line("python -m experiments.bench_ppo_shards", argv),
        "git_commit": rundir.git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "load_average_after": list(os.getloadavg()),
        "config": {
            "num_envs": base.num_envs,
            "num_minibatches": base.num_minibatches,
            "ppo_epochs": base.ppo_epochs,
            "updates_per_segment": base.updates_per_epoch * base.epochs_per_segment,
            "env_steps_per_segment": steps,
            "quick": bool(args.quick),
        },
        "repeats": args.repeats,
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "README.md").write_text(markdown(report))
    print(markdown(report))
    return report


def markdown(report: dict[str, Any]) -> str:
    c = report["config"]
    lines = [
        "# Data-parallel PPO: one run's segment time against its environment shards",
        "",
        f"`{report['command']}` at {report['git_commit']}, {report['date']}; {len(report['devices'])} device(s) "
        f"({report['cpu_count']} CPU cores), load average after "
        f"{', '.join(f'{x:.1f}' for x in report['load_average_after'])}.",
        f"The quickstart preset ({c['num_envs']} environments, {c['ppo_epochs']} epochs × {c['num_minibatches']} "
        f"minibatches, {c['updates_per_segment']} updates = {c['env_steps_per_segment']:,} env steps per segment), "
        f"only `env_shards` changed; compile excluded; the variants timed in turns, {report['repeats']} rounds, "
        "each segment ended by `block_until_ready`.",
        "",
        "| env_shards | mapped by | segment s (median) | env steps/s | speed-up vs first row "
        "| compile + first segment s |",
        "|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['env_shards']} | {r['mapped']} | {r['segment_s_median']:.3f} | {r['env_steps_per_s']:,.0f} "
            f"| {r['speedup_vs_first']:.2f}× | {r['compile_and_first_segment_s']:.1f} |"
        )
    lines += [
        "",
        "The shards change the numbers (each draws its own noise and minibatches), not the algorithm: "
        "see `sarnet_jax/algos/reinforce/ppo.py`.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    from sarnet_jax.sharding import use_cpu_cores

    use_cpu_cores()
    main()
