"""The evidence behind ``sarnet-jax train`` (the quickstart preset).

Trains the quickstart preset (:func:`experiments.configs.quickstart_config`,
PPO; with ``--algo td3`` the TD3 quickstart,
:func:`experiments.configs.quickstart_td3_config`) at its own budget and at a
long reference budget, ``--seeds`` seeds vmapped in one run each, evaluates
both with the paper's protocol (800 episodes per seed, int-truncated sums too)
next to a uniformly random policy, and writes ``experiments/results/quickstart/``
(``quickstart/td3/`` with ``--algo td3``):

- ``results.json``: per-seed and aggregate metrics of ``quickstart``,
  ``reference`` and ``random``, budgets, wall times, command, commit, date;
- ``README.md``: the table; ``curves/*.png``: learning curves of both runs
  (against environment steps); ``runs/*/``: their logs and configs.

``sarnet-jax train`` prints its own evaluation next to the ``random`` and
``reference`` entries of this file (``--preset quickstart_td3``: of the TD3 one).

    python -m experiments.quickstart --seeds 3                 # reference: twice the preset's budget
    python -m experiments.quickstart --algo td3 --seeds 3 --reference-budget 320000
"""

from __future__ import annotations

import argparse
import datetime
import json
import shutil
import time
from pathlib import Path
from typing import Any, Sequence

import jax

from experiments import configs
from experiments.tables import RESULTS, RUN_FILES, evaluate_seeds
from sarnet_jax import rundir, runs
from sarnet_jax.evaluate import EvalConfig, Policy
from sarnet_jax.seed_stats import aggregate_metrics, format_ci

OUT = RESULTS / "quickstart"
#: where each algorithm's quickstart evidence lives
OUTS = {"ppo": OUT, "td3": OUT / "td3"}
#: the quickstart preset name (``configs.QUICKSTARTS``) of each algorithm
PRESET_OF = {"ppo": "quickstart", "td3": "quickstart_td3"}
#: the algorithm of each quickstart preset name
PRESETS = {name: algo for algo, name in PRESET_OF.items()}
#: the metrics the CLI and the README compare (per agent, per episode)
COMPARED = ("agents/reward", "agents/collisions", "agents/min_dist", "agents/occupied")
PROTOCOL = EvalConfig(truncate=True)


def reference_path(algo: str = "ppo") -> Path:
    """The committed evidence of the ``algo`` quickstart (``"ppo"`` or ``"td3"``)."""
    return OUTS[algo] / "results.json"


def preset_config(algo: str, budget: int | None = None) -> Any:
    """The quickstart config of ``algo`` at its own budget or ``budget``."""
    make = configs.QUICKSTARTS[PRESET_OF[algo]]
    return make() if budget is None else make(budget)


def _evaluate(config: Any, policy: Policy, params: Any, seeds: Sequence[int], protocol: EvalConfig) -> dict[str, Any]:
    per_seed = evaluate_seeds(config, policy, params, seeds, protocol)
    return {"per_seed": per_seed, "aggregate": aggregate_metrics(per_seed)}


def train_and_evaluate(
    name: str, config: Any, seeds: Sequence[int], out: Path, protocol: EvalConfig = PROTOCOL
) -> dict[str, Any]:
    """Train ``config`` for ``seeds`` (vmapped) in ``out/runs/<name>`` and evaluate it."""
    run_dir = out / "runs" / name
    if run_dir.exists():
        shutil.rmtree(run_dir)
    print(f"[quickstart] {name}: {configs.env_steps_of(config)} env steps x {len(seeds)} seeds")
    t0 = time.time()
    outcome = runs.train(
        config, run_dir, seeds=tuple(seeds), progress=False, checkpoint_every=max(1, config.num_segments)
    )
    wall = time.time() - t0
    algo = runs.algo_of(config)
    params = algo.actor_params(config, outcome.runner_state)
    result = _evaluate(config, algo.policy(config), params, seeds, protocol)
    from sarnet_jax.render import plot_curves

    plot_curves(
        rundir.read_metrics(run_dir),
        algo.curve_keys(config),
        out / "curves" / f"{name}.png",
        title=f"quickstart preset, {configs.env_steps_of(config)} env steps",
    )
    for f in run_dir.iterdir():  # keep logs and configs, not checkpoints
        if f.is_dir():
            shutil.rmtree(f)
        elif f.name not in RUN_FILES:
            f.unlink()
    return result | {
        "config": config.to_dict(),
        "env_steps_per_seed": configs.env_steps_of(config),
        "train_wall_time_s_incl_compile": wall,
    }


def random_baseline(config: Any, seeds: Sequence[int], protocol: EvalConfig = PROTOCOL) -> dict[str, Any]:
    """A uniformly random one-hot action each step (the network is ignored).
    ``config`` must have the particle environments' Box actions (a TD3
    config); a uniformly random one of the five discrete actions moves the
    agents with the same forces."""
    algo = runs.algo_of(config)
    trained_policy = algo.policy(config)
    policy = Policy(trained_policy.models, {t: "uniform" for t in trained_policy.teams})
    trainer = algo.make_trainer(config)
    runner = jax.jit(trainer.init)(jax.random.key(0))
    params = algo.actor_params(config, runner)
    return _evaluate(config, policy, params, [seeds[0]], protocol)


def reused_reference(path: Path, config: Any, seeds: Sequence[int], protocol: EvalConfig) -> dict[str, Any]:
    """The ``reference`` entry of an earlier ``results.json`` at ``path``, for
    a rerun whose reference run would be the same: its config, seeds and
    protocol must equal ``config``'s, ``seeds`` and ``protocol`` exactly
    (else ``ValueError`` naming the difference). The entry keeps where it
    came from (``reused_from``: path, commit, date, command)."""
    earlier = json.loads(Path(path).read_text())
    entry = earlier.get("reference")
    if not entry:
        raise ValueError(f"{path} holds no reference entry")
    want = json.loads(json.dumps(config.to_dict()))
    for name, have, need in (
        ("config", entry.get("config"), want),
        ("seeds", earlier.get("seeds"), list(seeds)),
        ("protocol", earlier.get("protocol"), protocol.to_dict()),
    ):
        if have != need:
            diff = (
                sorted(k for k in set(have or {}) | set(need) if (have or {}).get(k) != need.get(k))
                if isinstance(need, dict)
                else [name]
            )
            raise ValueError(
                f"{path}: the earlier reference differs from this run's in its {name} "
                f"({', '.join(map(str, diff))}); "
                "train the reference again (drop --reference-from)"
            )
    origin = {k: earlier.get(k) for k in ("command", "git_commit", "date")}
    return entry | {"reused_from": {"path": str(path), **origin}}


#: how each quickstart is named and acts in its README
DESCRIPTION = {
    "ppo": ("`sarnet-jax train`", "PPO (`fast_ppo_config`), discrete actions", "greedy (argmax) actions"),
    "td3": (
        "`sarnet-jax train --preset quickstart_td3`",
        "TD3 (`fast_td3_config`)",
        "softmax actions without Gumbel noise",
    ),
}


def markdown(results: dict[str, Any]) -> str:
    q, r, rnd = results["quickstart"], results["reference"], results["random"]
    command, trainer, acting = DESCRIPTION[results.get("algo", "td3")]
    lines = [
        f"# The quickstart preset ({command})",
        "",
        f"Command: `{results['command']}`  ",
        f"Commit: `{results['git_commit']}`, date {results['date']}, seeds {results['seeds']}, "
        f"machine: {results['machine']}.",
        "",
        f"Cooperative navigation N = 3 (100-step episodes), SARNet, {trainer}; the paper's evaluation protocol "
        f"(800 episodes per seed, {acting}, per agent and episode sums). Entries: mean ± 95 % CI over "
        "seeds (Student t); the random policy is one evaluation of uniformly random one-hot actions.",
        "",
        "| metric | random policy | quickstart "
        f"({q['env_steps_per_seed']:,} env steps) | reference ({r['env_steps_per_seed']:,} env steps) |",
        "|---|---|---|---|",
    ]
    for key in COMPARED + tuple(f"{k}@int" for k in COMPARED):
        row = [key]
        for res in (rnd, q, r):
            stats = res["aggregate"].get(key)
            row.append("n/a" if stats is None else format_ci(stats, 2))
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        f"Training wall time including compilation, {len(results['seeds'])} seeds vmapped in one run: "
        f"quickstart {q['train_wall_time_s_incl_compile']:.0f} s, reference "
        f"{r['train_wall_time_s_incl_compile']:.0f} s (a single seed, as `sarnet-jax train` runs it, is faster).",
        "",
        "Learning curves: `curves/quickstart.png`, `curves/reference.png` (training metrics per segment, "
        "exploring policy). Run logs and configs: `runs/`.",
        "",
    ]
    if r.get("reused_from"):
        src = r["reused_from"]
        lines += [
            f"The reference entry was trained earlier, with the same config, seeds and protocol: "
            f"`{src['command']}` at commit `{src['git_commit']}`, {src['date']}.",
            "",
        ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m experiments.quickstart", description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", choices=sorted(OUTS), default="ppo", help="which quickstart (default: ppo, the CLI's)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument(
        "--reference-budget",
        type=int,
        default=None,
        help="env steps of the long reference run (default: twice the preset's)",
    )
    p.add_argument(
        "--reference-from",
        type=Path,
        default=None,
        help="take the reference entry from this results.json instead of training it again; "
        "its config must equal the reference config exactly",
    )
    p.add_argument("--out", type=Path, default=None, help="output directory (default: the algorithm's)")
    p.add_argument("--machine", default="2-core development CPU")
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny sizes and budgets, numbers meaningless")
    args = p.parse_args(argv)
    seeds = list(range(args.seeds))
    out = OUTS[args.algo] if args.out is None else args.out
    out.mkdir(parents=True, exist_ok=True)
    protocol = PROTOCOL
    if args.quick:
        tiny = configs.td3_config("cooperative_navigation", {"num_agents": 3}, "sarnet", budget=1, quick=True)
        quick, reference, box = tiny, tiny, tiny
        protocol = PROTOCOL.replace(num_envs=4, num_rounds=1)
    else:
        quick = preset_config(args.algo)
        budget = 2 * configs.env_steps_of(quick) if args.reference_budget is None else args.reference_budget
        reference = preset_config(args.algo, budget)
        box = configs.quickstart_td3_config()
    results: dict[str, Any] = {
        "command": rundir.command_line("python -m experiments.quickstart", argv),
        "git_commit": rundir.git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seeds": seeds,
        "machine": args.machine,
        "protocol": protocol.to_dict(),
        "quick": bool(args.quick),
        "algo": args.algo,
        "devices": jax.device_count(),
    }
    earlier = None if args.reference_from is None else reused_reference(args.reference_from, reference, seeds, protocol)
    results["random"] = random_baseline(box, seeds, protocol)
    results["quickstart"] = train_and_evaluate("quickstart", quick, seeds, out, protocol)
    rundir.write_json(out / "results.json", results | {"reference": None})
    if earlier is None:
        results["reference"] = train_and_evaluate("reference", reference, seeds, out, protocol)
    else:
        results["reference"] = earlier
    rundir.write_json(out / "results.json", results)
    (out / "README.md").write_text(markdown(results))
    print(f"wrote {out / 'results.json'} and {out / 'README.md'}")
    return results


if __name__ == "__main__":  # pragma: no cover
    from sarnet_jax.sharding import use_cpu_cores

    use_cpu_cores()  # as the `sarnet-jax` command: one device per core (the quickstart's environment shards)
    main()
