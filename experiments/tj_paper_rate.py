"""Trained traffic-junction cells evaluated at the curriculum's intended final
add rate, next to the rate the table evaluated them at.

The ``tj_fast`` protocol evaluates at the curriculum's last stage
(:func:`sarnet_jax.evaluate.protocol_env_params`). The original's flooring of
the accumulated rate to 0.01 ends a curriculum below its maximum when the
accumulation falls short of it: in the fast preset's curricula (90
increments) 0.1 → 0.3 ends at 0.29, 0.05 → 0.2 at 0.20, and 0.02 → 0.05 at
**0.04**, a fifth fewer cars than the 0.05 the paper's TJ N = 20 runs at. This script
restores each run's latest checkpoint and evaluates it with the same protocol
(the table's, read from its ``results.json``: ``tj_fast`` runs 4,000
greedy episodes per seed; evaluation key ``10_000 + seed``) at both
rates: the curriculum's last (which reproduces the table's figure) and its
``add_rate_max`` (0.3 / 0.2 / 0.05, the paper's fixed rates).

``python -m experiments.tj_paper_rate --out DIR RESULTS_DIR...``: every run
under ``RESULTS_DIR/runs/`` with a checkpoint; ``--cells`` keeps the runs
whose directory name contains one of its strings. Writes ``DIR/results.json``
and ``DIR/README.md``; runs an earlier call wrote to ``DIR`` are kept (one
evaluated again is replaced).
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import numpy as np

from experiments import tables
from sarnet_jax import rundir, runs
from sarnet_jax.evaluate import TJ_EVAL, EvalConfig, is_traffic_junction, make_evaluate, protocol_env_params
from sarnet_jax.seed_stats import aggregate_metrics, format_ci

#: the metrics the table reports for a junction: crash-free episodes, and the fraction of steps before the first crash
METRICS = (("crash-free", "crash_free"), ("steps before first crash", "success_steps"))


def always_gas(config: Any, env_params: Any, key: jax.Array, episodes: int) -> float:
    """Crash-free fraction of ``episodes`` episodes in which every car always
    presses GAS (the trainer's constant-action evaluation,
    :func:`sarnet_jax.algos.reinforce.rollout.evaluate_fixed`, of the run's
    ``config`` at ``env_params``): the level a policy that never brakes reaches."""
    from sarnet_jax.algos.reinforce import make_trainer
    from sarnet_jax.algos.reinforce.rollout import evaluate_fixed

    ctx = make_trainer(config).context
    fixed = jax.jit(lambda k, p: evaluate_fixed(ctx, 0, k, episodes, p))
    return float(fixed(key, env_params)["success"])


def evaluate_run(run_dir: Path, protocol: EvalConfig = TJ_EVAL) -> dict[str, Any]:
    """The run's latest checkpoint under ``protocol`` at the curriculum's
    final rate and at its ``add_rate_max``: ``{"final_rate", "max_rate",
    "at_final", "at_max", ...}`` with per-seed metrics and their aggregates."""
    run = runs.load(run_dir)
    env, env_params = run.env
    if not is_traffic_junction(env):
        raise SystemExit(f"{run_dir} is not a traffic-junction run")
    final = protocol_env_params(env_params)
    rates = {"at_final": final, "at_max": env_params.fixed_rate(float(run.config.env_kwargs["add_rate_max"]))}
    keys = runs.seed_keys([10_000 + s for s in run.seeds])
    out: dict[str, Any] = {
        "run_dir": str(run_dir),
        "checkpoint_segment": run.step,
        "seeds": list(run.seeds),
        "env_steps_per_seed": run.meta.get("env_steps_per_seed"),
        "eval": protocol.to_dict(),
    }
    several = len(run.seeds) > 1
    for name, params in rates.items():
        out[name.replace("at_", "") + "_rate"] = round(float(params.add_rate()), 6)
        evaluate = make_evaluate(env, params, run.policy, protocol, seeds=several)
        metrics = jax.device_get(evaluate(run.params, keys))
        per_seed = {k: np.atleast_1d(np.asarray(v, np.float64)).tolist() for k, v in sorted(metrics.items())}
        gas = always_gas(run.config, params, jax.random.key(20_000), protocol.num_envs * protocol.num_rounds)
        out[name] = {"per_seed": per_seed, "aggregate": aggregate_metrics(per_seed), "always_gas_crash_free": gas}
    return out


def table_protocol(source: Path, slug: str) -> EvalConfig:
    """The evaluation protocol ``source/results.json`` records for the cell
    whose run directory is ``runs/<slug>`` (the table's own, so the first
    evaluation reproduces its figure), else the junction's default."""
    path = source / "results.json"
    cells = json.loads(path.read_text()).get("cells", {}) if path.exists() else {}
    for name, res in cells.items():
        if name.replace("/", "_") == slug and "eval" in res:
            return EvalConfig.from_dict(res["eval"])
    return TJ_EVAL


def markdown(results: dict[str, Any]) -> str:
    lines = [
        "# Traffic junction at the curriculum's intended final add rate",
        "",
        *[
            f"Command (runs {', '.join(part['runs'])}): `{part['command']}`, commit `{part['git_commit']}`, "
            f"date {part['date']}, {part['wall_time_s']:.0f} s.\n"
            for part in results["parts"]
        ],
        "Each run's latest checkpoint, evaluated with its table's protocol (`tj_fast`: 4,000 greedy episodes per "
        "seed; evaluation key 10,000 + seed) at the rate the table used (the curriculum's last stage, after the "
        "original's flooring to 0.01) and at the curriculum's `add_rate_max` (the paper's fixed rate). "
        "Mean ± 95 % CI (Student t) over seeds. `always-GAS`: the crash-free fraction of as many episodes "
        "with every car pressing GAS (key 20,000), the level of a policy that never brakes.",
        "",
        "| run | env steps | rate (table) | crash-free | steps before first crash | always-GAS | rate (max) "
        "| crash-free | steps before first crash | always-GAS |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, res in results["runs"].items():
        steps = res.get("env_steps_per_seed")
        row = [f"`{name}`", "?" if steps is None else f"{steps:.3g}"]
        for rate in ("final", "max"):
            agg = res[f"at_{rate}"]["aggregate"]
            row.append(f"{res[f'{rate}_rate']:g}")
            row += [format_ci(agg[key], 3) if key in agg else "–" for _, key in METRICS]
            row.append(f"{res[f'at_{rate}']['always_gas_crash_free']:.3f}")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Per seed (crash-free, at the table's rate → at the max rate):", ""]
    for name, res in results["runs"].items():
        a = res["at_final"]["per_seed"]["crash_free"]
        b = res["at_max"]["per_seed"]["crash_free"]
        pairs = ", ".join(f"{x:.3f} → {y:.3f}" for x, y in zip(a, b))
        lines.append(f"- `{name}` (seeds {res['seeds']}): {pairs}")
    return "\n".join([*lines, "", tables.GENERATED_END, ""])


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m experiments.tj_paper_rate", description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", type=Path, help="results directories holding runs/<cell>/checkpoints")
    p.add_argument("--cells", default=None, help="comma-separated strings; keep the runs whose name contains one")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    args = p.parse_args(argv)
    wanted = args.cells.split(",") if args.cells else None
    found: dict[str, tuple[Path, EvalConfig]] = {}
    for src in args.sources:
        for d in sorted((src / "runs").glob("*")):
            if rundir.checkpoint_steps(d) and (wanted is None or any(w in d.name for w in wanted)):
                found[f"{src.name}/{d.name}"] = d, table_protocol(src, d.name)
    if not found:
        raise SystemExit("no run with a checkpoint matches")
    t0 = time.time()
    # an earlier call's runs stay (re-evaluated ones are replaced): one table over several calls
    path = args.out / "results.json"
    results: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {"parts": [], "runs": {}}
    part = {
        "command": rundir.command_line("python -m experiments.tj_paper_rate", argv),
        "git_commit": rundir.git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "runs": list(found),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    for name, (d, protocol) in found.items():
        print(f"[tj_paper_rate] {name}")
        results["runs"][name] = evaluate_run(d, protocol)
    part["wall_time_s"] = time.time() - t0
    for earlier in results["parts"]:
        earlier["runs"] = [r for r in earlier["runs"] if r not in found]
    results["parts"] = [p for p in results["parts"] if p["runs"]] + [part]
    rundir.write_json(path, results)
    tables.write_keeping_notes(args.out / "README.md", markdown(results))
    print(f"wrote {args.out / 'results.json'} and {args.out / 'README.md'}")
    return results


if __name__ == "__main__":
    main()
