"""The files of a run directory, read and written without tracing anything.

The layout (written by :func:`sarnet_jax.runs.train`):

- ``config.json``: the trainer config (``Config.to_json``), enough to rebuild it;
- ``run.json``: algorithm name, seeds, command line, git commit, wall time,
  environment steps;
- ``metrics.csv``: one row per segment (per-seed metrics are ``name[i]``);
- ``checkpoints/<segments done>/``: the whole runner state (stacked over seeds);
- ``eval.json``, ``curves.png``, ``episode.gif``: written by the CLI.

Every reader here checks what it reads and names a missing or damaged file in
a :class:`RunDirError` before anything is compiled, so the CLI can refuse a
bad run directory in a line. Restoring checkpoints and training live in
:mod:`sarnet_jax.runs`.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sarnet_jax.algos import registry
from sarnet_jax.training.config import INT32_MAX, Config


class RunDirError(ValueError):
    """A path that is not a usable run directory (missing, not a directory,
    no ``config.json`` / ``run.json``, one of them unreadable, no checkpoint)."""


def command_line(program: str, argv: Sequence[str] | None = None) -> str:
    """The command that ran, as a shell line to paste: ``program`` (e.g.
    ``"python -m experiments.fast"``, kept as written) then ``argv`` (default
    ``sys.argv[1:]``), each argument shell-quoted, so one holding a space or a
    quote reruns as it ran."""
    args = sys.argv[1:] if argv is None else list(argv)
    return " ".join([program, *(shlex.quote(str(a)) for a in args)])


def write_record(
    path: str | os.PathLike, program: str, argv: Sequence[str] | None, start: float, **fields: Any
) -> None:
    """Write a diagnostic script's JSON record to ``path``: the command that
    ran (:func:`command_line`), the commit, the wall seconds since ``start``
    (a ``time.time()``), then ``fields``."""
    record = {
        "command": command_line(program, argv),
        "git_commit": git_commit(),
        "wall_s": round(time.time() - start, 1),
        **fields,
    }
    write_json(path, record)


def git_commit() -> str | None:
    """The repository's HEAD commit (None outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def read_run_json(path: Path) -> dict[str, Any]:
    """``run.json``: a JSON object, or a :class:`RunDirError` saying it is damaged."""
    try:
        meta = _read_json(path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RunDirError(
            f"{path} is unreadable ({type(err).__name__}: {err}); restore it or use a new run directory"
        ) from err
    if not isinstance(meta, dict):
        raise RunDirError(f"{path} is not a JSON object; restore it or use a new run directory")
    return meta


def read_config(path: Path, cls: type) -> Config:
    """``config.json`` as a ``cls``, or a :class:`RunDirError` saying it is damaged."""
    try:
        return cls.from_json(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, TypeError) as err:  # JSONDecodeError, ConfigError
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise RunDirError(
            f"{path} is not a valid {cls.__name__} ({msg}); restore it or use a new run directory"
        ) from err


def checkpoint_steps(run_dir: str | os.PathLike) -> list[int]:
    """The step numbers of ``run_dir/checkpoints/<step>/`` directories, sorted,
    read from the file system alone (no checkpoint is opened or created)."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return []
    return sorted(int(p.name) for p in root.iterdir() if p.name.isdigit() and p.is_dir())


def check_run_dir_usable(run_dir: str | os.PathLike, what: str = "run directory") -> Path:
    """``run_dir`` is a directory or can be created as one (its nearest
    existing ancestor is a writable directory); a :class:`RunDirError` names
    the blocking path otherwise. Creates nothing."""
    out = Path(run_dir)
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        blocker = "is a file" if probe == out else f"cannot be created: {probe} is not a directory"
        raise RunDirError(f"{what} {out} {blocker}; choose another {what}")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise RunDirError(f"{what} {out} cannot be written: {probe} is not writable; choose another {what}")
    return out


def _json_default(x: Any) -> Any:
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_json(path: str | os.PathLike, data: Any) -> None:
    """JSON with sorted keys (numpy/jax arrays become lists)."""
    Path(path).write_text(json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n")


def load_config(run_dir: str | os.PathLike) -> Config:
    """The trainer config saved in a run directory (its class from ``run.json``'s ``algo``)."""
    return read_run_dir(run_dir)[1]


def read_run_dir(run_dir: str | os.PathLike) -> tuple[dict[str, Any], Config]:
    """``(run.json, config)`` of a run directory, checked without tracing or
    writing anything: a :class:`RunDirError` names what is missing or damaged."""
    out = Path(run_dir)
    if not out.exists():
        raise RunDirError(f"{out} does not exist; pass a run directory written by training")
    if not out.is_dir():
        raise RunDirError(f"{out} is not a directory; pass a run directory written by training")
    meta_path, config_path = out / "run.json", out / "config.json"
    for p in (config_path, meta_path):
        if not p.is_file():
            raise RunDirError(f"{out} is not a run directory (no {p.name}); pass a run directory written by training")
    meta = read_run_json(meta_path)
    if meta.get("algo") not in registry.names():
        raise RunDirError(f"{meta_path}: 'algo' must be one of {sorted(registry.names())}, got {meta.get('algo')!r}")
    seeds = meta.get("seeds")
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= INT32_MAX for s in seeds)
    ):
        raise RunDirError(f"{meta_path}: 'seeds' must be a non-empty list of seeds, got {seeds!r}")
    return meta, read_config(config_path, registry.algo(meta["algo"]).config_cls)


def read_metrics(run_dir: str | os.PathLike) -> list[dict[str, float]]:
    """The rows of ``run_dir/metrics.csv`` as floats (empty list when absent)."""
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return []
    rows = []
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            rows.append({k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()})
    return rows


__all__ = [
    "RunDirError",
    "check_run_dir_usable",
    "checkpoint_steps",
    "git_commit",
    "load_config",
    "read_config",
    "read_metrics",
    "read_run_dir",
    "read_run_json",
    "write_json",
]
