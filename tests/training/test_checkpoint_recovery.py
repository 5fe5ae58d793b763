"""Damaged checkpoint directories: a corrupted latest checkpoint is set aside
(renamed, never deleted) and the run finishes; every fallback and every stray
entry is one visible line; orbax's orphaned asyncio callbacks stay quiet.

The CLI end to end (issue 14's reproduction B) is ``tests/test_checkpoint_resume_cli.py``."""

from __future__ import annotations

import asyncio
import os
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _checkpoint_toy import Toy
from _checkpoint_toy import fresh as fresh_toy
from flax import struct

from sarnet_jax.training import Checkpointer, resume, run
from sarnet_jax.training import checkpoint as ckpt_mod
from sarnet_jax.training.checkpoint import CheckpointError


def fresh() -> Toy:
    return fresh_toy(64)


@jax.jit
def segment(state: Toy):
    key, sub = jax.random.split(state.key)
    x = state.x + jax.random.normal(sub, state.x.shape)
    return Toy(x, key, state.count + 1), {"loss": jnp.sum(x**2)}


def truncate_largest_file(step_dir: Path) -> Path:
    """The issue's damage: the largest file of a step cut to half its size."""
    big = max((p for p in step_dir.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    with big.open("r+b") as f:
        f.truncate(big.stat().st_size // 2)
    return big


def _files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_corrupted_latest_is_set_aside_and_the_run_finishes(tmp_path, capsys):
    full = run(segment, fresh(), 9, progress=False)
    ck = Checkpointer(tmp_path, max_to_keep=2)
    run(segment, fresh(), 9, checkpointer=ck, checkpoint_every=3, progress=False)
    assert ck.all_steps() == [6, 9]
    truncate_largest_file(tmp_path / "9")
    damaged = _files(tmp_path / "9")
    capsys.readouterr()

    for attempt in range(2):  # the rerun after a fixed run is an ordinary resume
        start, state = resume(ck, fresh())
        err = capsys.readouterr().err
        if attempt == 0:
            assert start == 6
            lines = err.splitlines()
            assert len(lines) == 1, err
            assert lines[0].startswith("warning: checkpoint 9 in ") and "unreadable (" in lines[0]
            assert lines[0].endswith("; set aside as 9.unreadable; using checkpoint 6")
            # renamed, not deleted: the damaged files are all still there, byte for byte
            assert _files(tmp_path / "9.unreadable") == damaged
            assert ck.all_steps() == [6]
        else:
            assert start == 9 and err == ""
        result = run(segment, state, 9, start_segment=start, checkpointer=ck, checkpoint_every=3, progress=False)
        assert result.segments_done == 9 and ck.all_steps() == [6, 9]
        assert "Traceback" not in capsys.readouterr().err
    np.testing.assert_array_equal(result.runner_state.x, full.runner_state.x)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["6", "9", "9.unreadable"]
    ck.close()


def test_saving_a_step_that_exists_sets_the_old_one_aside(tmp_path, capsys):
    one, _ = segment(fresh())
    with Checkpointer(tmp_path) as ck:
        ck.save(1, fresh())
        ck.save(1, one)  # orbax alone refuses this even with force=True
        assert ck.all_steps() == [1]
        _, restored, _ = ck.restore_latest(fresh())
    np.testing.assert_array_equal(restored.x, one.x)
    assert (tmp_path / "1.superseded").is_dir()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "set aside as 1.superseded" in err[0]


def test_a_stray_file_is_reported_and_the_empty_message_is_accurate(tmp_path, capsys):
    root = tmp_path / "checkpoints"
    root.mkdir()
    (root / "notes.txt").write_text("x")
    assert ckpt_mod.directory_entries(root)[2] == ["'notes.txt' (a file, not a checkpoint step directory)"]
    assert ckpt_mod.no_checkpoint_message(root) == (
        f"{root} holds no checkpoint, only 'notes.txt' (a file, not a checkpoint step directory)"
    )
    with Checkpointer(root) as ck:
        assert ck.restore_latest(fresh()) is None
        err = capsys.readouterr().err.splitlines()
        assert err == [
            f"warning: {root}: ignoring 1 entry that is not a checkpoint: "
            "'notes.txt' (a file, not a checkpoint step directory)"
        ]
        ck.save(2, fresh())
        assert ck.restore_latest(fresh())[0] == 2  # still reported, still ignored
        assert "notes.txt" in capsys.readouterr().err
    (root / "notes.txt").unlink()
    (root / "2").rename(root / "2.unreadable")  # set-aside steps are expected, not stray
    assert ckpt_mod.directory_entries(root) == ([], ["2.unreadable"], [])
    assert (
        ckpt_mod.no_checkpoint_message(root)
        == f"{root} holds no checkpoint, only '2.unreadable' (a checkpoint set aside)"
    )
    assert ckpt_mod.no_checkpoint_message(tmp_path / "nowhere").endswith("does not exist (no checkpoint)")


def test_orphaned_event_loop_callbacks_are_silenced_and_nothing_else(monkeypatch, capsys):
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_value))
    ckpt_mod._silence_orphaned_loop_callbacks()
    ckpt_mod._silence_orphaned_loop_callbacks()  # idempotent: one filter
    hook = sys.unraisablehook
    assert getattr(hook, "_sarnet_filter", False)

    loop = asyncio.new_event_loop()
    loop.close()
    try:  # what a tensorstore read finishing after orbax gave up does
        loop.call_soon_threadsafe(lambda: None)
    except RuntimeError as err:
        orphan = types.SimpleNamespace(
            exc_type=RuntimeError, exc_value=err, exc_traceback=err.__traceback__, err_msg=None, object=None
        )
    other_err = RuntimeError("Event loop is closed")  # same text, not from call_soon_threadsafe
    other = types.SimpleNamespace(
        exc_type=RuntimeError, exc_value=other_err, exc_traceback=None, err_msg=None, object=None
    )
    hook(orphan)
    hook(other)
    assert seen == [other_err]


def test_a_failed_restores_unretrieved_read_tasks_are_not_logged_and_other_records_are(monkeypatch):
    """The ``asyncio`` logger's records of a corrupt checkpoint's other failed
    reads (``Task exception was never retrieved``, naming the step directory)
    are dropped; the same message about another error, and other asyncio
    records, still reach the handlers."""
    import logging

    monkeypatch.setattr(ckpt_mod, "_FAILED_READS", {"/runs/c/checkpoints/9" + os.sep})
    ckpt_mod._silence_orphaned_loop_callbacks()
    asyncio_log = logging.getLogger("asyncio")
    assert sum(isinstance(f, ckpt_mod._OrphanedReadFilter) for f in asyncio_log.filters) == 1

    def record(msg, err):
        exc_info = (type(err), err, None) if err is not None else None
        return logging.LogRecord("asyncio", logging.ERROR, __file__, 1, msg, None, exc_info)

    orphan = ValueError('OUT_OF_RANGE: Error reading ".train.w" at local file "/runs/c/checkpoints/9/state/": bad')
    unrelated = ValueError('OUT_OF_RANGE: Error reading ".train.w" at local file "/runs/d/checkpoints/9/state/"')
    kept = [
        r.exc_info[1] if r.exc_info else r.msg
        for r in (
            record("Task exception was never retrieved\nfuture: <Task finished>", orphan),
            record("Task exception was never retrieved\nfuture: <Task finished>", unrelated),
            record("Executing <Task pending> took 0.2 seconds", None),
        )
        if asyncio_log.filter(r)
    ]
    assert kept == [unrelated, "Executing <Task pending> took 0.2 seconds"]


# ------------------------------------------------- a part of another layout
@struct.dataclass
class _OldRunner:
    train: Toy
    rollout: dict


@struct.dataclass
class _NewRunner:
    train: Toy
    rollout: Toy


def test_restore_part_reads_the_parameters_of_a_runner_written_in_another_layout(tmp_path):
    old = _OldRunner(
        train=Toy(jnp.arange(3.0), jax.random.key(5), jnp.int32(7)), rollout={"episode_return": jnp.ones(4)}
    )
    with Checkpointer(tmp_path) as ckpt:
        ckpt.save(1, old)
    new_template = _NewRunner(train=fresh_toy(3), rollout=fresh_toy(2))
    with Checkpointer(tmp_path) as ckpt:
        with pytest.raises(CheckpointError, match="no readable checkpoint"):
            ckpt.restore_latest(new_template)
        train = ckpt.restore_part(1, new_template.train, ".train")
        np.testing.assert_array_equal(train.x, np.arange(3.0))
        assert int(train.count) == 7
        np.testing.assert_array_equal(jax.random.key_data(train.key), jax.random.key_data(jax.random.key(5)))
        # a part whose own layout differs is still an error naming the part
        with pytest.raises(CheckpointError, match=r"part \.train.*leaf \.x is float32\[3\]"):
            ckpt.restore_part(1, fresh_toy(4), ".train")
        with pytest.raises(CheckpointError, match="does not exist"):
            ckpt.restore_part(2, new_template.train, ".train")


@struct.dataclass
class _OldHP:
    gamma: jax.Array


@struct.dataclass
class _NewHP:  # a traced hyperparameter added after the checkpoint was written
    gamma: jax.Array
    imitation_coeff: jax.Array


@struct.dataclass
class _Runner:
    x: jax.Array
    hparams: _OldHP | _NewHP


def test_a_checkpoint_that_predates_a_hyperparameter_restores_with_the_configs_value(tmp_path, capsys):
    old = _Runner(jnp.arange(3.0), _OldHP(jnp.float32(0.9)))
    with Checkpointer(tmp_path) as ck:
        ck.save(1, old)
    template = _Runner(jnp.zeros(3), _NewHP(jnp.float32(0.5), jnp.float32(2.0)))
    with Checkpointer(tmp_path) as ck:  # a new process: its manager has not saved anything
        step, state, _ = ck.restore_latest(template)
    assert step == 1
    np.testing.assert_array_equal(state.x, old.x)
    assert float(state.hparams.gamma) == pytest.approx(0.9)  # stored values win
    assert float(state.hparams.imitation_coeff) == 2.0  # the missing one is the template's
    assert "predates ['.hparams.imitation_coeff']" in capsys.readouterr().err
    # only hyperparameters are filled: a missing state leaf is still an error
    with Checkpointer(tmp_path / "b") as ck:
        ck.save(1, _Runner(jnp.zeros(3), _OldHP(jnp.float32(0.9))))
        with pytest.raises(CheckpointError, match="could not be read"):
            ck.restore(1, {"x": jnp.zeros(3), "y": jnp.zeros(2), "hparams": {"gamma": jnp.float32(0.9)}})
