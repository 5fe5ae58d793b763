"""Attention analysis (the paper's Fig. 3 top): agent 1's attention over an
episode against its normalised distances to the other agents.

``python -m experiments.attention --seeds 5 [--budget STEPS] [--quick]``
trains the SARNet cell (cooperative navigation N = 6) like the other tables,
then records one evaluation episode per seed with the deterministic policy and
writes ``attention_seed<i>.png``, ``attention_seed<i>.gif`` (the episode with
attention edges) and ``attention.json`` (the recorded weights and distances,
plus their Pearson correlation per seed: negative means closer agents get
more attention). ``--run DIR`` analyses an existing run directory instead of
training (e.g. a ``table1`` run of ``cn6/sarnet``).
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from experiments.tables import RESULTS, run_table
from sarnet_jax import rundir, runs
from sarnet_jax.evaluate import record_episode
from sarnet_jax.render import attention_and_distances, plot_attention_analysis, render_episode

#: steps a ``--quick`` run's GIFs show
QUICK_GIF_STEPS = 5


def analyse(
    run_dir: Path,
    out: Path,
    *,
    command: str,
    team: str = "agents",
    agent: int = 0,
    gif_steps: int | None = None,
) -> dict[str, Any]:
    """Record one episode per seed of ``run_dir`` and plot/save the analysis
    (``attention.json``, ``attention.md``, the PNGs and GIFs; ``gif_steps``:
    the GIFs show only the first steps, as ``--quick`` does)."""
    loaded = runs.load(run_dir)
    env, env_params = loaded.env
    record = jax.jit(lambda p, k: record_episode(env, env_params, loaded.policy, p, k))
    model = loaded.policy.models[team].name
    label = {"sarnet": "SARNet", "tarmac": "TarMAC"}.get(model, model)
    summary: dict[str, Any] = {
        "run_dir": str(run_dir),
        "model": model,
        "agent": agent + 1,
        "team": team,
        "seeds": {},
    }
    for i, seed in enumerate(loaded.seeds):
        traj = record(loaded.seed_params(i), jax.random.key(20_000 + seed))
        att, dist = attention_and_distances(env, traj, team, agent)
        others = [j for j in range(att.shape[1]) if j != agent]
        corr = float(np.corrcoef(att[:, others].ravel(), dist[:, others].ravel())[0, 1])
        plot_attention_analysis(
            env,
            traj,
            team,
            out / f"attention_seed{seed}.png",
            agent=agent,
            title=f"{label}, CN N={env.num_agents(team)}, seed {seed}",
        )
        render_episode(
            env,
            env_params,
            traj,
            out / f"attention_seed{seed}.gif",
            attention_teams=(team,),
            title=f"seed {seed}",
            max_steps=gif_steps,
        )
        summary["seeds"][str(seed)] = {
            "attention": att.tolist(),
            "normalised_distance": dist.tolist(),
            "pearson_attention_vs_distance": corr,
        }
        print(f"seed {seed}: corr(attention, normalised distance) = {corr:+.3f}")
    meta_path = Path(run_dir) / "run.json"
    summary["training_run"] = json.loads(meta_path.read_text()) if meta_path.exists() else None
    summary["command"] = command
    summary["git_commit"] = rundir.git_commit()
    summary["date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    rundir.write_json(out / "attention.json", summary)
    (out / "attention.md").write_text(markdown(summary))
    return summary


def markdown(summary: dict[str, Any]) -> str:
    """Provenance, the per-seed correlations and the figures of an analysis."""
    train = summary.get("training_run") or {}
    lines = [
        f"# Attention analysis (Fig. 3 top): {summary.get('model', 'sarnet')}",
        "",
        f"Command: `{summary['command']}`  ",
        f"Commit: `{summary['git_commit']}`, date {summary['date']}.  ",
        f"Trained by: `{train.get('command', 'unknown')}` at commit `{train.get('git_commit', 'unknown')}`, "
        f"{train.get('env_steps_per_seed', 'unknown')} env steps per seed (the paper: 5e6).",
        "",
        f"Agent {summary['agent']} of team `{summary['team']}`: its attention weights over one deterministic "
        "evaluation episode against its distances to the other agents (normalised per step by the largest). "
        "A negative Pearson correlation means nearer agents receive more attention.",
        "",
        "| seed | corr(attention, normalised distance) | figure | episode |",
        "|---|---|---|---|",
    ]
    for seed, rec in summary["seeds"].items():
        lines.append(
            f"| {seed} | {rec['pearson_attention_vs_distance']:+.3f} | "
            f"[png](attention_seed{seed}.png) | [gif](attention_seed{seed}.gif) |"
        )
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--run", type=Path, default=None)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--quick", action="store_true")
    known, rest = p.parse_known_args(argv)
    command = rundir.command_line("python -m experiments.attention", argv)
    if known.run is not None:
        out = known.out or RESULTS / "attention"
        out.mkdir(parents=True, exist_ok=True)
        summary = analyse(known.run, out, command=command)
        (out / "README.md").write_text(markdown(summary))
        return summary
    forwarded = rest + (["--quick"] if known.quick else []) + (["--out", str(known.out)] if known.out else [])
    run_table("attention", forwarded)
    out = known.out or (Path("runs") / "quick" / "attention" if known.quick else RESULTS / "attention")
    # a smoke run's GIFs show a few steps only: the whole episode's frames cost ~15 s per seed
    summary = analyse(
        out / "runs" / "cn6_sarnet", out, command=command, gif_steps=QUICK_GIF_STEPS if known.quick else None
    )
    # the table's README (the cell's metrics) followed by the analysis
    (out / "README.md").write_text((out / "README.md").read_text() + "\n" + markdown(summary))
    return summary


if __name__ == "__main__":
    main()
