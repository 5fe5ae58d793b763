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
    run = lambda **kw: sarnet_jax.sweep(ToyConfig(), space, [0, 1, 2], metric="loss", mode="min", **kw)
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
    return json.loads(line[len("RESULT"):])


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
