"""The ``sarnet-jax`` parser and entry points (:func:`main`, :func:`entry`)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Sequence

from sarnet_jax.cli.args import (
    BENCHES,
    TRACEBACK_ENV,
    CLIExit,
    Parser,
    classify_error,
    int_arg,
    json_object_arg,
    positive_float_arg,
)
from sarnet_jax.cli.commands import cmd_bench, cmd_eval, cmd_render, cmd_table, cmd_train

#: the first line of ``sarnet-jax --help``
DESCRIPTION = "``sarnet-jax`` / ``python -m sarnet_jax``: train, evaluate, render, tables, benchmarks."


# ------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="sarnet-jax", description=DESCRIPTION)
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
