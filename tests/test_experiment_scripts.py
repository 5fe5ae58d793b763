"""The table scripts end to end in smoke mode (``--quick``: tiny sizes): the
attention analysis trains its SARNet cell, evaluates it with the paper's
protocol, writes the table outputs, then records and plots the attention."""

from __future__ import annotations

import json

import pytest

from experiments import attention


def test_attention_script_writes_table_and_analysis(tmp_path):
    summary = attention.main(["--quick", "--seeds", "2", "--out", str(tmp_path), "--no-progress"])
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["quick"] and list(results["cells"]) == ["cn6/sarnet"]
    cell = results["cells"]["cn6/sarnet"]
    assert cell["env_steps_per_seed"] == [cell["budget_env_steps"]] * 2
    assert len(cell["per_seed"]["agents/reward"]) == 2
    assert "Smoke run" in (tmp_path / "README.md").read_text()
    assert (tmp_path / "curves" / "cn6_sarnet.png").stat().st_size > 0
    # the analysis: per seed a [T, N] attention row-stochastic over the 6 agents
    assert sorted(summary["seeds"]) == ["0", "1"]
    for seed, rec in summary["seeds"].items():
        att = rec["attention"]
        assert len(att[0]) == 6 and abs(sum(att[0]) - 1.0) < 1e-4
        assert -1.0 <= rec["pearson_attention_vs_distance"] <= 1.0
        assert (tmp_path / f"attention_seed{seed}.png").exists() and (tmp_path / f"attention_seed{seed}.gif").exists()
    assert summary["training_run"]["seeds"] == [0, 1]
    text = (tmp_path / "README.md").read_text()  # the table, then the analysis
    assert text.index("| CN N=6 SARNet |") < text.index("# Attention analysis")
    assert "python -m experiments.attention --quick --seeds 2" in text
    saved = json.loads((tmp_path / "attention.json").read_text())
    assert saved["git_commit"] == summary["git_commit"]


@pytest.mark.slow  # a benchmark's smoke run (~25 s): out of the default suite's time budget
def test_ppo_shards_bench_times_every_variant_side_by_side(tmp_path):
    from experiments import bench_ppo_shards

    report = bench_ppo_shards.main(["--quick", "--repeats", "2", "--shards", "1,2", "--out", str(tmp_path)])
    rows = {r["env_shards"]: r for r in report["rows"]}
    assert sorted(rows) == [1, 2] and rows[1]["speedup_vs_first"] == 1.0
    assert all(len(r["segment_s"]) == 2 and r["segment_s_median"] > 0 for r in rows.values())
    assert rows[1]["mapped"] == "-" and rows[2]["mapped"] in ("vmap", "shard_map")
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["config"]["quick"] and saved["rows"][1]["env_shards"] == 2
    assert "| 2 |" in (tmp_path / "README.md").read_text()


def test_model_flops_counts_the_first_layer_and_the_gradient(tmp_path):
    from experiments import model_flops

    one_hot = model_flops.step_flops("rmaddpg", {"encoder_units": 8, "lstm_units": 8}, "tj6", 4)
    compact = model_flops.step_flops("rmaddpg", {"encoder_units": 8, "lstm_units": 8}, "tj6", 4, compact=True)
    # RMADDPG at widths 8 on tj6 (6 slots, 17 one-hot entries): the first layer's 17 x 8 and the
    # LSTM's 16 x 32 multiply-adds per slot are at least this much of the forward count
    assert one_hot["forward"] >= 6 * 2 * (17 * 8 + 16 * 32)
    assert 2 * one_hot["forward"] < one_hot["train"] < 4 * one_hot["forward"]
    assert compact["forward"] < one_hot["forward"]  # a gather instead of the one-hot matmul
    out = model_flops.main(["--envs", "tj6", "--num-envs", "2", "--only", "CommNet 64", "--out", str(tmp_path / "mf")])
    assert [r["model"] for r in out["rows"]] == ["CommNet 64"]
    assert "bound (env steps/s)" in (tmp_path / "mf.md").read_text()
