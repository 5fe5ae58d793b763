"""The TD3 critics' layouts side by side: per-agent critics (the original),
a shared batch, and the shared trunk on a shared batch.

For each fast-preset cell, one ``train_segment`` (acting + updates at the
preset's ratio) of one seed is compiled per variant, then the variants are
timed in turn, round after round in one process (these machines are noisy:
only ratios measured side by side are reported), compile time excluded,
``block_until_ready`` on every call. The matmul FLOPs of each segment program
are counted from its jaxpr (``bench_train.matmul_flops``).

Usage: ``python -m experiments.bench_critic_arch [--cells pp6v2/sarnet cn6/sarnet]
[--segment-chunks 2] [--rounds 5] [--out experiments/results/bench_critic_arch] [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import jax

#: variant name → the config fields it changes on the fast preset
VARIANTS: dict[str, dict[str, Any]] = {
    "per_agent": {},
    "shared_batch": {"shared_batch": True},
    "shared_trunk": {"shared_batch": True, "critic_arch": "shared_trunk"},
}


def _fast_config(cell: str, budget: int, segment_chunks: int, quick: bool = False) -> Any:
    from experiments import configs

    (found,) = [c for c in configs.cells("fast", budget=budget, quick=quick) if c.name == cell]
    return dataclasses.replace(found.config, segment_chunks=segment_chunks)


def bench_cell(cell: str, budget: int, segment_chunks: int, rounds: int, quick: bool = False) -> dict[str, Any]:
    """Median seconds per segment, env steps per second and matmul GFLOP of
    every variant on ``cell``; ratios to ``per_agent``."""
    from experiments.bench_train import matmul_flops
    from sarnet_jax.algos.td3 import make_trainer

    programs, rows = {}, {}
    for name, changes in VARIANTS.items():
        cfg = dataclasses.replace(_fast_config(cell, budget, segment_chunks, quick), **changes)
        cfg.validate()
        trainer = make_trainer(cfg)
        runner = jax.block_until_ready(jax.jit(lambda k, t=trainer: t.warmup(t.init(k)))(jax.random.key(0)))
        flops = matmul_flops(jax.make_jaxpr(trainer.train_segment)(runner).jaxpr)
        segment = jax.jit(trainer.train_segment, donate_argnums=0)
        start = time.perf_counter()
        runner, _ = jax.block_until_ready(segment(runner))
        compile_s = time.perf_counter() - start
        programs[name] = [segment, runner]
        steps = cfg.segment_chunks * cfg.num_envs * cfg.chunk_len
        rows[name] = {"compile_and_first_s": compile_s, "env_steps": steps, "gflop": flops / 1e9, "wall_s": []}
    for _ in range(rounds):  # interleaved, so drift in the machine's load hits every variant alike
        for name, prog in programs.items():
            start = time.perf_counter()
            prog[1], _ = jax.block_until_ready(prog[0](prog[1]))
            rows[name]["wall_s"].append(time.perf_counter() - start)
    base = statistics.median(rows["per_agent"]["wall_s"])
    for row in rows.values():
        med = statistics.median(row["wall_s"])
        row.update(
            median_s=med,
            env_steps_per_s=row["env_steps"] / med,
            time_vs_per_agent=med / base,
            gflop_vs_per_agent=row["gflop"] / rows["per_agent"]["gflop"],
        )
    return rows


def to_markdown(report: dict[str, Any]) -> str:
    lines = [
        "# TD3 critic layouts: per-agent critics, shared batch, shared trunk",
        "",
        f"`{report['command']}`, {report['date']}, commit `{report['commit']}`, {report['wall_s']:.0f} s in all.",
        "",
        f"- Machine: {report['machine']}.",
        f"- One seed; one `train_segment` of {report['segment_chunks']} chunk rounds of the fast preset "
        f"(its `segment_chunks` lowered for timing; everything else the preset's), median of "
        f"{report['rounds']} warm calls per variant, the variants interleaved; compile excluded.",
        "",
        "| cell | variant | s / segment | × per-agent time | env steps / s | matmul GFLOP | × per-agent GFLOP |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for cell, rows in report["cells"].items():
        for name, r in rows.items():
            lines.append(
                f"| {cell} | {name} | {r['median_s']:.3f} | {r['time_vs_per_agent']:.2f} | "
                f"{r['env_steps_per_s']:,.0f} | {r['gflop']:.2f} | {r['gflop_vs_per_agent']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    from experiments.bench_suite import _git_commit, machine_info
    from sarnet_jax.rundir import command_line

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", nargs="+", default=["pp6v2/sarnet", "cn6/sarnet"])
    parser.add_argument("--budget", type=int, default=160_000, help="the preset's budget (sets its buffer)")
    parser.add_argument("--segment-chunks", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", default="experiments/results/bench_critic_arch")
    parser.add_argument("--quick", action="store_true", help="smoke mode: the cells' tiny quick configs")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    info = machine_info()
    report = {
        "command": command_line("python -m experiments.bench_critic_arch", argv),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "commit": _git_commit(),
        "machine": f"{info.get('cpu')} ({info.get('cpu_count')} cores)",
        "machine_info": info,
        "segment_chunks": args.segment_chunks,
        "rounds": args.rounds,
        "quick": args.quick,
        "cells": {c: bench_cell(c, args.budget, args.segment_chunks, args.rounds, args.quick) for c in args.cells},
    }
    report["wall_s"] = time.perf_counter() - start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    (out / "bench.md").write_text(to_markdown(report))
    print(to_markdown(report))
    return report


if __name__ == "__main__":
    main()
