"""The environment benchmark script runs end to end on a tiny config and
validates its configuration."""

from __future__ import annotations

import pytest

from experiments.bench_envs import BenchConfig, markdown, run_bench


def test_bench_config_validation():
    with pytest.raises(ValueError, match="'no_such_env' is not registered"):
        BenchConfig(envs=(("no_such_env", ()),))
    with pytest.raises(ValueError, match="batch_sizes"):
        BenchConfig(batch_sizes=(0,))


def test_bench_tiny_run_and_table():
    cfg = BenchConfig(
        envs=(("simple_spread", ()),), batch_sizes=(2,), steps=3, min_time=1e-3, min_reps=1, jaxmarl=False, mpe2=False
    )
    result = run_bench(cfg, log=lambda *_: None)
    (row,) = result["rows"]
    r = row["simple_spread"]
    assert r["env_steps"] == r["calls"] * 2 * 3 and r["env_steps_per_s"] > 0
    table = markdown(result)
    assert "| 2 |" in table and "simple_spread" in table
