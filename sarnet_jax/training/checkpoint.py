"""Orbax checkpoints of a whole runner state plus its config.

:class:`Checkpointer` wraps ``orbax.checkpoint.CheckpointManager``. Each
checkpoint holds two items:

- ``state``: the runner-state pytree, flattened to ``{key path: array}`` so
  that any pytree of ``flax.struct`` dataclasses round-trips without orbax
  having to understand the node types; typed PRNG keys are stored as their raw
  ``key_data`` and re-wrapped on restore.
- ``config``: the run's config as JSON (``Config.to_dict()``), enough to
  rebuild the networks and the trainer.

Restoring needs a *template* of the state (a freshly initialised runner state,
or its ``jax.eval_shape``): leaves are checked against it by path, shape and
dtype. If the latest checkpoint cannot be read (truncated or corrupt files, a
mismatching tree), :meth:`Checkpointer.restore_latest` falls back to the newest
earlier checkpoint that restores and logs one line (logger
``sarnet_jax.checkpoint``, printed to stderr as ``warning: ...``) naming the
skipped step, the error and the step used. With ``set_aside=True`` (what
:func:`sarnet_jax.training.resume` does, i.e. training) the unreadable step
directories are renamed ``<step>.unreadable`` (``.unreadable-2``, ... if that
exists): nothing is deleted, and the resumed run can write that step again.
Entries of the directory that are neither checkpoints nor set-aside ones (a
stray file, an unfinished step directory) are reported in one line too. (A step written again by
:meth:`Checkpointer.save` sets the old directory aside as ``<step>.superseded``.)

Saving is synchronous on purpose: the host loop donates the runner state to
the next segment, so the arrays must be on disk before ``save`` returns.
"""

from __future__ import annotations

import json
import logging
import os
import re
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """No usable checkpoint, or a checkpoint that does not match the template.

    The message is one line (the CLI prints it as is)."""


class _StderrHandler(logging.Handler):
    """Writes ``warning: <message>`` to the *current* ``sys.stderr`` (so
    redirections and pytest's capture see it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(f"{record.levelname.lower()}: {self.format(record)}\n")
            sys.stderr.flush()
        except Exception:  # pragma: no cover - like logging.StreamHandler
            self.handleError(record)


#: one-line messages about fallbacks and set-aside checkpoints. It prints on its
#: own (orbax configures the root logger with a ``WARNING:name:`` format, which
#: would otherwise print a second copy); attach handlers to change that.
log = logging.getLogger("sarnet_jax.checkpoint")
if not log.handlers:
    log.addHandler(_StderrHandler())
    log.propagate = False

#: suffix of a step directory set aside because it could not be restored
SET_ASIDE_SUFFIX = ".unreadable"
#: suffix of a step directory set aside because the step was written again
SUPERSEDED_SUFFIX = ".superseded"
_SET_ASIDE = re.compile(r"\d+(\.unreadable|\.superseded)(-\d+)?")
_ORBAX_TMP = ".orbax-checkpoint-tmp"  # orbax's in-progress save directories
#: Key-path prefixes of runner-state leaves a checkpoint may lack. Traced
#: hyperparameters are rebuilt from the run's config (and resuming checks that
#: config against the stored one), so a checkpoint written before a
#: hyperparameter existed (e.g. ``imitation_coeff``) restores with the
#: template's value, the config's, instead of failing and training afresh.
FILLED_FROM_TEMPLATE = (".hparams.",)


def _short(err: BaseException | str, limit: int = 200) -> str:
    """First line of an error, whitespace-collapsed and cut to ``limit`` chars."""
    text = str(err).strip()
    text = " ".join(text.splitlines()[0].split()) if text else ""
    if isinstance(err, BaseException):
        text = f"{type(err).__name__}: {text}" if text else type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_orphaned_loop_callback(unraisable: Any) -> bool:
    """tensorstore reads still in flight when orbax's restore gave up (on a
    corrupt file) complete later and try to post to orbax's closed asyncio
    loop: a harmless ``RuntimeError('Event loop is closed')`` from
    ``call_soon_threadsafe``, reported once per pending read (hundreds of
    tracebacks)."""
    err = unraisable.exc_value
    if not (isinstance(err, RuntimeError) and str(err) == "Event loop is closed"):
        return False
    tb, names = unraisable.exc_traceback, set()
    while tb is not None:
        names.add(tb.tb_frame.f_code.co_name)
        tb = tb.tb_next
    return "call_soon_threadsafe" in names


#: the step directories a restore failed to read in this process (their orphaned
#: read tasks' errors are dropped by :class:`_OrphanedReadFilter`)
_FAILED_READS: set[str] = set()


class _OrphanedReadFilter(logging.Filter):
    """On a corrupt file orbax's restore raises the first failed read; the
    other reads of that restore fail too, and their asyncio tasks, never
    awaited, are logged at garbage collection as ``Task exception was never
    retrieved`` with a traceback each (on the ``asyncio`` logger, how often
    depends on timing). Drops exactly those records: the message, and an
    exception whose text names a step directory a restore failed to read
    (:data:`_FAILED_READS`); every other asyncio record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not str(record.msg).startswith("Task exception was never retrieved") or not record.exc_info:
            return True
        text = str(record.exc_info[1])
        return not any(where in text for where in _FAILED_READS)


def _silence_orphaned_loop_callbacks() -> None:
    """Install (once) an ``sys.unraisablehook`` that drops exactly the errors
    of :func:`_is_orphaned_loop_callback` and passes everything else on, and
    the ``asyncio`` logger's :class:`_OrphanedReadFilter`. They arrive while
    and after a failed restore returns, so the filters are installed before
    every restore and stay."""
    asyncio_log = logging.getLogger("asyncio")
    if not any(isinstance(f, _OrphanedReadFilter) for f in asyncio_log.filters):
        asyncio_log.addFilter(_OrphanedReadFilter())
    previous = sys.unraisablehook
    if getattr(previous, "_sarnet_filter", False):
        return

    def hook(unraisable: Any) -> None:
        if not _is_orphaned_loop_callback(unraisable):
            previous(unraisable)

    hook._sarnet_filter = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def directory_entries(directory: str | os.PathLike) -> tuple[list[int], list[str], list[str]]:
    """``(step directories, set-aside directories, other entries)`` of a
    checkpoint directory, from the file system alone (nothing is opened or
    created). "Other" entries are described, e.g. ``"'notes.txt' (a file)"``;
    orbax's temporary directories of an interrupted save are not listed."""
    root = Path(directory)
    if not root.is_dir():
        return [], [], []
    steps, aside, other = [], [], []
    for p in sorted(root.iterdir(), key=lambda q: q.name):
        name = p.name
        if name.isdigit() and p.is_dir():
            steps.append(int(name))
        elif _SET_ASIDE.fullmatch(name) and p.is_dir():
            aside.append(name)
        elif _ORBAX_TMP in name:
            continue
        else:
            kind = "a directory" if p.is_dir() else "a file"
            other.append(f"{name!r} ({kind}, not a checkpoint step directory)")
    return sorted(steps), aside, other


def no_checkpoint_message(directory: str | os.PathLike) -> str:
    """One line for a directory without checkpoints that says what it holds
    instead: ``"<dir> holds no checkpoint"``, ``"<dir> does not exist"``, or
    ``"<dir> holds no checkpoint, only 'notes.txt' (a file, ...)"``."""
    root = Path(directory)
    if not root.exists():
        return f"{root} does not exist (no checkpoint)"
    if not root.is_dir():
        return f"{root} is a file, not a checkpoint directory"
    _, aside, other = directory_entries(root)
    held = other + [f"{name!r} (a checkpoint set aside)" for name in aside]
    if not held:
        return f"{root} holds no checkpoint"
    return f"{root} holds no checkpoint, only {', '.join(held)}"


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key)


def _stored_spec(leaf: Any) -> jax.ShapeDtypeStruct:
    """Shape and dtype a template leaf (array or ShapeDtypeStruct) is stored as."""
    if _is_key(leaf):
        return jax.eval_shape(jax.random.key_data, leaf)
    return jax.ShapeDtypeStruct(
        np.shape(leaf), np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
    )


def _flatten(state: Any) -> dict[str, np.ndarray]:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        if _is_key(leaf):
            leaf = jax.random.key_data(leaf)
        # A host copy: the caller may donate (invalidate) the device buffers.
        flat[jax.tree_util.keystr(path)] = np.array(leaf, copy=True)
    return flat


def _unflatten(flat: dict[str, Any], template: Any, where: str) -> Any:
    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    names = [jax.tree_util.keystr(p) for p, _ in paths_leaves]
    missing = [n for n in names if n not in flat]
    extra = sorted(set(flat) - set(names))
    if missing or extra:
        raise CheckpointError(
            f"{where}: state tree does not match the template; missing {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}, unexpected {extra[:5]}"
            f"{' ...' if len(extra) > 5 else ''}"
        )
    leaves = []
    for name, (_, ref) in zip(names, paths_leaves):
        value = np.asarray(flat[name])
        spec = _stored_spec(ref)
        if value.shape != tuple(spec.shape) or value.dtype != spec.dtype:
            raise CheckpointError(
                f"{where}: leaf {name} is {value.dtype}{list(value.shape)}, "
                f"template expects {spec.dtype}{list(spec.shape)}"
            )
        if _is_key(ref):
            impl = jax.random.key_impl(ref) if isinstance(ref, jax.Array) else None
            leaves.append(jax.random.wrap_key_data(jnp.asarray(value), impl=impl))
        else:
            leaves.append(jnp.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, leaves)


class Checkpointer:
    """Save/restore ``(runner_state, config)`` under ``directory/<step>/``.

    ``step`` is the caller's progress counter (the host loop uses the number of
    completed segments). ``max_to_keep`` bounds the number of checkpoints on
    disk (the oldest are deleted).
    """

    def __init__(self, directory: str | os.PathLike, max_to_keep: int | None = 3):
        self.directory = Path(directory).absolute()
        #: steps the last :meth:`restore_latest` skipped as unreadable (newest first)
        self.skipped: list[int] = []
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            create=True,
            enable_async_checkpointing=False,
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "config"))

    # ---------------------------------------------------------------- query
    def all_steps(self) -> list[int]:
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        steps = self.all_steps()
        return steps[-1] if steps else None

    # ----------------------------------------------------------------- save
    def save(self, step: int, state: Any, config: Any = None) -> None:
        """Write checkpoint ``step`` (blocking). ``config`` is a :class:`Config`,
        a JSON-able dict, or None.

        A ``<step>`` directory already on disk (orbax would refuse to write the
        step again, even with ``force=True``) is set aside first, never
        deleted: the caller has resumed from an earlier step, so it was not
        used."""
        if hasattr(config, "to_dict"):
            config = config.to_dict()
        config_json = {"config": json.loads(json.dumps(config))}
        if (self.directory / str(step)).exists():
            moved = self._set_aside(step, SUPERSEDED_SUFFIX)
            log.warning(
                f"checkpoint {step} already exists in {self.directory} and is written again; "
                f"the old one was set aside as {moved.name}"
            )
        self._manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_flatten(state)),
                config=ocp.args.JsonSave(config_json),
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    # -------------------------------------------------------------- restore
    def _read(self, step: int, abstract: dict[str, Any] | None, where: str) -> Any:
        """Orbax's restore of ``step`` (state into ``abstract``, or as stored
        when None; the config JSON); any failure is a :class:`CheckpointError`."""
        # Before the read, not in the handler: on a corrupt file orbax closes its
        # loop while other reads are pending, and their callbacks can fire before
        # the error reaches this frame (seen once in CI: one traceback printed).
        _silence_orphaned_loop_callbacks()
        try:
            return self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract),
                    config=ocp.args.JsonRestore(),
                ),
            )
        except Exception as err:  # orbax/tensorstore raise many types on corrupt files
            # the restore's other reads failed too; their tasks' errors name this directory
            _FAILED_READS.add(str(Path(self.directory) / str(step)) + os.sep)
            raise CheckpointError(f"{where} could not be read: {_short(err)}") from err

    def restore(self, step: int, template: Any) -> tuple[Any, Any]:
        """Restore checkpoint ``step`` into the structure of ``template``.

        Returns ``(state, config_dict)``; raises :class:`CheckpointError` if the
        step is missing, unreadable or does not match the template."""
        where = f"checkpoint {step} in {self.directory}"
        if step not in self.all_steps():
            raise CheckpointError(f"{where} does not exist; available steps: {self.all_steps()}")
        flat_template = _flatten_abstract(template)
        filled = self._filled_from_template(step, flat_template)
        abstract = {name: _stored_spec(leaf) for name, leaf in flat_template.items() if name not in filled}
        restored = self._read(step, abstract, where)
        flat = dict(restored["state"])
        if filled:
            log.warning(f"{where} predates {sorted(filled)}; restored with the config's values")
            flat.update(filled)
        state = _unflatten(flat, template, where)
        config = (restored["config"] or {}).get("config")
        return state, config

    def _filled_from_template(self, step: int, flat_template: dict[str, Any]) -> dict[str, np.ndarray]:
        """``{name: value}`` of the concrete template leaves under
        :data:`FILLED_FROM_TEMPLATE` that checkpoint ``step`` does not store
        (empty when its metadata cannot be read: the restore then reports)."""
        try:  # the step's own metadata: a manager that has not saved yet has no handler to read it
            stored = set(ocp.StandardCheckpointHandler().metadata(self.directory / str(step) / "state").keys())
        except Exception:  # unreadable metadata: the restore itself names the problem
            return {}
        return {
            name: np.asarray(leaf)
            for name, leaf in flat_template.items()
            if name not in stored
            and name.startswith(FILLED_FROM_TEMPLATE)
            and isinstance(leaf, (jax.Array, np.ndarray))
        }

    def restore_part(self, step: int, template: Any, prefix: str) -> Any:
        """Restore only the part of checkpoint ``step`` stored under key path
        ``prefix`` (e.g. ``".train"``, the trained parameters and optimiser
        state of a runner), into the structure of ``template`` (that part's
        template), whatever the rest of the stored tree holds.

        For reading the parameters of a run whose runner state was written by a
        layout this version no longer builds (the acting side changed, the
        parameters did not). Raises :class:`CheckpointError` if the step is
        unreadable or that part does not match ``template``."""
        where = f"checkpoint {step} in {self.directory} (part {prefix})"
        if step not in self.all_steps():
            raise CheckpointError(f"{where} does not exist; available steps: {self.all_steps()}")
        restored = self._read(step, None, where)  # the stored tree as it is
        part = {
            name[len(prefix) :]: value
            for name, value in dict(restored["state"]).items()
            if name.startswith(prefix) and name[len(prefix) : len(prefix) + 1] in (".", "[")
        }
        return _unflatten(part, template, where)

    def restore_latest(self, template: Any, *, set_aside: bool = False) -> tuple[int, Any, Any] | None:
        """Restore the newest readable checkpoint: ``(step, state, config)``,
        or None if the directory holds no checkpoint.

        Unreadable checkpoints are skipped; once an earlier one restores, one
        line is logged naming the skipped steps, the first error and the step
        used (also kept as :attr:`skipped`). ``set_aside=True`` renames the
        skipped step directories ``<step>.unreadable`` so that the resumed
        run can write those steps again. If no checkpoint is readable,
        :class:`CheckpointError` is raised (one line) and nothing is renamed.
        Entries that are not checkpoints are reported in one line."""
        steps = self.all_steps()
        _, _, other = directory_entries(self.directory)
        if other:
            log.warning(
                f"{self.directory}: ignoring {len(other)} "
                f"{'entry that is not a checkpoint' if len(other) == 1 else 'entries that are not checkpoints'}"
                f": {', '.join(other)}"
            )
        self.skipped = []
        if not steps:
            return None
        errors: list[tuple[int, CheckpointError]] = []
        for step in reversed(steps):
            try:
                state, config = self.restore(step, template)
            except CheckpointError as err:
                errors.append((step, err))
                continue
            if errors:
                self.skipped = [s for s, _ in errors]
                skipped = ", ".join(str(s) for s, _ in errors)
                where = ""
                if set_aside:
                    moved = [self._set_aside(s).name for s, _ in errors]
                    where = f"; set aside as {', '.join(moved)}"
                cause = errors[0][1].__cause__ or errors[0][1]
                log.warning(
                    f"checkpoint{'s' if len(errors) > 1 else ''} {skipped} in {self.directory} "
                    f"unreadable ({_short(cause)}){where}; using checkpoint {step}"
                )
            return step, state, config
        first_step, first = errors[0]
        raise CheckpointError(
            f"no readable checkpoint in {self.directory} (tried steps {steps[::-1]}; "
            f"checkpoint {first_step}: {_short(first.__cause__ or first)})"
        )

    def _set_aside(self, step: int, suffix: str = SET_ASIDE_SUFFIX) -> Path:
        """Rename ``<step>/`` to ``<step><suffix>`` (or ``<step><suffix>-<n>``,
        the first free name); returns the new path."""
        source = self.directory / str(step)
        target = self.directory / f"{step}{suffix}"
        n = 2
        while target.exists():
            target = self.directory / f"{step}{suffix}-{n}"
            n += 1
        source.rename(target)
        self._manager.reload()
        return target

    def close(self) -> None:
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _flatten_abstract(template: Any) -> dict[str, Any]:
    """``{key path: leaf}`` of the template without copying device buffers."""
    return {jax.tree_util.keystr(path): leaf for path, leaf in jax.tree_util.tree_flatten_with_path(template)[0]}
