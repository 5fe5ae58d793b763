"""SARNet-PPO (or SARNet-TD3) against JaxMARL's MAPPO on ``MPE_simple_spread_v3``, at equal CPU time.

Trains :func:`experiments.configs.spread_v3_ppo_config` (our PPO with SARNet,
through the JaxMARL adapter, on JaxMARL's own environment) or, with
``--algo td3``, :func:`experiments.configs.spread_v3_td3_config` (the fast TD3
preset) one seed at a time, as a user runs it, and puts its training return
next to the MAPPO curves that
:mod:`experiments.jaxmarl_mappo` recorded on the same machine (JaxMARL's own
``baselines/MAPPO/mappo_rnn_mpe.py``), against environment steps and against
wall-clock seconds since each run started (compilation included for both).

The compared quantity is each side's training-time (sampling policy) return in
JaxMARL's logging convention: MAPPO logs ``MPELogWrapper``'s per-agent episode
return times the number of agents, averaged over agents, which is the episode
reward summed over the agents; ours logs that sum as ``train/reward`` (PPO) or
``return/agents`` (TD3, its Gumbel-exploring acting policy). Writes
``experiments/results/jaxmarl_spread/`` (``td3/`` under it for TD3):
``results.json`` (both curves, configs, commits, command, wall times),
``README.md`` (returns at equal wall clock), ``curves.png``; ``runs/`` keeps
our runs' logs and configs. ``--mappo-from`` reuses the MAPPO records of an
earlier ``results.json`` instead of records of :mod:`experiments.jaxmarl_mappo`.

    python -m experiments.jaxmarl_mappo --jaxmarl-repo /tmp/JaxMARL --out /tmp/mappo_0.json --seed 0
    python -m experiments.jaxmarl_spread --budget 3000000 --seeds 2 --mappo /tmp/mappo_0.json
    python -m experiments.jaxmarl_spread --algo td3 --budget 600000 --seeds 2 \
        --mappo-from experiments/results/jaxmarl_spread/results.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import envs
from experiments import configs
from experiments.tables import RESULTS, RUN_FILES, evaluate_seeds
from sarnet_jax import rundir, runs
from sarnet_jax.evaluate import EvalConfig, reinforce_policy, td3_policy

OUT = RESULTS / "jaxmarl_spread"
#: our side's presets by ``--algo``
PRESETS = {"ppo": configs.spread_v3_ppo_config, "td3": configs.spread_v3_td3_config}
#: the compared training return of our runs per ``--algo`` (see the module docstring)
OUR_KEYS = {"ppo": "train/reward", "td3": "return/agents"}
OUR_KEY = OUR_KEYS["ppo"]


def algo_tag(config: Any) -> str:
    """``"td3"`` or ``"ppo"``: which of :data:`PRESETS` ``config`` is."""
    return "td3" if runs.algo_of(config).name == "td3" else "ppo"


def our_label(config: Any) -> str:
    """``"SARNet-PPO"``, ``"SARNet-TD3"``, ...: the model and the algorithm of ``config``."""
    return f"{configs.MODELS.get(config.model.name, config.model.name)}-{algo_tag(config).upper()}"


def our_curve(rows: Sequence[dict[str, float]], key: str = OUR_KEY) -> list[dict[str, float]]:
    """``[{env_steps, wall_s, returns}]`` of one of our runs' metric rows
    (``returns``: the column ``key``, :data:`OUR_KEYS`)."""
    return [{"env_steps": r["env_steps"], "wall_s": r["wall_s"], "returns": r[key]} for r in rows]


def mappo_curve(record: dict[str, Any]) -> list[dict[str, float]]:
    """``[{env_steps, wall_s, returns}]`` of an :mod:`experiments.jaxmarl_mappo`
    record. Its ``env_step`` is logged before the update counter moves on, so
    the steps done after an update are ``env_step + NUM_ENVS · NUM_STEPS``."""
    per_update = int(record["config"]["NUM_ENVS"]) * int(record["config"]["NUM_STEPS"])
    return [
        {"env_steps": r["env_step"] + per_update, "wall_s": r["wall_s"], "returns": r["returns"]}
        for r in record["curve"]
    ]


def at_time(curve: Sequence[dict[str, float]], seconds: float, window: int = 3) -> float:
    """The mean return of the ``window`` logged points up to ``seconds`` of
    wall clock (NaN when the run had logged nothing by then)."""
    ys = [p["returns"] for p in curve if p["wall_s"] <= seconds]
    return float(np.mean(ys[-window:])) if ys else float("nan")


def evaluate_ours(config: Any, runner_state: Any, seed: int, episodes: int) -> dict[str, float]:
    """Per-agent episode return (``return/agents`` / N) of a trained run over
    ``episodes`` episodes: PPO's actions sampled from the policy and greedy;
    TD3's deterministic policy (the softmax without Gumbel noise, the paper's
    evaluation) as ``deterministic``."""
    algo = runs.algo_of(config)
    params = algo.actor_params(config, runner_state)
    env, _ = envs.make(config.env, **dict(config.env_kwargs))
    protocol = EvalConfig(num_envs=episodes, num_rounds=1)
    out = {"episodes": episodes}
    if algo_tag(config) == "td3":
        policies = {"deterministic": td3_policy(config)}
    else:
        policies = {mode: reinforce_policy(config, sample=s) for mode, s in (("sampled", True), ("greedy", False))}
    for mode, policy in policies.items():
        metrics = evaluate_seeds(config, policy, params, [seed], protocol)
        out[mode] = metrics["return/agents"][0] / env.total_agents
    return out


def train_ours(config: Any, seed: int, out: Path, eval_episodes: int = 1000) -> dict[str, Any]:
    """One seed of ``config`` in ``out/runs/<model>_<algo>_seed<seed>``; its curve,
    wall time (the run's training wall clock, compilation included, summed
    over resumes) and final evaluation. A run directory holding this config
    and seed resumes (a finished run trains nothing more), so a failed
    evaluation does not cost the training; any other is replaced."""
    run_dir = out / "runs" / f"{config.model.name}_{algo_tag(config)}_seed{seed}"
    if run_dir.exists() and not _same_run(run_dir, config, seed):
        shutil.rmtree(run_dir)
    outcome = runs.train(config, run_dir, seeds=(seed,), progress=False, checkpoint_every=config.num_segments)
    evaluation = evaluate_ours(config, outcome.runner_state, seed, eval_episodes) if eval_episodes else None
    rows = rundir.read_metrics(run_dir)
    wall = json.loads((run_dir / "run.json").read_text())["wall_time_s"]
    for f in run_dir.iterdir():  # keep logs and configs, not checkpoints
        if f.is_dir():
            shutil.rmtree(f)
        elif f.name not in RUN_FILES:
            f.unlink()
    curve = our_curve(rows, OUR_KEYS[algo_tag(config)])
    return {"seed": seed, "wall_time_s": wall, "evaluation_per_agent_return": evaluation, "curve": curve}


def _same_run(run_dir: Path, config: Any, seed: int) -> bool:
    """Whether ``run_dir`` holds a resumable run of ``config`` and ``seed``
    (its config, its seeds and a checkpoint)."""
    try:
        meta, stored = rundir.read_run_dir(run_dir)
    except rundir.RunDirError:  # missing or damaged: not resumable
        return False
    return stored == config and meta["seeds"] == [seed] and (run_dir / "checkpoints").is_dir()


def plot(results: dict[str, Any], path: Path) -> None:
    from sarnet_jax.render import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.6), dpi=100)
    for name, colour, entries in (
        (f"{_label(results)} (sarnet-jax)", "tab:blue", results["ours"]),
        ("MAPPO (JaxMARL)", "tab:orange", results["mappo"]),
    ):
        for i, run in enumerate(entries):
            c = run["curve"]
            for ax, x in zip(axes, ("env_steps", "wall_s", "wall_s")):
                ax.plot(
                    [p[x] for p in c],
                    [p["returns"] for p in c],
                    color=colour,
                    lw=1.0,
                    alpha=0.8,
                    label=name if i == 0 else None,
                )
    axes[0].set_xlabel("environment steps")
    axes[1].set_xlabel("wall-clock seconds (compilation included)")
    # the third panel: the first minutes, where both sides ran (MAPPO's run is ~10x longer)
    ours_end = max(r["wall_time_s"] for r in results["ours"])
    axes[2].set_xlim(0, 2 * ours_end)
    axes[2].set_xlabel(f"wall-clock seconds, first {2 * ours_end:.0f} s")
    for ax in axes:
        ax.set_ylabel("training return (summed over agents)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"MPE_simple_spread_v3 on {results['machine']}, one seed per line", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _label(results: dict[str, Any]) -> str:
    """Our side's name in a results record (records before ``--algo`` were SARNet-PPO)."""
    return results.get("label", "SARNet-PPO")


def markdown(results: dict[str, Any]) -> str:
    ours, mappo = results["ours"], results["mappo"]
    label = _label(results)
    horizon = min(r["wall_time_s"] for r in ours + mappo)
    checkpoints = [t for t in (60, 120, 180, 300, 420, 540) if t < horizon] + [horizon]
    lines = [
        f"# {label} against JaxMARL's MAPPO on `MPE_simple_spread_v3` (equal CPU time)",
        "",
        f"Command: `{results['command']}`  ",
        f"Commit: `{results['git_commit']}`, date {results['date']}, machine: {results['machine']}; "
        f"MAPPO: JaxMARL `{mappo[0].get('jaxmarl_commit')}` `baselines/MAPPO/mappo_rnn_mpe.py` with its YAML "
        f"config, run by `experiments/jaxmarl_mappo.py` ({mappo[0].get('date')}). One seed per run.",
        "",
        "Training return (sampling policy) summed over the agents: MAPPO's logged `returns` "
        "(`MPELogWrapper`: reward × number of agents, averaged over agents), "
        f"ours `{results.get('our_key', OUR_KEY)}`. "
        "Each entry: the mean of a run's last 3 logged points up to that wall-clock time.",
        "",
        "| wall clock (s) | "
        + " | ".join(f"{label} seed {r['seed']}" for r in ours)
        + " | "
        + " | ".join(f"MAPPO seed {r['config']['SEED']}" for r in mappo)
        + " |",
        "|---" * (1 + len(ours) + len(mappo)) + "|",
    ]
    for t in checkpoints:
        cells = [f"{at_time(r['curve'], t):.2f}" for r in ours + mappo]
        lines.append(f"| {t:.0f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Final policies: per-agent episode return (no ×N) over {_episodes(ours + mappo)} evaluation episodes "
        "per run, actions sampled as in training and greedy (TD3: its deterministic policy, the softmax "
        "without Gumbel noise); the wall clock is the whole training run's.",
        "",
        "| run | wall clock (s) | env steps | sampled | greedy (deterministic) |",
        "|---|---|---|---|---|",
        *[
            f"| {name} | {r['wall_time_s']:.0f} | {r['curve'][-1]['env_steps']:,.0f} | "
            f"{_ev(r, 'sampled')} | {_ev(r, 'greedy')} |"
            for name, r in [(f"{label} seed {r['seed']}", r) for r in ours]
            + [(f"MAPPO seed {r['config']['SEED']}", r) for r in mappo]
        ],
        "",
        "Curves: `curves.png` (against environment steps and against wall clock). Our run logs: `runs/`.",
        "",
    ]
    return "\n".join(lines)


def _episodes(entries: Sequence[dict[str, Any]]) -> str:
    counts = {r["evaluation_per_agent_return"]["episodes"] for r in entries if r.get("evaluation_per_agent_return")}
    return ", ".join(f"{c:,}" for c in sorted(counts)) or "no"


def _ev(run: dict[str, Any], mode: str) -> str:
    ev = run.get("evaluation_per_agent_return") or {}
    value = ev.get(mode, ev.get("deterministic") if mode == "greedy" else None)
    return "n/a" if value is None else f"{value:.2f}"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m experiments.jaxmarl_spread", description=__doc__.split("\n\n")[0])
    p.add_argument("--budget", type=int, default=3_000_000, help="env steps per seed of our runs")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--model", default="sarnet")
    p.add_argument("--algo", choices=sorted(PRESETS), default="ppo", help="our side's trainer (its fast preset)")
    mappo_source = p.add_mutually_exclusive_group(required=True)
    mappo_source.add_argument(
        "--mappo",
        type=Path,
        nargs="+",
        help="records written by experiments.jaxmarl_mappo on this machine",
    )
    mappo_source.add_argument(
        "--mappo-from",
        type=Path,
        help="an earlier results.json of this script: its MAPPO records (curves, configs, evaluations)",
    )
    p.add_argument("--out", type=Path, default=None, help=f"output directory (default {OUT}, TD3 under td3/)")
    p.add_argument("--eval-episodes", type=int, default=1000, help="final evaluation episodes per run (0: none)")
    p.add_argument("--machine", default="2-core development CPU")
    args = p.parse_args(argv)
    out = args.out or (OUT if args.algo == "ppo" else OUT / args.algo)
    config = PRESETS[args.algo](args.model, budget=args.budget)
    mappo = load_mappo(args.mappo, args.mappo_from)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {
        "command": rundir.command_line("python -m experiments.jaxmarl_spread", argv),
        "git_commit": rundir.git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": args.machine,
        "label": our_label(config),
        "our_key": OUR_KEYS[args.algo],
        "config": config.to_dict(),
        "env_steps_per_seed": configs.env_steps_of(config),
        "mappo": mappo,
        "ours": [],
    }
    for seed in range(args.seeds):
        print(f"[jaxmarl_spread] {results['label']} seed {seed}: {results['env_steps_per_seed']:,} env steps")
        results["ours"].append(train_ours(config, seed, out, args.eval_episodes))
        rundir.write_json(out / "results.json", results)
    plot(results, out / "curves.png")
    (out / "README.md").write_text(markdown(results))
    print(f"wrote {out / 'results.json'}, README.md and curves.png")
    return results


def load_mappo(records: Sequence[Path] | None, earlier: Path | None) -> list[dict[str, Any]]:
    """The MAPPO side: :mod:`experiments.jaxmarl_mappo` records (their curves
    through :func:`mappo_curve`), or the ``mappo`` entries of an earlier
    ``results.json`` of this script, as they are. A file that is not one is
    refused with its name."""
    if earlier is not None:
        try:
            entries = json.loads(Path(earlier).read_text())["mappo"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise SystemExit(f"--mappo-from {earlier}: not a results.json of experiments.jaxmarl_spread ({e!r})")
        if not entries or not all(isinstance(m, dict) and m.get("curve") for m in entries):
            raise SystemExit(f"--mappo-from {earlier}: its 'mappo' entries hold no curve")
        return entries
    keys = ("config", "jaxmarl_commit", "wall_time_s", "command", "date", "evaluation_per_agent_return")
    mappo = []
    for path in records or ():
        record = json.loads(Path(path).read_text())
        mappo.append({k: record.get(k) for k in keys} | {"curve": mappo_curve(record)})
    return mappo


if __name__ == "__main__":  # pragma: no cover
    main()
