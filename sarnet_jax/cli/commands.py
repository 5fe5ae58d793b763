"""The command line's subcommands: ``train``, ``eval``, ``render``, ``table``
and ``bench`` (``sweep`` is :mod:`sarnet_jax.sweep.cli`).
"""

from __future__ import annotations

import argparse
import importlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sarnet_jax.cli.args import BENCHES, UsageError, build_config, experiment_configs, preset_names
from sarnet_jax.validation import INT32_MAX


def print_metrics(metrics: Mapping[str, Any], title: str = "evaluation") -> None:
    """An aligned ``name  value`` listing (``_std`` entries folded in)."""
    print(f"{title}:")
    names = [k for k in sorted(metrics) if not k.endswith("_std")]
    width = max((len(k) for k in names), default=0)
    for k in names:
        v = metrics[k]
        std = metrics.get(f"{k}_std")
        if isinstance(v, Mapping):
            from sarnet_jax.seed_stats import format_ci

            print(f"  {k:<{width}}  {format_ci(v, 3)}  (mean ± 95% CI, {v['n']} seeds)")
        elif std is not None:
            print(f"  {k:<{width}}  {float(v):.4g}  (std over episodes {float(std):.4g})")
        else:
            print(f"  {k:<{width}}  {float(v):.4g}")


def evaluate_run(
    run_dir: Path,
    *,
    num_envs: int | None,
    num_rounds: int | None,
    truncate: bool,
    greedy: bool = False,
    key: int = 10_000,
) -> dict[str, Any]:
    """The protocol on ``run_dir``'s latest checkpoint; writes ``eval.json``.

    Returns ``{"per_seed": {metric: [S]}, "aggregate": {...}, "protocol": ...}``."""
    import jax
    import numpy as np

    from sarnet_jax import rundir, runs
    from sarnet_jax.evaluate import Policy, make_evaluate, protocol_env_params
    from sarnet_jax.seed_stats import aggregate_metrics

    meta, _ = rundir.read_run_dir(run_dir)  # a missing or damaged run directory: before any tracing
    _check_key(key, len(meta["seeds"]), "--key")
    loaded = runs.load(run_dir)
    protocol = loaded.algo.eval_config(loaded.config)
    changes = {k: v for k, v in (("num_envs", num_envs), ("num_rounds", num_rounds)) if v is not None}
    protocol = protocol.replace(truncate=truncate, **changes)
    policy = loaded.policy
    if greedy:
        policy = Policy(policy.models, {t: "greedy" if m == "categorical" else m for t, m in policy.modes.items()})
    env, env_params = loaded.env
    fn = make_evaluate(env, protocol_env_params(env_params), policy, protocol, seeds=len(loaded.seeds) > 1)
    metrics = jax.device_get(fn(loaded.params, runs.seed_keys([key + s for s in loaded.seeds])))
    per_seed = {k: np.atleast_1d(np.asarray(v, np.float64)).tolist() for k, v in sorted(metrics.items())}
    report = {
        "run_dir": str(run_dir),
        "checkpoint_step": loaded.step,
        "seeds": list(loaded.seeds),
        "protocol": protocol.to_dict(),
        "acting": dict(policy.modes),
        "per_seed": per_seed,
        "aggregate": aggregate_metrics(per_seed),
    }
    rundir.write_json(Path(run_dir) / "eval.json", report)
    return report


def render_run(
    run_dir: Path, out: Path | None = None, *, seed_index: int = 0, key: int = 0, fps: float = 10.0
) -> list[Path]:
    """``episode.gif`` (one recorded episode) and ``curves.png`` of ``run_dir``."""
    import jax

    from sarnet_jax import rundir, runs
    from sarnet_jax.evaluate import has_attention, record_episode
    from sarnet_jax.render import plot_curves, render_episode

    meta, _ = rundir.read_run_dir(run_dir)  # a missing or damaged run directory: before any tracing
    if not 0 <= seed_index < len(meta["seeds"]):
        raise UsageError(
            f"--seed-index must be in [0, {len(meta['seeds'])}) for the {len(meta['seeds'])} "
            f"seed(s) of {run_dir}, got {seed_index}"
        )
    gif = Path(out) if out is not None else Path(run_dir) / "episode.gif"
    if gif.is_dir():
        raise UsageError(f"--out {gif} is a directory; pass a file name such as {gif / 'episode.gif'}")
    rundir.check_run_dir_usable(gif.parent, "--out directory")
    loaded = runs.load(run_dir)
    env, env_params = loaded.env
    traj = jax.jit(lambda p, k: record_episode(env, env_params, loaded.policy, p, k))(
        loaded.seed_params(seed_index), jax.random.key(key)
    )
    teams = tuple(t for t in env.teams if has_attention(loaded.policy, t))
    gif.parent.mkdir(parents=True, exist_ok=True)
    label = f"{loaded.config.env} {'/'.join(sorted({m.name for m in loaded.policy.models.values()}))}"
    written = [render_episode(env, env_params, traj, gif, attention_teams=teams, fps=fps, title=label)]
    rows = rundir.read_metrics(run_dir)
    if rows:
        written.append(
            plot_curves(rows, loaded.algo.curve_keys(loaded.config), Path(run_dir) / "curves.png", title=label)
        )
    return written


# ------------------------------------------------------------ subcommands
def cmd_train(args: argparse.Namespace) -> int:
    if args.list_presets:
        print("\n".join(preset_names()))
        return 0
    from sarnet_jax import rundir, runs

    # everything the user gave is checked here, before anything is compiled or written
    config, name = build_config(args)
    run_dir = args.run_dir or Path("runs") / name
    if args.seed + args.seeds - 1 > INT32_MAX:
        raise UsageError(f"--seed {args.seed} with --seeds {args.seeds} runs past the largest seed {INT32_MAX}")
    seeds = tuple(range(args.seed, args.seed + args.seeds))
    rundir.check_run_dir_usable(run_dir, "--run-dir")
    done = rundir.checkpoint_steps(run_dir)
    if args.segments is not None and done and args.segments < done[-1]:
        raise UsageError(
            f"--segments {args.segments} is below the {done[-1]} segments {run_dir} already holds; "
            f"pass --segments {done[-1]} or more, or another --run-dir"
        )
    if (run_dir / "config.json").exists():
        # a longer budget for a finished run trains it on (at its own segment size)
        stored = rundir.read_config(run_dir / "config.json", type(config))
        try:
            longer = runs.continued_config(stored, config)
        except ValueError as err:
            raise UsageError(f"{run_dir} cannot be trained on to this length: {err}") from err
        if longer is not None:
            spec = runs.algo_of(config)
            print(
                f"extending {run_dir}: {spec.length_field} {getattr(stored, spec.length_field)} -> "
                f"{getattr(longer, spec.length_field)} ({spec.segment_field}={getattr(longer, spec.segment_field)})"
            )
            config = longer
    print(f"training {name} ({runs.algo_of(config).name}) in {run_dir}, seeds {list(seeds)}")
    outcome = runs.train(
        config,
        run_dir,
        seeds=seeds,
        progress=not args.no_progress,
        checkpoint_every=args.checkpoint_every,
        num_segments=args.segments,
    )
    print(f"trained {outcome.result.segments_done} segments in {outcome.wall_time:.0f} s")
    if not args.no_eval:
        report = evaluate_run(run_dir, num_envs=args.eval_envs, num_rounds=args.eval_rounds, truncate=False)
        _print_report(report)
        if name in experiment_configs().QUICKSTARTS:
            print_reference_comparison(report, name)
    if not args.no_render:
        for p in render_run(run_dir):
            print(f"wrote {p}")
    return 0


def print_reference_comparison(report: Mapping[str, Any], preset: str = "quickstart") -> None:
    """This run's numbers next to a random policy's and the committed long-run
    reference of the quickstart ``preset`` (``experiments/results/quickstart``,
    ``quickstart/td3`` for ``quickstart_td3``)."""
    import numpy as np

    try:
        from experiments.quickstart import COMPARED, PRESETS, reference_path
    except ImportError:  # pragma: no cover - only without the repository layout
        return
    path = reference_path(PRESETS[preset])
    try:
        ref = json.loads(path.read_text())
        random, reference = ref["random"]["aggregate"], ref["reference"]["aggregate"]
        ref_steps = ref["reference"]["env_steps_per_seed"]
    except (OSError, ValueError, KeyError, TypeError):
        print(f"(no committed reference at {path}; run `python -m experiments.quickstart` to make one)")
        return
    mine = {k: float(np.mean(v)) for k, v in report["per_seed"].items()}
    print(f"compared (per agent and episode; {path.parent}):")
    width = max(len(k) for k in COMPARED)
    print(f"  {'':<{width}}  {'this run':>10}  {'random':>10}  {f'reference ({ref_steps:,} steps)':>28}")
    for k in COMPARED:
        if k in mine and k in random and k in reference:
            print(f"  {k:<{width}}  {mine[k]:>10.2f}  {random[k]['mean']:>10.2f}  {reference[k]['mean']:>28.2f}")
    print("  reward = -(collisions + distance to the nearest landmark), summed over the 100-step episode;")
    print("  occupied = steps an agent sits on a landmark. Next: `sarnet-jax train --list-presets` (a Table 1 cell),")
    print("  `sarnet-jax sweep --help`, or examples/quickstart.ipynb.")


def _print_report(report: Mapping[str, Any]) -> None:
    protocol = report["protocol"]
    title = (
        f"evaluation of checkpoint {report['checkpoint_step']} ({protocol['num_rounds']} x "
        f"{protocol['num_envs']} episodes, acting {sorted(set(report['acting'].values()))})"
    )
    if len(report["seeds"]) == 1:
        print_metrics({k: v[0] for k, v in report["per_seed"].items()}, title)
    else:
        print_metrics({k: v for k, v in report["aggregate"].items() if not k.endswith("_std")}, title)
    if any(k.startswith("return/") for k in report["per_seed"]):
        print(
            "  return/<team> is the training reward summed over the team and the episode (with any shaping "
            "term); the other metrics are the paper's benchmark, per agent and episode"
        )


def _check_key(key: int, num_seeds: int, option: str) -> None:
    if not 0 <= key <= INT32_MAX - (num_seeds - 1):
        raise UsageError(
            f"{option} must be in [0, {INT32_MAX - (num_seeds - 1)}] (seed i uses {option[2:]} + i), got {key}"
        )


def cmd_eval(args: argparse.Namespace) -> int:
    report = evaluate_run(
        args.run, num_envs=args.envs, num_rounds=args.rounds, truncate=args.truncated, greedy=args.greedy, key=args.key
    )
    _print_report(report)
    print(f"wrote {Path(args.run) / 'eval.json'}")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    for p in render_run(args.run, args.out, seed_index=args.seed_index, key=args.key, fps=args.fps):
        print(f"wrote {p}")
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    configs = experiment_configs()
    if args.name not in configs.TABLES:
        raise UsageError(f"unknown table {args.name!r}; expected one of {configs.TABLES}")
    if args.name == "attention":
        from experiments import attention

        attention.main(args.rest)
    else:
        from experiments.tables import run_table

        run_table(args.name, args.rest)
    return 0


def available_benches() -> list[str]:
    root = Path(__file__).resolve().parents[2] / "experiments"
    return [b for b in BENCHES if (root / f"bench_{b}.py").exists()]


def cmd_bench(args: argparse.Namespace) -> int:
    found = available_benches()
    if args.name not in found:
        raise UsageError(f"no benchmark {args.name!r}; available: {found or 'none'} (experiments/bench_<name>.py)")
    module = importlib.import_module(f"experiments.bench_{args.name}")
    if not hasattr(module, "main"):
        raise UsageError(f"experiments/bench_{args.name}.py has no main(argv)")
    module.main(list(args.rest))
    return 0
