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
mismatching tree), :meth:`Checkpointer.restore_latest` warns, names the step
and the error, and falls back to the newest earlier checkpoint that restores.

Saving is synchronous on purpose: the host loop donates the runner state to
the next segment, so the arrays must be on disk before ``save`` returns.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """No usable checkpoint, or a checkpoint that does not match the template."""


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key)


def _stored_spec(leaf: Any) -> jax.ShapeDtypeStruct:
    """Shape and dtype a template leaf (array or ShapeDtypeStruct) is stored as."""
    if _is_key(leaf):
        return jax.eval_shape(jax.random.key_data, leaf)
    return jax.ShapeDtypeStruct(np.shape(leaf), np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype)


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
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            create=True,
            enable_async_checkpointing=False,
        )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "config")
        )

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
        a JSON-able dict, or None."""
        if hasattr(config, "to_dict"):
            config = config.to_dict()
        config_json = {"config": json.loads(json.dumps(config))}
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
    def restore(self, step: int, template: Any) -> tuple[Any, Any]:
        """Restore checkpoint ``step`` into the structure of ``template``.

        Returns ``(state, config_dict)``; raises :class:`CheckpointError` if the
        step is missing, unreadable or does not match the template."""
        where = f"checkpoint {step} in {self.directory}"
        if step not in self.all_steps():
            raise CheckpointError(f"{where} does not exist; available steps: {self.all_steps()}")
        abstract = {name: _stored_spec(leaf) for name, leaf in _flatten_abstract(template).items()}
        try:
            restored = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract),
                    config=ocp.args.JsonRestore(),
                ),
            )
        except Exception as err:  # orbax/tensorstore raise many types on corrupt files
            raise CheckpointError(f"{where} could not be read: {type(err).__name__}: {err}") from err
        state = _unflatten(dict(restored["state"]), template, where)
        config = (restored["config"] or {}).get("config")
        return state, config

    def restore_latest(self, template: Any) -> tuple[int, Any, Any] | None:
        """Restore the newest readable checkpoint: ``(step, state, config)``,
        or None if the directory holds no checkpoint.

        Unreadable checkpoints are skipped with a warning naming the step and
        the error; if none is readable, :class:`CheckpointError` is raised."""
        steps = self.all_steps()
        if not steps:
            return None
        errors = []
        for step in reversed(steps):
            try:
                state, config = self.restore(step, template)
            except CheckpointError as err:
                errors.append(str(err))
                warnings.warn(f"skipping unreadable checkpoint: {err}", RuntimeWarning, stacklevel=2)
                continue
            return step, state, config
        raise CheckpointError(
            f"no readable checkpoint in {self.directory}; tried steps {steps[::-1]}:\n  "
            + "\n  ".join(errors)
        )

    def close(self) -> None:
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _flatten_abstract(template: Any) -> dict[str, Any]:
    """``{key path: leaf}`` of the template without copying device buffers."""
    return {
        jax.tree_util.keystr(path): leaf
        for path, leaf in jax.tree_util.tree_flatten_with_path(template)[0]
    }
