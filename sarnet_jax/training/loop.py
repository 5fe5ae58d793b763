"""The thin host loop around a jitted ``train_segment``.

``train_segment(runner_state) -> (runner_state, metrics)`` does all the work
inside one jit (a ``lax.scan`` of rollouts and updates). :func:`run` calls it
``num_segments`` times and, between segments, on the host:

1. pulls the segment's metrics (scalars, or arrays for vmapped seeds),
2. checks them for NaN/inf (:class:`NonFiniteMetricError`; the state that
   produced them is *not* checkpointed, so the last good checkpoint survives),
3. appends a row to a CSV log (:class:`CSVLogger`) and, when ``tensorboardX``
   is installed (the ``tensorboard`` extra), writes the same scalars as
   TensorBoard events next to it (:class:`TensorBoardLogger`),
4. updates a tqdm progress bar with selected live metrics,
5. checkpoints the runner state every ``checkpoint_every`` segments.

:func:`resume` restores the latest readable checkpoint (or returns the fresh
state), so a killed run continues from its last checkpoint; because the
runner state carries every key and counter, the resumed run reproduces the
uninterrupted one exactly. Unreadable newer checkpoints are set aside
(renamed ``<step>.unreadable``, never deleted) with a one-line warning, so the
resumed run can write those steps again and finishes.
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from sarnet_jax.training.checkpoint import Checkpointer


class NonFiniteMetricError(FloatingPointError):
    """A metric (typically a loss) became NaN or infinite."""


def flatten_metrics(metrics: dict[str, Any]) -> dict[str, float]:
    """Host scalars from a (possibly nested) dict of metrics.

    Nested dicts are joined with ``/``; an array metric (e.g. one value per
    vmapped seed) becomes ``name[i]`` entries, flattened in C order."""
    out: dict[str, float] = {}

    def visit(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k in value:
                visit(f"{prefix}/{k}" if prefix else str(k), value[k])
            return
        arr = np.asarray(jax.device_get(value))
        if arr.ndim == 0:
            out[prefix] = arr.item()
        else:
            for idx, x in enumerate(arr.reshape(-1)):
                out[f"{prefix}[{idx}]"] = x.item()

    visit("", metrics)
    return out


def check_finite(metrics: dict[str, float], segment: int, keys: Sequence[str] | None = None) -> None:
    """Raise :class:`NonFiniteMetricError` naming every non-finite metric.

    ``keys``: metric-name prefixes to check (None: all)."""
    bad = [
        name
        for name, value in metrics.items()
        if (keys is None or any(name.startswith(k) for k in keys))
        and isinstance(value, float)
        and not math.isfinite(value)
    ]
    if bad:
        shown = ", ".join(f"{n}={metrics[n]}" for n in bad[:8])
        raise NonFiniteMetricError(
            f"non-finite metrics in segment {segment}: {shown}"
            f"{' ...' if len(bad) > 8 else ''}. Training stopped; this segment's state was "
            "not checkpointed, the last good checkpoint is kept."
        )


#: the CSV column of host wall-clock seconds since the run started (:func:`run`)
WALL_KEY = "wall_s"
#: the CSV column of the process's peak resident memory so far, GiB (:func:`peak_rss_gib`)
RSS_KEY = "peak_rss_gib"


def peak_rss_gib() -> float:
    """The process's peak resident set size so far in GiB (``getrusage``;
    NaN where the platform has none): on a CPU the device arrays live in it,
    so a run's memory, and what a checkpoint save adds, shows up here
    before the operating system's out-of-memory killer ends the run."""
    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        return math.nan
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # kilobytes on Linux, bytes on macOS
    return round(peak / (2**30 if sys.platform == "darwin" else 2**20), 3)


class CSVLogger:
    """Appends one row per segment to ``path``.

    The header is fixed by the first row written (or read from an existing
    file when resuming). ``resume_segment``: keep only existing rows with
    ``segment <= resume_segment`` (rows a killed run wrote after its last
    checkpoint are dropped so the resumed log has no duplicates); None starts
    a new file."""

    def __init__(self, path: str | os.PathLike, resume_segment: int | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fields: list[str] | None = None
        rows: list[dict[str, str]] = []
        if resume_segment is not None and self.path.exists():
            with self.path.open(newline="") as f:
                reader = csv.DictReader(f)
                self._fields = list(reader.fieldnames or []) or None
                rows = [r for r in reader if int(float(r["segment"])) <= resume_segment]
        #: the last kept row's ``wall_s`` (0 for a new file or a log without the column)
        self.last_wall = float(rows[-1].get(WALL_KEY) or 0.0) if rows else 0.0
        self._file = self.path.open("w", newline="")
        self._writer: csv.DictWriter | None = None
        if self._fields is not None:
            self._start(self._fields)
            self._writer.writerows(rows)
            self._file.flush()

    def _start(self, fields: list[str]) -> None:
        self._fields = fields
        self._writer = csv.DictWriter(self._file, fieldnames=fields, extrasaction="ignore")
        self._writer.writeheader()

    def log(self, row: dict[str, Any]) -> None:
        if self._writer is None:
            self._start(list(row))
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class TensorBoardLogger:
    """TensorBoard scalars (``tensorboardX``), one event per metric and segment.

    ``tensorboard --logdir <run dir>/tb`` shows the curves live. Created only
    through :meth:`maybe`, which returns None when ``tensorboardX`` is absent."""

    def __init__(self, log_dir: str | os.PathLike, purge_step: int | None = None):
        from tensorboardX import SummaryWriter

        # purge_step drops events a killed run wrote after its last checkpoint
        # the unique suffix keeps a resumed writer from overwriting an event file
        # opened in the same second (tensorboardX names files by whole seconds)
        self._writer = SummaryWriter(str(log_dir), purge_step=purge_step, filename_suffix=f".{time.time_ns()}")

    @classmethod
    def maybe(cls, log_dir: str | os.PathLike, purge_step: int | None = None) -> "TensorBoardLogger | None":
        try:
            import tensorboardX  # noqa: F401
        except ImportError:
            return None
        return cls(log_dir, purge_step)

    def log(self, row: dict[str, float]) -> None:
        step = int(row["segment"])
        for key, value in row.items():
            # NaN marks "nothing to report this segment" (e.g. no episode ended); the CSV keeps it
            if key != "segment" and math.isfinite(value):
                self._writer.add_scalar(key, value, step)
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


@dataclass
class RunResult:
    """What :func:`run` returns."""

    runner_state: Any
    #: one dict of host scalars per segment run in this call (with ``segment``)
    history: list[dict[str, float]] = field(default_factory=list)
    #: total segments completed, counting those before ``start_segment``
    segments_done: int = 0


def prepare_run_dir(out_dir: str | os.PathLike, config: Any) -> Path:
    """Create ``out_dir`` and its ``config.json``; a directory that already
    holds a different config (``config.to_json()`` mismatch after a round
    trip through ``type(config).from_json``) is a ``ConfigError``, so a run
    is only ever resumed with its own config."""
    from sarnet_jax.training.config import ConfigError

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.json"
    if path.exists():
        stored = type(config).from_json(path.read_text())
        if stored != config:
            raise ConfigError(f"{path} holds a different config; resume with that config or use a new out_dir")
    else:
        path.write_text(config.to_json())
    return out


def resume(checkpointer: Checkpointer | None, fresh_state: Any) -> tuple[int, Any]:
    """``(start_segment, runner_state)`` from the latest readable checkpoint,
    or ``(0, fresh_state)`` when there is none. ``fresh_state`` doubles as the
    restore template. Newer unreadable checkpoints are set aside
    (:meth:`Checkpointer.restore_latest` with ``set_aside=True``)."""
    if checkpointer is None:
        return 0, fresh_state
    restored = checkpointer.restore_latest(fresh_state, set_aside=True)
    if restored is None:
        return 0, fresh_state
    step, state, _ = restored
    return step, state


def run(
    train_segment: Callable[[Any], tuple[Any, dict[str, Any]]],
    runner_state: Any,
    num_segments: int,
    *,
    start_segment: int = 0,
    checkpointer: Checkpointer | None = None,
    checkpoint_every: int = 1,
    config: Any = None,
    csv_path: str | os.PathLike | None = None,
    tensorboard: bool | None = None,
    progress: bool = True,
    postfix_keys: Sequence[str] = (),
    finite_keys: Sequence[str] | None = None,
    on_segment: Callable[[int, dict[str, float], Any], None] | None = None,
) -> RunResult:
    """Run segments ``start_segment .. num_segments - 1``.

    - ``train_segment``: jitted ``runner_state -> (runner_state, metrics)``
      (it may donate its argument).
    - ``checkpointer``/``checkpoint_every``/``config``: save the runner state
      (and ``config``) after every ``checkpoint_every``-th segment and after
      the last one; checkpoint step = segments completed.
    - ``csv_path``: one CSV row of flattened metrics per segment, plus
      ``wall_s`` (:data:`WALL_KEY`): host seconds since this call started,
      continued from the last kept row when resuming, so a resumed log reads
      as one run; the first segment's includes its compilation; and
      ``peak_rss_gib`` (:data:`RSS_KEY`), the process's peak memory so far
      (a checkpoint save's shows in the next row). Only the CSV has them:
      ``RunResult.history`` holds the metrics alone (a resumed run's rows
      equal the uninterrupted run's bit for bit).
    - ``tensorboard``: also write TensorBoard scalars to ``<csv dir>/tb``;
      None (default): when ``tensorboardX`` is installed and ``csv_path`` is set.
    - ``postfix_keys``: metric names shown live on the progress bar.
    - ``finite_keys``: metric-name prefixes the NaN guard checks (None: all).
    - ``on_segment(segment, metrics, runner_state)``: optional host hook
      (evaluation, custom logging), called after the checkpoint.
    """
    if num_segments < start_segment:
        raise ValueError(f"run: num_segments={num_segments} < start_segment={start_segment}")
    if checkpoint_every < 1:
        raise ValueError(f"run: checkpoint_every must be >= 1, got {checkpoint_every}")
    logger = CSVLogger(csv_path, resume_segment=start_segment if start_segment else None) if csv_path else None
    tb = None
    if tensorboard is not False and csv_path:
        tb_dir = Path(csv_path).parent / "tb"
        tb = TensorBoardLogger.maybe(tb_dir, purge_step=start_segment + 1 if start_segment else None)
        if tb is None and tensorboard:
            raise ImportError("run(tensorboard=True) needs tensorboardX: pip install -e '.[tensorboard]'")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num_segments, initial=start_segment, desc="segments", dynamic_ncols=True)
    result = RunResult(runner_state, segments_done=start_segment)
    clock, wall_offset = time.perf_counter(), logger.last_wall if logger is not None else 0.0
    try:
        for segment in range(start_segment, num_segments):
            runner_state, metrics = train_segment(runner_state)
            row = {"segment": segment + 1, **flatten_metrics(metrics)}
            check_finite(row, segment + 1, finite_keys)
            result.runner_state = runner_state
            result.history.append(row)
            result.segments_done = segment + 1
            if logger is not None:
                logger.log(
                    {**row, WALL_KEY: round(wall_offset + time.perf_counter() - clock, 3), RSS_KEY: peak_rss_gib()}
                )
            if tb is not None:
                tb.log(row)
            if bar is not None:
                bar.update(1)
                if postfix_keys:
                    bar.set_postfix({k: f"{row[k]:.4g}" for k in postfix_keys if k in row})
            done = segment + 1
            if checkpointer is not None and (done % checkpoint_every == 0 or done == num_segments):
                checkpointer.save(done, runner_state, config)
            if on_segment is not None:
                on_segment(done, row, runner_state)
    finally:
        if bar is not None:
            bar.close()
        if logger is not None:
            logger.close()
        if tb is not None:
            tb.close()
    return result
