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

from sarnet_jax.cli.args import UsageError, build_config, classify_error, parse_field_value, preset_names
from sarnet_jax.cli.commands import print_reference_comparison
from sarnet_jax.cli.main import CLIExit, build_parser, entry, main

__all__ = [
    "CLIExit",
    "UsageError",
    "build_config",
    "build_parser",
    "classify_error",
    "entry",
    "main",
    "parse_field_value",
    "preset_names",
    "print_reference_comparison",
]
