"""The table scripts end to end in smoke mode (``--quick``: tiny sizes): the
attention analysis trains its SARNet cell, evaluates it with the paper's
protocol, writes the table outputs, then records and plots the attention."""

from __future__ import annotations

import json
import shutil

import jax
import pytest
from PIL import Image

from experiments import attention


@pytest.mark.slow  # ~45 s alone (a CN6 SARNet training run, then GIFs): its parts stay in the default suite
# (test_evaluate.py::test_record_episode_attention, the tables' script tests below)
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
        assert (tmp_path / f"attention_seed{seed}.png").exists()
        with Image.open(tmp_path / f"attention_seed{seed}.gif") as gif:  # a smoke run draws a few steps only
            assert gif.n_frames == attention.QUICK_GIF_STEPS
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


@pytest.mark.slow  # a benchmark's smoke run (three compiles of a tiny TD3 segment): out of the default suite
def test_critic_arch_bench_times_every_layout_side_by_side(tmp_path):
    from experiments import bench_critic_arch

    report = bench_critic_arch.main(["--quick", "--cells", "cn6/sarnet", "--rounds", "2", "--out", str(tmp_path)])
    rows = report["cells"]["cn6/sarnet"]
    assert list(rows) == list(bench_critic_arch.VARIANTS) and rows["per_agent"]["time_vs_per_agent"] == 1.0
    assert all(len(r["wall_s"]) == 2 and r["gflop"] > 0 for r in rows.values())
    assert rows["shared_trunk"]["gflop"] < rows["shared_batch"]["gflop"] < rows["per_agent"]["gflop"]
    assert report["command"].endswith("--rounds 2 --out " + str(tmp_path))
    assert "| cn6/sarnet | shared_trunk |" in (tmp_path / "bench.md").read_text()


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


def test_tj_gate_probe_rows_and_report(tmp_path, monkeypatch):
    from experiments import configs, tj_gate_probe

    # every row builds the small junction's preset with its gate and gate target
    for name, (model, gate, target) in tj_gate_probe.ROWS.items():
        cfg = configs.small_tj_config(model, gate=gate).replace(gate_target=target)
        assert cfg.update == "mc_control" and cfg.num_envs == 128, name
        assert cfg.model.kwargs.get("gate", "always" if model == "ic3net" else None) == (
            gate if model == "ic3net" else None
        )
    with pytest.raises(SystemExit):
        tj_gate_probe.main(["--rows", "ic3net-mystery", "--out", str(tmp_path)])

    def fake_row(name, seeds):  # the report's plumbing, without the training
        model, gate, target = tj_gate_probe.ROWS[name]
        curve = [{"env_steps": 1.0, "comm_rate": 0.5}] if model == "ic3net" else [{"env_steps": 1.0}]
        runs = [{"seed": s, "success": 0.9, "always_gas": 0.8, "curve": curve, "wall_s": 1.0} for s in range(seeds)]
        return {"row": name, "model": model, "gate": gate, "gate_target": target, "seeds": runs}

    monkeypatch.setattr(tj_gate_probe, "run_row", fake_row)
    (tmp_path / "README.md").write_text("old\n<!-- notes below are written by hand -->\nmy notes\n")
    out = tj_gate_probe.main(["--seeds", "2", "--rows", "commnet,ic3net-learned-own", "--out", str(tmp_path)])
    assert [r["row"] for r in out["rows"]] == ["commnet", "ic3net-learned-own"]
    text = (tmp_path / "README.md").read_text()
    assert "| ic3net-learned-own | learned | own | 0.900 / 0.900 | 0.800 | 0.50 / 0.50 |" in text
    assert "| commnet | always | – | 0.900 / 0.900 | 0.800 | – / – |" in text
    assert text.endswith("my notes\n") and "old" not in text
    assert json.loads((tmp_path / "results.json").read_text())["rows"][0]["seeds"][1]["seed"] == 1


@pytest.mark.slow  # trains and restores a run: about 40 s of compiling on 2 cores
def test_tj_q_gaps_on_a_tiny_mc_control_run(tmp_path):
    import numpy as np

    import envs
    from experiments import configs, tj_q_gaps
    from sarnet_jax.runs import run

    # the junction index the script uses (dim // 2) is the one cell both easy routes share
    env, _ = envs.make("traffic_junction", **configs.SMALL_JUNCTION)
    cells, junction = np.asarray(env.route_cells), env.dim // 2
    assert (cells[0, junction] == cells[1, junction]).all()
    assert [i for i in range(cells.shape[1]) if (cells[0, i] == cells[1, i]).all()] == [junction]

    config = configs.small_tj_config("commnet").replace(num_epochs=2, epochs_per_segment=1, num_envs=8, eval_envs=8)
    run(config, tmp_path / "run", progress=False)
    tj_q_gaps.main([str(tmp_path / "run"), "--num-envs", "16", "--out", str(tmp_path / "gaps.json")])
    (row,) = json.loads((tmp_path / "gaps.json").read_text())["rows"]
    assert row["model"] == "commnet" and row["checkpoint_step"] == 2
    near = row["conflict_before_junction"]["n"] + row["no_conflict_before_junction"]["n"]
    assert 0 < near <= row["all_alive"]["n"]
    for part in ("conflict_before_junction", "no_conflict_before_junction", "all_alive"):
        if row[part]["n"]:
            assert np.isfinite(row[part]["mean_gap"]) and 0.0 <= row[part]["share_brake_preferred"] <= 1.0

    # the crash diagnostic reads the same run: greedy and behaviour policies, with action-value gaps
    from experiments import tj_crashes

    tj_crashes.main(
        [
            str(tmp_path / "run"),
            "--policies",
            "greedy",
            "behaviour",
            "gas",
            "--num-envs",
            "16",
            "--out",
            str(tmp_path / "crashes.json"),
        ]
    )
    rows = json.loads((tmp_path / "crashes.json").read_text())["rows"]
    assert [r["policy"] for r in rows] == ["greedy", "behaviour", "gas"]
    assert all(r["checkpoint_step"] == 2 and r["difficulty"] == "easy" for r in rows)
    assert np.isfinite(rows[0]["braking"]["all"]["mean_gap"]) and rows[2]["braking"]["all"]["mean_gap"] is None


def test_recorded_command_lines_quote_each_argument_so_they_rerun_as_they_ran():
    import shlex

    from sarnet_jax import rundir

    argv = ["--machine", "2-core CPU, beside one run", "--seeds", "3", "--set", 'model={"name": "tarmac"}']
    line = rundir.command_line("python -m experiments.fast", argv)
    assert line.startswith("python -m experiments.fast --machine '2-core CPU, beside one run' --seeds 3 ")
    assert shlex.split(line)[3:] == argv  # the program's own words, then the arguments unchanged
    # plain arguments read as before: the committed commands of earlier runs are unchanged
    assert rundir.command_line("python -m experiments.fast", ["--cells", "cn6/sarnet"]) == (
        "python -m experiments.fast --cells cn6/sarnet"
    )
    assert rundir.command_line("python -m x", []) == "python -m x"


@pytest.fixture(scope="module")
def quick_junction_run(tmp_path_factory):
    """A finished quick ``easy/commnet`` cell (1 seed, 2 epochs) in a results
    directory: ``(cell, results dir, run_cell's result)``."""
    from experiments import configs, tables

    cell = next(c for c in configs.cells("tj_fast", quick=True, models=("commnet",)) if c.name == "easy/commnet")
    src = tmp_path_factory.mktemp("short")
    return cell, src, tables.run_cell(cell, 1, src, progress=False)


def test_tables_extend_trains_a_cell_on_from_its_shorter_run(quick_junction_run, tmp_path):
    """``--extend``: a cell trained on from the same cell's shorter finished run
    takes that run's config at the cell's length, copies its run directory
    (checkpoints included), trains only the new segments and reports the
    whole run's training time and its length change; a run of another config,
    or one whose segment size cannot reach the budget, is refused."""
    import dataclasses

    from experiments import tables

    short, src, first = quick_junction_run
    out = tmp_path / "long"
    assert first["config"]["num_epochs"] == 2 and "length_changes" not in first
    config = short.config.replace(num_epochs=4, epochs_per_segment=2)  # what a longer budget picks
    long = dataclasses.replace(short, config=config, budget=2 * short.budget)
    ext = tables.extended_cell(long, src, out)
    assert ext.config == short.config.replace(num_epochs=4)  # the stored segment size kept
    assert (out / "runs" / "easy_commnet" / "checkpoints").is_dir()
    res = tables.run_cell(ext, 1, out, progress=False)
    assert res["length_changes"] == [{"field": "num_epochs", "from": 2, "to": 4, "at_segment": 2}]
    assert res["env_steps_per_seed"] == [2 * first["env_steps_per_seed"][0]]
    # the whole run's time on the cells' clock: the first call's (setup and compilation included) plus this one's
    assert res["train_wall_time_s"] > first["train_wall_time_s"]
    stored = json.loads((out / "runs" / "easy_commnet" / "run.json").read_text())
    assert stored["cell_wall_time_s"] == res["train_wall_time_s"]
    meta = {"table": "tj_fast", "command": "x", "git_commit": "c", "date": "d", "seeds": [0]}
    text = tables.markdown({**meta, "cells": {"easy/commnet": res}}, [ext])
    assert "`easy/commnet` was trained on from a shorter run: num_epochs 2 → 4 at segment 2" in text
    rows = (out / "runs" / "easy_commnet" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3", "4"]
    assert tables.extended_cell(long, tmp_path / "nothing", out) is long  # no shorter run: trains from scratch
    with pytest.raises(SystemExit, match="fields learning_rate differ"):
        tables.extended_cell(dataclasses.replace(long, config=config.replace(learning_rate=0.5)), src, tmp_path / "x")
    coarse = tmp_path / "coarse" / "runs" / "easy_commnet"  # a stored run at 2 epochs per segment
    coarse.mkdir(parents=True)
    (coarse / "config.json").write_text(short.config.replace(epochs_per_segment=2).to_json())
    odd = dataclasses.replace(long, config=config.replace(num_epochs=3, epochs_per_segment=3))
    with pytest.raises(SystemExit, match="epochs_per_segment=2 must divide"):
        tables.extended_cell(odd, tmp_path / "coarse", tmp_path / "y")
    with pytest.raises(SystemExit, match="holds no checkpoint"):
        tables.extended_cell(
            dataclasses.replace(long, config=config.replace(epochs_per_segment=2)), tmp_path / "coarse", tmp_path / "z"
        )


def test_tj_paper_rate_reproduces_the_table_then_evaluates_at_the_max_rate(quick_junction_run, tmp_path):
    """The re-evaluation at the curriculum's final stage is the table's own
    figure, seed for seed; the second evaluation runs at ``add_rate_max``."""
    from experiments import tj_paper_rate

    cell, src, first = quick_junction_run
    results = tmp_path / "table"  # a results directory: the run and results.json naming its protocol
    shutil.copytree(src / "runs", results / "runs")
    (results / "results.json").write_text(json.dumps({"cells": {"easy/commnet": first}}))
    res = tj_paper_rate.main([str(results), "--out", str(tmp_path / "out")])
    (run,) = res["runs"].values()
    assert run["at_final"]["per_seed"] == first["per_seed"]
    assert run["max_rate"] == pytest.approx(cell.config.env_kwargs["add_rate_max"])
    assert run["final_rate"] < run["max_rate"]  # the quick curriculum never reaches its max
    assert set(run["at_max"]["per_seed"]) == set(first["per_seed"])
    assert run["eval"] == cell.eval.to_dict()
    # always-GAS: crash-free without cars, crashing on a busy junction
    from sarnet_jax.algos.reinforce import make_trainer

    params = make_trainer(cell.config).context.env_params
    key = jax.random.key(0)
    assert tj_paper_rate.always_gas(cell.config, params.fixed_rate(0.0), key, 64) == 1.0
    assert tj_paper_rate.always_gas(cell.config, params.fixed_rate(0.5), key, 64) < 0.5
    text = (tmp_path / "out" / "README.md").read_text()
    assert "python -m experiments.tj_paper_rate" in text and "`table/easy_commnet`" in text
    # a second call adds its runs to the same output, keeping the first call's and the notes written by hand
    readme = tmp_path / "out" / "README.md"
    readme.write_text(readme.read_text() + "A note by hand.\n")
    again = tmp_path / "again"
    shutil.copytree(results, again)
    both = tj_paper_rate.main([str(again), "--out", str(tmp_path / "out")])
    assert list(both["runs"]) == ["table/easy_commnet", "again/easy_commnet"] and len(both["parts"]) == 2
    assert both["runs"]["again/easy_commnet"]["at_max"] == run["at_max"]
    text = readme.read_text()
    assert text.endswith("A note by hand.\n") and "`again/easy_commnet`" in text.split("A note by hand.")[0]
    with pytest.raises(SystemExit, match="no run with a checkpoint"):
        tj_paper_rate.main([str(results), "--cells", "nothing", "--out", str(tmp_path / "x")])
