"""Checkpointer (round trip, typed keys, corrupt fallback) and the host loop
(CSV log, resume, NaN guard)."""

from __future__ import annotations

import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _checkpoint_toy import Toy
from _checkpoint_toy import fresh as fresh_toy

from sarnet_jax.training import (
    Checkpointer,
    CheckpointError,
    NonFiniteMetricError,
    resume,
    run,
)


def fresh() -> Toy:
    return fresh_toy(3)


@jax.jit
def toy_segment(state: Toy):
    key, sub = jax.random.split(state.key)
    x = state.x + jax.random.normal(sub, (3,))
    new = Toy(x, key, state.count + 1)
    return new, {"loss": jnp.sum(x**2), "stats": {"mean": jnp.mean(x)}}


def test_round_trip_with_typed_key_and_config(tmp_path):
    state, _ = toy_segment(fresh())
    with Checkpointer(tmp_path / "ck") as ck:
        ck.save(1, state, {"lr": 1e-3})
        step, restored, config = ck.restore_latest(fresh())
    assert step == 1 and config == {"lr": 1e-3}
    np.testing.assert_array_equal(restored.x, state.x)
    np.testing.assert_array_equal(jax.random.key_data(restored.key), jax.random.key_data(state.key))
    assert restored.count.dtype == jnp.int32


def test_template_mismatch_is_a_clear_error(tmp_path):
    with Checkpointer(tmp_path) as ck:
        ck.save(1, fresh())
        bad = Toy(jnp.zeros(4), jax.random.key(0), jnp.int32(0))
        with pytest.raises(CheckpointError, match=r"leaf .*x.* template expects float32\[4\]"):
            ck.restore(1, bad)


def test_corrupt_latest_falls_back_to_previous(tmp_path, capsys):
    s1, _ = toy_segment(fresh())
    s2, _ = toy_segment(s1)
    with Checkpointer(tmp_path) as ck:
        ck.save(1, s1)
        ck.save(2, s2)
    # Corrupt every data file of checkpoint 2's state item.
    for f in (tmp_path / "2" / "state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    with Checkpointer(tmp_path) as ck:
        step, restored, _ = ck.restore_latest(fresh())
        assert ck.skipped == [2]
    assert step == 1
    np.testing.assert_array_equal(restored.x, s1.x)
    warning = capsys.readouterr().err.splitlines()
    assert len(warning) == 1 and warning[0].startswith("warning: checkpoint 2 in ")
    assert warning[0].endswith("; using checkpoint 1")
    assert (tmp_path / "2").is_dir()  # restore_latest alone (e.g. eval) renames nothing


def test_no_readable_checkpoint_raises(tmp_path):
    with Checkpointer(tmp_path) as ck:
        ck.save(1, fresh())
    for f in (tmp_path / "1" / "state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    with Checkpointer(tmp_path) as ck:
        with pytest.raises(CheckpointError, match=r"no readable checkpoint .*tried steps \[1\]") as info:
            ck.restore_latest(fresh(), set_aside=True)
    assert "\n" not in str(info.value)
    assert (tmp_path / "1").is_dir()  # nothing to fall back to: nothing is set aside


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_killed_run_resumes_exactly(tmp_path):
    full = run(toy_segment, fresh(), 5, progress=False)

    class Killed(Exception):
        pass

    def kill_after_3(segment, row, state):
        if segment == 3:
            raise Killed

    ck = Checkpointer(tmp_path / "ck")
    log = tmp_path / "log.csv"
    with pytest.raises(Killed):
        run(
            toy_segment,
            fresh(),
            5,
            checkpointer=ck,
            checkpoint_every=2,
            csv_path=log,
            progress=False,
            on_segment=kill_after_3,
        )
    assert ck.latest_step() == 2
    assert len(_rows(log)) == 3  # segment 3 was logged but not checkpointed
    start, state = resume(ck, fresh())
    assert start == 2
    rest = run(toy_segment, state, 5, start_segment=start, checkpointer=ck, csv_path=log, progress=False)
    assert [r["segment"] for r in rest.history] == [3, 4, 5]
    for a, b in zip(full.history[2:], rest.history):
        assert a == b  # bitwise identical metrics
    rows = _rows(log)
    assert [int(r["segment"]) for r in rows] == [1, 2, 3, 4, 5]
    assert float(rows[-1]["loss"]) == full.history[-1]["loss"]
    # the CSV's wall clock runs on across the resume (the history has none: it equals the uninterrupted run's)
    walls = [float(r["wall_s"]) for r in rows]
    assert walls == sorted(walls) and walls[0] >= 0.0 and "wall_s" not in rest.history[0]
    # and so does the process's peak memory (a high-water mark: it never falls)
    peaks = [float(r["peak_rss_gib"]) for r in rows]
    assert peaks == sorted(peaks) and peaks[0] > 0.0 and "peak_rss_gib" not in rest.history[0]
    assert ck.latest_step() == 5
    ck.close()


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path):
    @jax.jit
    def poisoned(state: Toy):
        new, metrics = toy_segment(state)
        loss = jnp.where(new.count >= 3, jnp.nan, metrics["loss"])
        return new, {**metrics, "loss": loss}

    ck = Checkpointer(tmp_path)
    with pytest.raises(NonFiniteMetricError, match=r"segment 3: loss=nan"):
        run(poisoned, fresh(), 6, checkpointer=ck, progress=False)
    assert ck.latest_step() == 2
    step, state, _ = ck.restore_latest(fresh())
    assert int(state.count) == 2
    ck.close()


def _tb_events(log_dir):
    """(step, tag, value) of every scalar and the steps of purge (START) markers
    in a tensorboardX event directory, read with tensorboardX's own protos."""
    import struct

    from tensorboardX.proto import event_pb2

    scalars, starts = [], []
    for path in sorted(log_dir.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        pos = 0
        while pos < len(data):  # TFRecord: u64 length, u32 crc, payload, u32 crc
            (n,) = struct.unpack("<Q", data[pos : pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + n])
            pos += 16 + n
            for v in event.summary.value:
                scalars.append((event.step, v.tag, v.simple_value))
            if event.HasField("session_log") and event.session_log.status == event.session_log.START:
                starts.append(event.step)
    return scalars, starts


def test_tensorboard_scalars_mirror_the_csv_and_mark_the_resume(tmp_path):
    pytest.importorskip("tensorboardX")
    ck = Checkpointer(tmp_path / "ck")
    log = tmp_path / "log.csv"
    first = run(toy_segment, fresh(), 2, checkpointer=ck, csv_path=log, progress=False)
    scalars, starts = _tb_events(tmp_path / "tb")
    assert [(s, t) for s, t, _ in scalars if t == "loss"] == [(1, "loss"), (2, "loss")]
    np.testing.assert_allclose([v for _, t, v in scalars if t == "loss"], [r["loss"] for r in first.history], rtol=1e-6)
    assert starts == []
    start, state = resume(ck, fresh())
    run(toy_segment, state, 4, start_segment=start, checkpointer=ck, csv_path=log, progress=False)
    scalars, starts = _tb_events(tmp_path / "tb")
    # the resumed writer purges steps after the checkpoint (TensorBoard drops them on read)
    assert starts == [start + 1]
    assert sorted(s for s, t, _ in scalars if t == "loss") == [1, 2, 3, 4]
    ck.close()
