"""Sharding of sweeps over devices.

The multi-device checks run in a subprocess started with
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (the flag must be set
before jax is imported, and ``conftest.py`` has imported it here already).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import _xla_opt
import numpy as np
import pytest

from sarnet_jax import sharding

TESTS = Path(__file__).resolve().parent

# 5 points × 3 seeds = 15 runs on 4 devices: one call of 16 groups (1 padded);
# with max_parallel=1, four calls of 4 groups (the last padded).
_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    assert jax.device_count() == 4, jax.devices()
    import sarnet_jax
    from _sweep_toy import ToyConfig

    space = {"lr": [0.02, 0.05, 0.1, 0.2, 0.3]}
    run = lambda **kw: sarnet_jax.sweep.sweep(ToyConfig(), space, [0, 1, 2], metric="loss", mode="min", **kw)
    single = run(devices=jax.devices()[:1])
    sharded = run()
    split = run(max_parallel=1)
    out = {}
    for name, r in (("single", single), ("sharded", sharded), ("split", split)):
        out[name] = {
            "loss": r.metrics["loss"].tolist(),
            "w_err": r.metrics["w_err"].tolist(),
            "devices": r.timing["devices"],
            "calls": r.plan.num_calls,
            "groups_per_call": r.plan.groups_per_call,
            "padding": r.plan.padding,
            "order": r.order,
        }
    print("RESULT" + json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def four_devices():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), str(TESTS.parent), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=600, cwd=TESTS.parent
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = next(line for line in proc.stdout.splitlines() if line.startswith("RESULT"))
    return json.loads(line[len("RESULT") :])


def test_sharded_sweep_equals_unsharded(four_devices):
    single, sharded = four_devices["single"], four_devices["sharded"]
    assert len(single["devices"]) == 1 and len(sharded["devices"]) == 4
    assert (sharded["calls"], sharded["groups_per_call"], sharded["padding"]) == (1, 16, 1)
    for name in ("loss", "w_err"):
        np.testing.assert_allclose(sharded[name], single[name], rtol=1e-6, atol=1e-7)
        assert np.shape(sharded[name]) == (5, 3, 3)
    assert sharded["order"] == single["order"]


def test_sweep_larger_than_one_device_share_is_split(four_devices):
    split, single = four_devices["split"], four_devices["single"]
    assert (split["calls"], split["groups_per_call"], split["padding"]) == (4, 4, 1)
    for name in ("loss", "w_err"):
        np.testing.assert_allclose(split[name], single[name], rtol=1e-6, atol=1e-7)


# ------------------------------------------------------------- in-process
def test_pad_to_multiple_repeats_the_last_row():
    tree = {"a": np.arange(5), "b": np.arange(10).reshape(5, 2)}
    padded, n = sharding.pad_to_multiple(tree, 4)
    assert n == 5
    np.testing.assert_array_equal(padded["a"], [0, 1, 2, 3, 4, 4, 4, 4])
    np.testing.assert_array_equal(padded["b"][5:], [[8, 9]] * 3)
    same, n = sharding.pad_to_multiple(tree, 5)
    assert same is tree and n == 5
    with pytest.raises(ValueError, match="leading axes differ"):
        sharding.pad_to_multiple({"a": np.zeros(2), "b": np.zeros(3)}, 2)


def test_put_global_and_gather_round_trip():
    import jax

    mesh = sharding.run_mesh()
    rows = 3 * jax.device_count()  # any device count divides it
    x = {"k": np.arange(rows, dtype=np.float32).reshape(rows, 1)}
    put = sharding.put_global(x, sharding.run_sharding(mesh))
    assert put["k"].sharding.spec == jax.sharding.PartitionSpec(sharding.RUN_AXIS)
    np.testing.assert_array_equal(sharding.gather(put)["k"], x["k"])


def test_initialize_is_a_noop_without_a_launch(monkeypatch):
    for name in ("SARNET_COORDINATOR", "SARNET_NUM_PROCESSES", "SARNET_PROCESS_ID"):
        monkeypatch.delenv(name, raising=False)
    assert sharding.initialize() is False
    monkeypatch.setenv("SARNET_COORDINATOR", "10.0.0.1:1234")
    with pytest.raises(ValueError, match=r"missing \['num_processes', 'process_id'\]"):
        sharding.initialize()
    monkeypatch.setenv("SARNET_NUM_PROCESSES", "two")
    with pytest.raises(ValueError, match="SARNET_NUM_PROCESSES must be an int"):
        sharding.initialize()


def test_memory_budget_is_positive():
    import jax

    assert sharding.device_memory_budget(jax.devices()[0]) > 0
    with pytest.raises(ValueError, match="fraction"):
        sharding.device_memory_budget(jax.devices()[0], fraction=0.0)


# ------------------------------------------- seeds of one run over the CPU cores
# A fresh process without XLA_FLAGS: use_cpu_cores() makes JAX show 3 CPU
# devices; runs.train splits the seed axis over as many as divide it evenly
# (3 seeds over 3, 2 seeds stay on one), and an interrupted run resumes onto
# the same layout and reproduces the uninterrupted one.
_SEEDS_SCRIPT = textwrap.dedent(
    """
    import csv, json, sys
    from sarnet_jax import sharding
    assert sharding.use_cpu_cores() == 3
    import jax
    assert jax.device_count() == 3, jax.devices()
    assert sharding.use_cpu_cores() is None  # initialised now: a no-op
    from sarnet_jax import runs
    from sarnet_jax.algos.reinforce import sarnet_preset
    from sarnet_jax.algos.td3.config import TeamModel

    cfg = sarnet_preset(
        env="traffic_junction",
        env_kwargs=dict(difficulty="easy", num_cars=2, dim=4, max_steps=4, add_rate_min=0.3, add_rate_max=0.3),
        model=TeamModel("commnet", {"encoder_units": 8, "lstm_units": 8}),
        num_envs=2, episodes_per_update=2, updates_per_epoch=1, num_epochs=4, detach_gap=2, eval_envs=0,
    )
    out = sys.argv[1]
    layout = {n: runs.seed_devices(n) for n in (1, 2, 3, 6)}
    whole = runs.train(cfg, out + "/whole", seeds=(0, 1, 2), progress=False)
    part = runs.train(cfg, out + "/part", seeds=(0, 1, 2), num_segments=2, progress=False)
    part = runs.train(cfg, out + "/part", seeds=(0, 1, 2), progress=False)
    state = whole.result.runner_state
    rows = lambda d: [r for r in csv.DictReader(open(d + "/metrics.csv"))]
    print("RESULT" + json.dumps({
        "layout": layout,
        "state_devices": len(jax.tree.leaves(state)[0].sharding.device_set),
        "whole": rows(out + "/whole"), "part": rows(out + "/part"),
    }))
    """
)


def test_seeds_of_a_run_are_split_over_the_cpu_cores(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", sharding.ENV_CPU_DEVICES)}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=os.pathsep.join([str(TESTS.parent), env.get("PYTHONPATH", "")]))
    env[sharding.ENV_CPU_DEVICES] = "3"
    env["XLA_FLAGS"] = _xla_opt.with_flag("")  # no device count: use_cpu_cores() must add it
    proc = subprocess.run(
        [sys.executable, "-c", _SEEDS_SCRIPT, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=TESTS.parent,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("RESULT"))[len("RESULT") :])
    assert out["layout"] == {"1": 1, "2": 1, "3": 3, "6": 3}
    assert out["state_devices"] == 3
    drop = ("wall_s", "time_s", "steps_per_s", "peak_rss")  # timings and memory
    clean = lambda rows: [{k: v for k, v in r.items() if not any(d in k for d in drop)} for r in rows]
    whole, part = clean(out["whole"]), clean(out["part"])
    assert len(whole) == 4 and len(part) == 4
    for w, p in zip(whole, part):
        assert {k: (w[k], p.get(k)) for k in w if w[k] != p.get(k)} == {}


def test_use_cpu_cores_leaves_an_initialised_or_configured_jax_alone(monkeypatch):
    import jax

    jax.devices()  # initialised in this process
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert sharding.use_cpu_cores(4) is None and "XLA_FLAGS" not in os.environ
    monkeypatch.setattr(sharding, "_backends_initialized", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert sharding.use_cpu_cores(4) is None  # the user's count stands
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert sharding.use_cpu_cores(1) is None  # one device: nothing to split over
    monkeypatch.setenv(sharding.ENV_CPU_DEVICES, "5")
    assert sharding.use_cpu_cores() == 5
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false --xla_force_host_platform_device_count=5"
    monkeypatch.setenv(sharding.ENV_CPU_DEVICES, "five")
    monkeypatch.setenv("XLA_FLAGS", "")
    with pytest.raises(ValueError, match="SARNET_CPU_DEVICES must be an int"):
        sharding.use_cpu_cores()
