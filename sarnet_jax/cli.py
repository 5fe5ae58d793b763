"""``sarnet-jax`` / ``python -m sarnet_jax``: train, evaluate, render, tables, benchmarks.

Subcommands (``sarnet-jax <command> --help`` for the options of each):

- ``train``: train a preset (default ``quickstart``: SARNet on cooperative
  navigation N = 3 with PPO, under five minutes on a CPU; ``quickstart_td3``:
  the same with the paper's TD3) or any environment × model, with a
  progress bar of live metrics, ``metrics.csv``, checkpoints (a killed run
  resumes from its run directory), then evaluate with the paper's protocol and
  write ``eval.json``, ``curves.png`` and ``episode.gif``. Any trainer config
  field can be set with ``--set FIELD=VALUE`` (parsed by the field's type).
- ``eval``: the paper's protocol on a run directory's latest checkpoint
  (per seed, plus mean / std / 95 % CI over seeds).
- ``render``: a GIF of one episode (attention edges for SARNet / TarMAC) and
  the learning curves of a run directory.
- ``table``: one of the paper's tables (``experiments/<table>.py``).
- ``sweep``: hyperparameter points × seeds in one jit (:mod:`sarnet_jax.sweep`).
- ``bench``: one of ``experiments/bench_*.py``; ``bench suite`` runs them all
  side by side and writes ``experiments/results/bench.md``.

Errors. A mistake in the input (an option, a config field, a run directory)
is one line ``sarnet-jax <command>: error: <what is wrong and what to do>`` on
stderr and exit status 2, reported before anything is compiled or written; a
run that fails (the NaN guard stopped training, no checkpoint is readable, an
I/O error) is one such line and exit status 1. ``SARNET_JAX_TRACEBACK=1``
shows the Python traceback instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import sys
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Callable, Sequence

BENCHES = ("suite", "envs", "tj", "train", "reinforce", "models")
TJ_ENVS = ("tj6", "tj10", "tj20", "traffic_junction")
#: sizes, budgets and seeds are int32 inside the compiled programs
INT32_MAX = 2**31 - 1
#: set to show the Python traceback of an error instead of its one-line message
TRACEBACK_ENV = "SARNET_JAX_TRACEBACK"


# ------------------------------------------------------------------ errors
class UsageError(Exception):
    """A mistake in the command line or in the files it names: one line, exit 2."""


class CLIExit(SystemExit):
    """How :func:`main` exits after printing an error's one-line message:
    ``code`` is the exit status and ``str()`` the message."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _one_line(err: BaseException) -> str:
    text = str(err).strip()
    return " ".join(text.splitlines()[0].split()).rstrip(":") if text else type(err).__name__


def classify_error(err: BaseException) -> tuple[int, str] | None:
    """``(exit status, one-line message)`` of a user-facing error, or None for
    a bug (which keeps its traceback): 2 for usage errors (options, configs,
    run directories), 1 for run failures (NaN guard, unreadable checkpoints,
    I/O errors)."""
    from sarnet_jax.runs import RunDirError
    from sarnet_jax.training.checkpoint import CheckpointError
    from sarnet_jax.training.config import ConfigError
    from sarnet_jax.training.loop import NonFiniteMetricError

    if isinstance(err, (UsageError, RunDirError, ConfigError)):
        return 2, _one_line(err)
    if isinstance(err, NonFiniteMetricError):
        return 1, (
            f"{_one_line(err)} Train with a changed config (e.g. lower learning rates with --set) in a new --run-dir"
        )
    if isinstance(err, CheckpointError):
        return 1, (
            f"{_one_line(err)}; move the damaged checkpoints/<step> directories aside to start "
            "over, or use a new --run-dir"
        )
    if isinstance(err, OSError):
        return 1, f"{_one_line(err)} (set {TRACEBACK_ENV}=1 for the traceback)"
    return None


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (and exit status 2)."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def int_arg(minimum: int = 1, maximum: int = INT32_MAX) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[minimum, maximum]``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"must be an integer in [{minimum}, {maximum}], got {value}")
        return value

    parse.__name__ = "int"
    return parse


def positive_float_arg(text: str) -> float:
    """An argparse ``type``: a finite number > 0."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def json_object_arg(text: str) -> dict[str, Any]:
    """An argparse ``type``: a JSON object (``--env-kwargs``)."""
    example = """ such as '{"num_agents": 6}'"""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not valid JSON ({err}); expected an object{example}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object{example}, got a {type(value).__name__}: {text}")
    return value


# ----------------------------------------------------------------- helpers
def _configs():
    try:
        from experiments import configs
    except ImportError as err:  # pragma: no cover - only without the repository layout
        raise UsageError(f"the experiment presets are not importable ({err}); run from the repository") from err
    return configs


def preset_names() -> list[str]:
    """The quickstarts plus ``<table>/<cell>`` for every cell of every table."""
    configs = _configs()
    names = list(configs.QUICKSTARTS)
    for table in configs.TABLES:
        names += [f"{table}/{c.name}" for c in configs.cells(table, quick=True)]
    return names


def parse_field_value(config_cls: type, assignment: str) -> tuple[str, Any]:
    """``"FIELD=VALUE"`` → ``(field, value)`` converted by the field's annotation.

    ints, floats, bools (``true``/``false``/``1``/``0``), strings; mappings and
    nested configs as JSON. Unknown fields and unparsable values raise
    ``ValueError`` naming the field and the expected type."""
    if "=" not in assignment:
        raise ValueError(f"--set expects FIELD=VALUE, got {assignment!r}")
    name, raw = assignment.split("=", 1)
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    if name not in fields:
        raise ValueError(f"--set: {config_cls.__name__} has no field {name!r}; fields: {sorted(fields)}")
    hint = typing.get_type_hints(config_cls)[name]
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if raw.lower() in ("none", "null"):
            return name, None
        hint = next(a for a in args if a is not type(None))
        origin = typing.get_origin(hint)
    try:
        if hint is bool:
            if raw.lower() not in ("true", "false", "1", "0"):
                raise ValueError("expected true/false")
            return name, raw.lower() in ("true", "1")
        if hint is int:
            return name, int(raw)
        if hint is float:
            return name, float(raw)
        if hint is str:
            return name, raw
        value = json.loads(raw)
        if dataclasses.is_dataclass(hint):
            return name, hint.from_dict(value) if hasattr(hint, "from_dict") else hint(**value)
        if origin in (dict, Mapping, typing.Mapping) or hint in (dict, Mapping):
            if not isinstance(value, dict):
                raise ValueError("expected a JSON object")
            return name, value
        return name, value
    except (ValueError, TypeError, json.JSONDecodeError) as err:
        raise ValueError(f"--set {name}: cannot parse {raw!r} as {getattr(hint, '__name__', hint)}: {err}") from err


def build_config(args: argparse.Namespace) -> tuple[Any, str]:
    """The trainer config of ``train``'s options and a short name for it.

    The preset (or ``--env``/``--model``), then ``--env-kwargs`` (merged into
    the preset's environment arguments), then every ``--set`` are applied, and
    the result is validated once; when no ``--set chunk_len`` is given, a TD3
    ``chunk_len`` that does not divide the environment's episode length is
    replaced by one that does (:func:`fit_chunk_len`). An invalid combination
    is a :class:`UsageError` with the config's message (naming the field)."""
    from sarnet_jax.training.config import ConfigError, validate_all

    try:
        config, name = _build_config(args)
        return validate_all(config), name
    except ConfigError as err:
        raise UsageError(f"invalid configuration: {err}") from err


def _build_config(args: argparse.Namespace) -> tuple[Any, str]:
    configs = _configs()
    from sarnet_jax import runs
    from sarnet_jax.training.config import deferred_validation

    env_kwargs = dict(args.env_kwargs or {})
    if args.preset is not None and (args.env is not None or args.model is not None):
        raise UsageError(f"--preset {args.preset} and --env/--model are alternatives; give one of them")
    preset = args.preset or "quickstart"
    with deferred_validation():  # overrides first, one validation at the end
        if args.env is not None or args.model is not None:
            env = args.env or "cooperative_navigation"
            model = args.model or "sarnet"
            budget = 50_000 if args.budget is None else args.budget
            if env in TJ_ENVS:
                config = configs.reinforce_config(env, model, budget=budget)
            else:
                config = configs.td3_config(env, env_kwargs, model, budget=budget)
                env_kwargs = {}
            name = f"{env}_{model}"
        elif preset in configs.QUICKSTARTS:  # each with its own default budget
            make = configs.QUICKSTARTS[preset]
            config = make() if args.budget is None else make(args.budget)
            name = preset
        else:
            table, _, cell_name = preset.partition("/")
            matches = (
                [c for c in configs.cells(table, budget=args.budget) if c.name == cell_name]
                if table in configs.TABLES and cell_name
                else []
            )
            if not matches:
                raise UsageError(f"unknown preset {preset!r}; see `sarnet-jax train --list-presets`")
            config = matches[0].config
            name = preset.replace("/", "_")
        if env_kwargs:
            config = config.replace(env_kwargs={**dict(config.env_kwargs), **env_kwargs})
        cls = runs.algo_of(config).config_cls
        try:
            changes = dict(parse_field_value(cls, s) for s in args.set)
        except ValueError as err:
            raise UsageError(str(err)) from err
        config = config.replace(**changes)
        if "chunk_len" not in changes:
            config = fit_chunk_len(config, keep_update_every="update_every" in changes)
    return config, name


def fit_chunk_len(config: Any, *, keep_update_every: bool = False) -> Any:
    """``config`` with a ``chunk_len`` that divides its environment's episode
    length (TD3 chunks align with episodes), and an ``update_every`` that
    divides that ``chunk_len``.

    Unchanged when the chunk length already divides it, when ``config`` has
    no ``chunk_len`` or when the environment cannot be built (validation then
    names the problem). Otherwise the largest divisor of the episode length
    not above the current ``chunk_len`` that ``update_every`` divides is
    chosen; failing that (and unless ``keep_update_every``) the largest such
    divisor, with ``update_every`` lowered to its largest divisor not above
    the current value. A note on stdout says what changed."""
    import envs

    chunk, every = getattr(config, "chunk_len", None), getattr(config, "update_every", None)
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (chunk, every)):
        return config
    try:
        _, params = envs.make(config.env, **dict(config.env_kwargs))
        episode = int(params.max_steps)
    except Exception:  # noqa: BLE001 - the config's validation reports it
        return config
    if episode < 1 or episode % chunk == 0:
        return config
    divisors = [d for d in range(min(chunk, episode), 0, -1) if episode % d == 0]
    fitting = [d for d in divisors if d % every == 0]
    if fitting:
        new_chunk, new_every = fitting[0], every
    elif keep_update_every:
        return config
    else:
        new_chunk = divisors[0]
        new_every = next(d for d in range(min(every, new_chunk), 0, -1) if new_chunk % d == 0)
    also = f" and update_every={new_every} (was {every})" if new_every != every else ""
    print(
        f"note: chunk_len={new_chunk}{also}: the preset's chunk_len={chunk} does not divide the episode "
        f"length max_steps={episode} of {config.env!r} (--set chunk_len=N chooses another)"
    )
    return config.replace(chunk_len=new_chunk, update_every=new_every)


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

    from sarnet_jax import runs
    from sarnet_jax.evaluate import Policy, make_evaluate, protocol_env_params
    from sarnet_jax.seed_stats import aggregate_metrics

    meta, _ = runs.read_run_dir(run_dir)  # a missing or damaged run directory: before any tracing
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
    runs.write_json(Path(run_dir) / "eval.json", report)
    return report


def render_run(
    run_dir: Path, out: Path | None = None, *, seed_index: int = 0, key: int = 0, fps: float = 10.0
) -> list[Path]:
    """``episode.gif`` (one recorded episode) and ``curves.png`` of ``run_dir``."""
    import jax

    from sarnet_jax import runs
    from sarnet_jax.evaluate import has_attention, record_episode
    from sarnet_jax.render import plot_curves, render_episode

    meta, _ = runs.read_run_dir(run_dir)  # a missing or damaged run directory: before any tracing
    if not 0 <= seed_index < len(meta["seeds"]):
        raise UsageError(
            f"--seed-index must be in [0, {len(meta['seeds'])}) for the {len(meta['seeds'])} "
            f"seed(s) of {run_dir}, got {seed_index}"
        )
    gif = Path(out) if out is not None else Path(run_dir) / "episode.gif"
    if gif.is_dir():
        raise UsageError(f"--out {gif} is a directory; pass a file name such as {gif / 'episode.gif'}")
    runs.check_run_dir_usable(gif.parent, "--out directory")
    loaded = runs.load(run_dir)
    env, env_params = loaded.env
    traj = jax.jit(lambda p, k: record_episode(env, env_params, loaded.policy, p, k))(
        loaded.seed_params(seed_index), jax.random.key(key)
    )
    teams = tuple(t for t in env.teams if has_attention(loaded.policy, t))
    gif.parent.mkdir(parents=True, exist_ok=True)
    label = f"{loaded.config.env} {'/'.join(sorted({m.name for m in loaded.policy.models.values()}))}"
    written = [render_episode(env, env_params, traj, gif, attention_teams=teams, fps=fps, title=label)]
    rows = runs.read_metrics(run_dir)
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
    from sarnet_jax import runs

    # everything the user gave is checked here, before anything is compiled or written
    config, name = build_config(args)
    run_dir = args.run_dir or Path("runs") / name
    if args.seed + args.seeds - 1 > INT32_MAX:
        raise UsageError(f"--seed {args.seed} with --seeds {args.seeds} runs past the largest seed {INT32_MAX}")
    seeds = tuple(range(args.seed, args.seed + args.seeds))
    runs.check_run_dir_usable(run_dir, "--run-dir")
    done = runs.checkpoint_steps(run_dir)
    if args.segments is not None and done and args.segments < done[-1]:
        raise UsageError(
            f"--segments {args.segments} is below the {done[-1]} segments {run_dir} already holds; "
            f"pass --segments {done[-1]} or more, or another --run-dir"
        )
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
        if name in _configs().QUICKSTARTS:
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
    configs = _configs()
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
    root = Path(__file__).resolve().parent.parent / "experiments"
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


# ------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sarnet-jax", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", metavar="{train,eval,render,table,sweep,bench}")

    t = sub.add_parser(
        "train",
        help="train a preset or environment x model, then evaluate and render",
        description="Train, then evaluate (paper protocol) and write curves.png / episode.gif.",
    )
    t.add_argument(
        "--preset", default=None, help="quickstart (default; PPO), quickstart_td3 or <table>/<cell>; see --list-presets"
    )
    t.add_argument("--list-presets", action="store_true", help="print the preset names and exit")
    t.add_argument("--env", default=None, help="registered environment (instead of a preset)")
    t.add_argument(
        "--env-kwargs",
        type=json_object_arg,
        default=None,
        help="JSON object of environment factory arguments (merged into the preset's)",
    )
    t.add_argument("--model", default=None, help="sarnet, tarmac, commnet, ic3net or rmaddpg (instead of a preset)")
    t.add_argument(
        "--budget",
        type=int_arg(1),
        default=None,
        help="environment steps per seed (default: the preset's; 50000 with --env/--model)",
    )
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a trainer config field (typed; repeatable; applied last)",
    )
    t.add_argument("--seed", type=int_arg(0), default=0, help="first seed (default 0)")
    t.add_argument("--seeds", type=int_arg(1), default=1, help="number of seeds, trained vmapped (default 1)")
    t.add_argument("--run-dir", type=Path, default=None, help="run directory (default runs/<preset>)")
    t.add_argument("--segments", type=int_arg(1), default=None, help="stop after this many segments in total")
    t.add_argument("--checkpoint-every", type=int_arg(1), default=10, help="segments between checkpoints (default 10)")
    t.add_argument(
        "--eval-envs", type=int_arg(1), default=None, help="evaluation environments (default: the protocol's)"
    )
    t.add_argument("--eval-rounds", type=int_arg(1), default=None, help="evaluation episodes per environment")
    t.add_argument("--no-eval", action="store_true", help="skip the evaluation")
    t.add_argument("--no-render", action="store_true", help="skip curves.png and episode.gif")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="evaluate a run directory with the paper's protocol")
    e.add_argument("run", type=Path, help="run directory")
    e.add_argument("--envs", type=int_arg(1), default=None, help="environments per round (default 200; TJ 50)")
    e.add_argument(
        "--rounds", type=int_arg(1), default=None, help="rounds of one episode per environment (default 4; TJ 80)"
    )
    e.add_argument("--truncated", action="store_true", help="also the publication-time int()-truncated sums (@int)")
    e.add_argument("--greedy", action="store_true", help="argmax instead of sampled actions for discrete envs")
    e.add_argument("--key", type=int_arg(0), default=10_000, help="evaluation key offset (seed i uses key+i)")
    e.set_defaults(func=cmd_eval)

    r = sub.add_parser("render", help="GIF of one episode and the learning curves of a run directory")
    r.add_argument("run", type=Path, help="run directory")
    r.add_argument("--out", type=Path, default=None, help="GIF path (default <run>/episode.gif)")
    r.add_argument("--seed-index", type=int_arg(0), default=0, help="which trained seed to render")
    r.add_argument("--key", type=int_arg(0), default=0, help="episode key")
    r.add_argument("--fps", type=positive_float_arg, default=10.0)
    r.set_defaults(func=cmd_render)

    tb = sub.add_parser("table", help="run one of the paper's tables (arguments are passed on)")
    tb.add_argument("name", help="table1, table2, deception, memory or attention")
    tb.add_argument("rest", nargs=argparse.REMAINDER, help="options of python -m experiments.<name>")
    tb.set_defaults(func=cmd_table)

    from sarnet_jax.sweep import add_cli as add_sweep_cli

    add_sweep_cli(sub)

    b = sub.add_parser("bench", help="run experiments/bench_<name>.py (arguments are passed on; suite = all)")
    b.add_argument(
        "name",
        nargs="?",
        default="suite",
        help=f"one of {', '.join(BENCHES)} (those present; default suite: all, side by side)",
    )
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark")
    b.set_defaults(func=cmd_bench)
    return p


def entry() -> None:
    """The ``sarnet-jax`` console command and ``python -m sarnet_jax``:
    :func:`main` on ``sys.argv``, with the CPU's cores shown to JAX as devices
    first (:func:`sarnet_jax.sharding.use_cpu_cores`: vmapped seeds and sweep
    points are split over them; ``SARNET_CPU_DEVICES=1`` turns it off)."""
    from sarnet_jax.sharding import use_cpu_cores

    use_cpu_cores()
    sys.exit(main())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; ``argv`` defaults to ``sys.argv[1:]``. No command = ``--help``.

    A user error (:func:`classify_error`) prints ``sarnet-jax <command>: error:
    <message>`` on stderr and raises :class:`CLIExit` (a ``SystemExit`` with the
    exit status as ``code`` and the message as ``str()``); any other exception
    keeps its traceback. ``SARNET_JAX_TRACEBACK=1`` re-raises user errors too."""
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    prog = f"sarnet-jax {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if os.environ.get(TRACEBACK_ENV):
            raise
        message = "interrupted" + (
            "; rerun the same command to resume from the last checkpoint" if args.command == "train" else ""
        )
        print(f"\n{prog}: {message}", file=sys.stderr)
        raise CLIExit(message, 130) from None
    except Exception as err:
        failure = classify_error(err)
        if failure is None or os.environ.get(TRACEBACK_ENV):
            raise
        code, message = failure
        print(f"{prog}: error: {message}", file=sys.stderr)
        raise CLIExit(message, code) from None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
