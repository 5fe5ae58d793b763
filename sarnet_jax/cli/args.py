"""The command line's inputs: its error types and their classification,
the option parsers, and the trainer config built from the options
(``--preset``, ``--env``/``--model``, ``--set FIELD=VALUE``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from typing import Any, Callable

from sarnet_jax.validation import INT32_MAX  # sizes, budgets and seeds are int32 in the compiled programs

BENCHES = ("suite", "envs", "tj", "train", "reinforce", "models")
TJ_ENVS = ("tj6", "tj10", "tj20", "traffic_junction")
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
    from sarnet_jax.rundir import RunDirError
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


class Parser(argparse.ArgumentParser):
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
def experiment_configs():
    try:
        from experiments import configs
    except ImportError as err:  # pragma: no cover - only without the repository layout
        raise UsageError(f"the experiment presets are not importable ({err}); run from the repository") from err
    return configs


def preset_names() -> list[str]:
    """The quickstarts plus ``<table>/<cell>`` for every cell of every table."""
    configs = experiment_configs()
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
    configs = experiment_configs()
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
    from sarnet_jax.training.resolve import resolve

    chunk, every = getattr(config, "chunk_len", None), getattr(config, "update_every", None)
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (chunk, every)):
        return config
    try:
        episode = int(resolve(config).env_params.max_steps)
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
