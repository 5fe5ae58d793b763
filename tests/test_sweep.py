"""Sweeps: spaces, planning, chunking, equality with individual runs, output.

The machinery is tested on the tiny toy trainer of ``_sweep_toy`` (compiles in
about a second); ``test_td3_swept_point_equals_individual_run`` (slow) checks
the same equality on a tiny real TD3 configuration.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import jax
import numpy as np
import pytest
from _sweep_toy import HParams, ToyConfig, make_trainer

import sarnet_jax
from sarnet_jax import sweep as sweep_mod
from sarnet_jax.sweep import (
    Choice,
    Grid,
    LogUniform,
    Random,
    Uniform,
    make_plan,
    parse_space_arg,
    space_points,
)
from sarnet_jax.training.config import ConfigError

CONFIG = ToyConfig()
SPACE = {"lr": [0.02, 0.1, 0.05], "momentum": [0.0, 0.5]}
SEEDS = [0, 3, 5]  # not 0..n-1: the key of seed s must be jax.random.key(s)


def individual_run(config: ToyConfig, seed: int) -> dict[str, np.ndarray]:
    """The run a sweep point must reproduce, outside any sweep."""
    _, metrics = _train_jit(jax.random.key(seed), HParams.from_config(config))
    return jax.tree.map(np.asarray, metrics)


_train_jit = jax.jit(lambda key, hp: make_trainer(CONFIG).train(key, hp))


@pytest.fixture(scope="module")
def full():
    return sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="loss", mode="min", last=2)


# ------------------------------------------------------------------ spaces
def test_grid_points_are_the_product_in_field_order():
    points = space_points(Grid(SPACE))
    assert points == [{"lr": a, "momentum": b} for a, b in itertools.product(SPACE["lr"], SPACE["momentum"])]
    assert space_points(SPACE) == points  # a plain mapping is a grid
    explicit = [{"lr": 0.1, "momentum": 0.2}, {"lr": 0.3, "momentum": 0.0}]
    assert space_points(explicit) == explicit


def test_random_space_is_reproducible_and_in_bounds():
    space = Random(
        {"lr": LogUniform(1e-4, 1e-1), "noise": Uniform(0.0, 0.5), "momentum": Choice((0.0, 0.9))}, 64, seed=3
    )
    points = space.points()
    assert points == space.points() and len(points) == 64
    assert points != Random(space.distributions, 64, seed=4).points()
    lrs = np.array([p["lr"] for p in points])
    assert np.all((lrs >= 1e-4) & (lrs <= 1e-1))
    # log-uniform: about as many points per decade
    decades = np.histogram(np.log10(lrs), bins=[-4, -3, -2, -1])[0]
    assert decades.min() >= 10
    assert all(0.0 <= p["noise"] <= 0.5 for p in points)
    assert {p["momentum"] for p in points} == {0.0, 0.9}


def test_parse_space_arg():
    assert parse_space_arg("lr=1e-3,3e-4") == ("lr", [1e-3, 3e-4])
    assert parse_space_arg("gamma=uniform:0.9:0.99") == ("gamma", Uniform(0.9, 0.99))
    assert parse_space_arg("lr=loguniform:1e-4:1e-2") == ("lr", LogUniform(1e-4, 1e-2))
    assert parse_space_arg("tau=choice:0.01,0.05") == ("tau", Choice((0.01, 0.05)))
    # a JSON array holds values with commas of their own (mappings)
    assert parse_space_arg('env_kwargs=[{"num_agents": 3}, {"num_agents": 6}]') == (
        "env_kwargs",
        [{"num_agents": 3}, {"num_agents": 6}],
    )
    with pytest.raises(ValueError, match="must be a JSON array"):
        parse_space_arg("env_kwargs=[{1}]")
    with pytest.raises(ValueError, match="empty"):
        parse_space_arg("x=[]")
    with pytest.raises(ValueError, match="name=values"):
        parse_space_arg("lr")
    with pytest.raises(ValueError, match="low:high"):
        parse_space_arg("lr=uniform:1")
    with pytest.raises(ValueError, match="low must be > 0"):
        LogUniform(0.0, 1.0)


def test_bad_points_are_rejected_naming_the_field():
    with pytest.raises(
        ConfigError, match=r"static values \{'batch': 0\} \(points \[1\]\) are invalid: ToyConfig\.batch"
    ):
        sarnet_jax.sweep.sweep(CONFIG, {"batch": [4, 0]}, 1, metric="loss")
    with pytest.raises(ConfigError, match="has no field 'learning_rate'"):
        sarnet_jax.sweep.sweep(CONFIG, {"learning_rate": [0.1]}, 1, metric="loss")
    with pytest.raises(ConfigError, match=r"point 1 \{'lr': -0\.1\} is invalid: ToyConfig\.lr"):
        sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.1, -0.1]}, 1, metric="loss")
    with pytest.raises(ValueError, match="seeds must be distinct"):
        sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.1]}, [1, 1], metric="loss")
    with pytest.raises(ValueError, match="mode must be"):
        sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.1]}, 1, metric="loss", mode="best")


# ---------------------------------------------------------------- planning
@pytest.mark.parametrize("capacity", [None, 1, 2, 3, 5, 8])
def test_plan_covers_every_run_once_within_capacity(capacity):
    for points, seeds, devices in itertools.product(range(1, 6), range(1, 7), (1, 2, 3, 4)):
        plan = make_plan(points, seeds, devices, capacity)
        assert seeds % plan.seeds_per_group == 0
        assert plan.groups_per_call % devices == 0
        if capacity is not None:
            assert plan.runs_per_device <= max(capacity, 1)
        runs = [
            (p, s0 + j)
            for p, s0 in (plan.group(g) for g in range(plan.num_groups))
            for j in range(plan.seeds_per_group)
        ]
        assert sorted(runs) == [(p, s) for p in range(points) for s in range(seeds)]
        assert plan.num_calls * plan.groups_per_call == plan.num_groups + plan.padding
        # fewest calls possible at this capacity
        per_call = devices * (math.inf if capacity is None else capacity)
        assert plan.num_calls == max(1, math.ceil(points * seeds / per_call))


def test_plan_spreads_seeds_over_devices_when_points_are_few():
    plan = make_plan(1, 16, 4)
    assert (plan.num_calls, plan.runs_per_device, plan.padding) == (1, 4, 0)
    plan = make_plan(3, 4, 4)  # 12 runs on 4 devices: 3 each, no padding
    assert (plan.num_calls, plan.runs_per_device, plan.padding) == (1, 3, 0)


# ----------------------------------------------------------------- running
def test_swept_point_equals_individual_run(full):
    assert full.metrics["loss"].shape == (6, 3, CONFIG.num_segments)
    for p, s in [(0, 0), (4, 2), (5, 1)]:
        alone = individual_run(full.configs[p], SEEDS[s])
        alone["stats/w_norm"] = alone.pop("stats")["w_norm"]  # the sweep flattens nested metrics
        for name, value in alone.items():
            np.testing.assert_allclose(full.metrics[name][p, s], value, rtol=1e-6, atol=1e-7, err_msg=name)
    # points really differ (hyperparameters reached the trainer)
    assert not np.allclose(full.metrics["loss"][0], full.metrics["loss"][1])


def test_segmented_and_one_call_runs_agree(full, capsys):
    # the default runs the toy segment by segment (it has init/train_segment); one call is the other path
    assert sweep_mod.execute.segment_api(make_trainer(CONFIG), CONFIG) == CONFIG.num_segments
    one_call = sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="loss", mode="min", last=2, segmented=False)
    for name in full.metrics:
        assert one_call.metrics[name].shape == full.metrics[name].shape
        np.testing.assert_allclose(one_call.metrics[name], full.metrics[name], rtol=1e-6, atol=1e-7, err_msg=name)
    assert one_call.order == full.order
    sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.1]}, 1, metric="loss", verbose=True)
    err = capsys.readouterr().err
    assert [line for line in err.splitlines() if "segment" in line][-1].startswith("sweep: call 1/1, segment 3, ")


def test_segmented_needs_the_segment_interface():
    class WholeRunOnly:  # a trainer of a user's own with train() alone
        def __init__(self, config):
            self.inner = make_trainer(config)

        def train(self, key, hparams=None):
            return self.inner.train(key, hparams)

    assert sweep_mod.execute.segment_api(WholeRunOnly(CONFIG), CONFIG) is None
    with pytest.raises(ValueError, match="segmented=True needs a trainer with init/train_segment"):
        sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.1]}, 1, metric="loss", make_trainer=WholeRunOnly, segmented=True)
    alone = sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.1]}, [3], metric="loss", make_trainer=WholeRunOnly)
    reference = individual_run(CONFIG.replace(lr=0.1), 3)["loss"]
    np.testing.assert_allclose(alone.metrics["loss"][0, 0], reference, rtol=1e-6)


def test_a_killed_segmented_sweep_keeps_its_segments(tmp_path, monkeypatch):
    from sarnet_jax.rundir import read_metrics

    class Killed(Exception):  # stands for the kill (an OOM, a ^C) between two segments
        pass

    progress_cls = sweep_mod.execute._Progress
    original = progress_cls.update
    calls = []

    def update_then_kill(self, *args, **kwargs):
        original(self, *args, **kwargs)
        calls.append(1)
        if len(calls) == 5:  # call 2 (one run per call), after its second segment
            raise Killed

    monkeypatch.setattr(progress_cls, "update", update_then_kill)
    with pytest.raises(Killed):
        sarnet_jax.sweep.sweep(
            CONFIG, {"lr": [0.02, 0.1]}, [0], metric="loss", max_parallel=1, devices=jax.devices()[:1], out_dir=tmp_path
        )
    progress = json.loads((tmp_path / "progress.json").read_text())
    assert progress["call"] == 2 and progress["calls"] == 2 and progress["segments_done_in_call"] == 2
    curves = {r["point"]: r["curve"] for r in progress["runs"]}
    assert sorted(curves) == [0, 1] and len(curves[0]) == 3 and len(curves[1]) == 2
    for point, segments in ((0, 3), (1, 2)):
        rows = read_metrics(tmp_path / "runs" / f"point_{point}")
        reference = individual_run(CONFIG.replace(lr=[0.02, 0.1][point]), 0)["loss"][:segments]
        np.testing.assert_allclose([r["loss[0]"] for r in rows], reference, rtol=1e-6)
    assert not (tmp_path / "sweep.json").exists()
    # run to the end, the full result replaces the record of progress
    monkeypatch.setattr(progress_cls, "update", original)
    sarnet_jax.sweep.sweep(CONFIG, {"lr": [0.02, 0.1]}, [0], metric="loss", out_dir=tmp_path)
    assert (tmp_path / "sweep.json").exists() and not (tmp_path / "progress.json").exists()
    assert len(read_metrics(tmp_path / "runs" / "point_1")) == CONFIG.num_segments


def test_ranking_and_scores(full):
    tail = full.metrics["loss"][:, :, -2:].mean(-1)
    np.testing.assert_allclose(full.scores, tail)
    means = [row["mean"] for row in full.rows()]
    assert means == sorted(means)  # mode="min": best (lowest) first
    assert full.best[0] == full.points[int(np.argmin(tail.mean(1)))]


def test_max_parallel_splits_into_calls_with_equal_results(full):
    # any device count (the suite also runs with 2, 4 and 8 forced host devices):
    # a cap small enough that the 18 runs need several calls of the same program
    devices = jax.device_count()
    cap = 4 if 4 * devices < 18 else 1
    chunked = sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="loss", mode="min", last=2, max_parallel=cap)
    assert chunked.plan.num_devices == devices and chunked.plan.runs_per_device <= cap
    assert chunked.plan.num_calls == math.ceil(6 * 3 / (cap * devices)) > 1
    for name in full.metrics:
        np.testing.assert_allclose(chunked.metrics[name], full.metrics[name], rtol=1e-6, atol=1e-7)
    assert chunked.order == full.order


def test_memory_budget_triggers_chunking(full, capsys):
    needed = full.timing["memory_per_device_bytes"]
    assert needed is not None and needed > 0
    assert full.plan.num_calls == 1 and full.plan.runs_per_device > 1
    # A program's memory is a fixed part (code, constants) plus a part per run,
    # so the smallest program (one run per device) is measured, not assumed.
    one = sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="loss", mode="min", last=2, max_parallel=1)
    floor = one.timing["memory_per_device_bytes"]
    assert floor < needed
    budget = (floor + needed) // 2  # fits one run per device, not all of them
    small = sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="loss", mode="min", last=2, memory_budget=budget)
    assert small.plan.num_calls > 1 and small.plan.runs_per_device < full.plan.runs_per_device
    assert small.timing["memory_per_device_bytes"] <= budget
    assert small.timing["memory_budget_bytes"] == budget
    np.testing.assert_allclose(small.metrics["loss"], full.metrics["loss"], rtol=1e-6, atol=1e-7)
    assert "over the budget" not in capsys.readouterr().err
    # below the one-run floor it still runs (one run per device) and says so in real units
    tiny = sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="loss", mode="min", last=2, memory_budget=floor // 2)
    assert tiny.plan.runs_per_device == 1
    err = capsys.readouterr().err
    assert f"needs {sweep_mod.format_bytes(floor)}, over the budget {sweep_mod.format_bytes(floor // 2)}" in err
    assert "0.00 MiB" not in err
    np.testing.assert_allclose(tiny.metrics["loss"], full.metrics["loss"], rtol=1e-6, atol=1e-7)


def test_format_bytes_picks_a_readable_unit():
    fmt = sweep_mod.format_bytes
    assert [fmt(0), fmt(512), fmt(6328), fmt(3 * 2**20), fmt(1.5 * 2**30)] == [
        "0 B",
        "512 B",
        "6.18 KiB",
        "3 MiB",
        "1.5 GiB",
    ]


def test_unknown_metric_fails_before_running(full):
    with pytest.raises(
        ValueError,
        match=r"metric 'return' is not among the trainer's metrics "
        r"\['loss', 'stats/w_norm', 'w_err'\]",
    ):
        sarnet_jax.sweep.sweep(CONFIG, SPACE, SEEDS, metric="return")


def test_write_json_markdown_and_reproducible_configs(full, tmp_path):
    full.write(tmp_path)
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["metric"] == "loss" and data["seeds"] == SEEDS
    assert data["timing"]["peak_rss_gib"] > 0.0  # the process's real memory, next to the plan's estimate
    ranking = data["ranking"]
    assert [r["point"] for r in ranking] == full.order
    top = ranking[0]
    assert set(top["per_seed"]) == {"0", "3", "5"}
    assert top["per_seed"]["3"] == pytest.approx(full.scores[top["point"], 1])
    assert len(top["curve"]["5"]) == CONFIG.num_segments
    assert ToyConfig.from_dict(top["config"]) == full.configs[top["point"]]
    for p, cfg in enumerate(full.configs):
        assert ToyConfig.from_json((tmp_path / "configs" / f"point_{p}.json").read_text()) == cfg
    md = (tmp_path / "sweep.md").read_text()
    assert "| rank | point | lr | momentum | mean | std | seed 0 | seed 3 | seed 5 |" in md
    assert md.count("\n| ") == 1 + len(full.points)
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "curves.png" in md
    assert "env_steps" not in top  # the toy trainer reports no env steps: the curves run over segments
    # every run's per-segment metrics, in a run directory's metrics.csv format (seed i of SEEDS as [i])
    from sarnet_jax.rundir import read_metrics

    p = ranking[-1]["point"]
    rows = read_metrics(tmp_path / "runs" / f"point_{p}")
    assert [r["segment"] for r in rows] == [1.0, 2.0, 3.0]
    for i in range(len(SEEDS)):
        np.testing.assert_allclose([r[f"loss[{i}]"] for r in rows], full.metrics["loss"][p, i], rtol=1e-6)
    assert {k.split("[")[0] for k in rows[0]} == {"segment", *full.metrics}
    assert all((tmp_path / "runs" / f"point_{q}" / "metrics.csv").exists() for q in range(len(full.points)))
    assert "runs/point_<p>/metrics.csv" in md


def test_curves_use_the_env_steps_curve_and_redraw_from_sweep_json(full, tmp_path):
    from sarnet_jax.sweep import plot as plot_mod

    steps = np.broadcast_to(np.arange(1, CONFIG.num_segments + 1) * 100.0, full.metrics["loss"].shape)
    with_steps = dataclasses.replace(full, metrics={**full.metrics, "env_steps": steps})
    data = with_steps.to_dict()
    assert data["ranking"][0]["env_steps"]["3"] == [100.0 * (i + 1) for i in range(CONFIG.num_segments)]
    (tmp_path / "sweep.json").write_text(json.dumps(data))
    assert plot_mod.main([str(tmp_path)]) == 0  # the command that redraws an older sweep's curves
    assert (tmp_path / "curves.png").stat().st_size > 0
    scalar = dict(data, ranking=[dict(r, curve={"0": 1.0}) for r in data["ranking"]])
    with pytest.raises(ValueError, match="no per-segment curve"):
        plot_mod.plot_sweep(scalar, tmp_path / "x.png")
    with pytest.raises(SystemExit, match="sweep.json does not exist"):
        plot_mod.main([str(tmp_path / "missing")])


def test_cli_main(tmp_path, capsys):
    argv = [
        "--algo",
        "_sweep_toy:ToyConfig",
        "--set",
        "num_segments=2",
        "--grid",
        "lr=0.05,0.1",
        "--seeds",
        "2",
        "--metric",
        "loss",
        "--mode",
        "min",
        "--out",
        str(tmp_path),
    ]
    assert sweep_mod.main(argv) == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert [r["values"]["lr"] for r in data["ranking"]] == [0.1, 0.05]  # larger lr converges faster here
    assert data["ranking"][0]["config"]["num_segments"] == 2
    assert "sweep.json" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        sweep_mod.main(argv[:4] + ["--seeds", "2", "--metric", "loss", "--out", str(tmp_path)])  # no space


def test_add_cli_registers_a_sweep_subcommand():
    import argparse

    parser = argparse.ArgumentParser(prog="sarnet-jax")
    sweep_mod.add_cli(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["sweep", "--grid", "actor_lr=1e-3,3e-4", "--seeds", "0,2", "--metric", "return/agents", "--out", "runs/x"]
    )
    assert args.command == "sweep" and callable(args.func)
    assert sweep_mod.build_space(args) == Grid({"actor_lr": [1e-3, 3e-4]})
    # a nested config field's values are built as the config holds them (a TeamModel, not a dict)
    from sarnet_jax.algos.td3 import TD3Config, TeamModel

    prey = '{"prey": {"name": "commnet", "kwargs": {"foreign_senders": true}}}'
    args = parser.parse_args(["sweep", "--grid", f"team_models=[{prey}, {{}}]", "--metric", "m", "--out", "x"])
    space = sweep_mod.build_space(args, TD3Config)
    assert space == Grid({"team_models": [{"prey": TeamModel("commnet", {"foreign_senders": True})}, {}]})
    raw = sweep_mod.build_space(args).values["team_models"][0]["prey"]
    assert raw == {"name": "commnet", "kwargs": {"foreign_senders": True}}
    args = parser.parse_args(
        [
            "sweep",
            "--random",
            "actor_lr=loguniform:1e-4:1e-2",
            "--random",
            "tau=0.01,0.05",
            "--num-points",
            "3",
            "--metric",
            "m",
            "--out",
            "x",
        ]
    )
    space = sweep_mod.build_space(args)
    assert space == Random({"actor_lr": LogUniform(1e-4, 1e-2), "tau": Choice((0.01, 0.05))}, 3, 0)


# -------------------------------------------------------------------- TD3
@pytest.mark.slow
def test_td3_swept_point_equals_individual_run():
    from sarnet_jax.algos.td3 import HParams as TD3HParams
    from sarnet_jax.algos.td3 import TD3Config, TeamModel
    from sarnet_jax.algos.td3 import make_trainer as make_td3

    config = TD3Config(
        env="cooperative_navigation",
        env_kwargs={"num_agents": 3, "max_steps": 4},
        model=TeamModel("rmaddpg", {"encoder_units": 8, "lstm_units": 8}),
        num_envs=2,
        chunk_len=2,
        update_every=2,
        buffer_capacity=16,
        learning_starts=4,
        batch_size=2,
        critic_units=8,
        segment_chunks=2,
        total_env_steps=24,
        eval_envs=2,
    )
    result = sarnet_jax.sweep.sweep(config, {"actor_lr": [1e-3, 3e-3]}, [0, 1], metric="return/agents")
    point = result.configs[1]
    _, alone = jax.jit(lambda k, h: make_td3(config).train(k, h))(jax.random.key(1), TD3HParams.from_config(point))
    for name, value in alone.items():
        np.testing.assert_allclose(result.metrics[name][1, 1], np.asarray(value), rtol=1e-5, atol=1e-6, err_msg=name)


# ------------------------------------------------------------ static fields
def test_static_fields_are_swept_one_program_per_group(tmp_path, capsys):
    """A static field (``batch``: it sets the shapes) next to a traced one:
    one compiled program per batch size, the groups one after another, merged
    in the grid's order; every run is the individual run of its point."""
    space = {"batch": [4, 8], "lr": [0.05, 0.1]}
    result = sarnet_jax.sweep.sweep(CONFIG, space, [0, 3], metric="loss", mode="min", out_dir=tmp_path, verbose=True)
    assert "static group 2/2 of ToyConfig {'batch': 8}: 2 point(s)" in capsys.readouterr().err
    assert result.points == space_points(space) and result.plan is None
    assert [g["values"] for g in result.static_groups] == [{"batch": 4}, {"batch": 8}]
    assert [g["points"] for g in result.static_groups] == [[0, 1], [2, 3]]
    assert all(g["plan"]["num_points"] == 2 for g in result.static_groups)
    for p, point in enumerate(result.points):
        assert result.configs[p] == CONFIG.replace(**point)
        for s, seed in enumerate([0, 3]):
            _, alone = jax.jit(lambda k, hp, c=result.configs[p]: make_trainer(c).train(k, hp))(
                jax.random.key(seed), HParams.from_config(result.configs[p])
            )
            np.testing.assert_allclose(result.metrics["loss"][p, s], np.asarray(alone["loss"]), rtol=1e-6, atol=1e-7)
    assert not np.allclose(result.metrics["loss"][0], result.metrics["loss"][2])  # the batch size reached the trainer
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["plan"] is None and [g["values"] for g in data["static_groups"]] == [{"batch": 4}, {"batch": 8}]
    assert sorted(r["point"] for r in data["ranking"]) == [0, 1, 2, 3]
    md = (tmp_path / "sweep.md").read_text()
    assert "2 static groups, one compiled program each" in md and "| 1 | batch=8 | 2, 3 |" in md
    assert (tmp_path / "runs" / "point_3" / "metrics.csv").exists() and not (tmp_path / "partial").exists()


def test_a_static_field_only_sweep_and_a_random_space_group_by_value():
    result = sarnet_jax.sweep.sweep(CONFIG, {"dim": [2, 3]}, 1, metric="loss", mode="min", segmented=False)
    assert [g["values"] for g in result.static_groups] == [{"dim": 2}, {"dim": 3}]
    assert result.metrics["loss"].shape == (2, 1, CONFIG.num_segments)
    points = space_points(Random({"batch": Choice((4, 8)), "lr": Uniform(0.01, 0.1)}, 5, 0))
    result = sarnet_jax.sweep.sweep(CONFIG, points, 1, metric="loss", mode="min")
    for g in result.static_groups:
        assert all(points[p]["batch"] == g["values"]["batch"] for p in g["points"])
    assert sorted(p for g in result.static_groups for p in g["points"]) == list(range(5))


def test_a_static_field_that_changes_the_ranking_curve_is_refused():
    with pytest.raises(ValueError, match="ranking metric 'loss' has different shapes in the static groups"):
        sarnet_jax.sweep.sweep(CONFIG, {"num_segments": [2, 3]}, 1, metric="loss")


def test_compare_draws_finished_and_stopped_sweeps_from_their_metrics_csv(tmp_path):
    """``--compare``: several sweeps (one stopped: no sweep.json) and a run
    directory on one figure, from metrics.csv only; errors name the directory."""
    from sarnet_jax.sweep import plot as plot_mod
    from sarnet_jax.sweep.result import write_point_csv

    rows = lambda k: [  # noqa: E731 - two seeds, env steps per seed
        {"segment": t + 1, "env_steps[0]": 100.0 * (t + 1), "env_steps[1]": 100.0 * (t + 1), "r[0]": k * t, "r[1]": k}
        for t in range(3)
    ]
    write_point_csv(tmp_path / "a", 0, rows(1.0))
    write_point_csv(tmp_path / "a", 1, rows(2.0))  # a sweep of two points: one line each
    write_point_csv(tmp_path / "stopped", 0, rows(3.0)[:2])
    assert not (tmp_path / "stopped" / "sweep.json").exists()
    assert plot_mod._metrics_dirs(tmp_path / "a") == [tmp_path / "a" / "runs" / f"point_{p}" for p in (0, 1)]
    out = plot_mod.plot_compare(
        {"a": tmp_path / "a", "s": tmp_path / "stopped" / "runs" / "point_0"}, tmp_path / "c.png", metric="r"
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cols = plot_mod._seed_columns(rows(1.0), "r", tmp_path)
    np.testing.assert_array_equal(np.stack(cols), [[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match="stopped/runs/point_0/metrics.csv has no column 'loss'"):
        plot_mod.plot_compare({"s": tmp_path / "stopped"}, tmp_path / "x.png", metric="loss")
    with pytest.raises(ValueError, match="missing holds no metrics.csv"):
        plot_mod.plot_compare({"m": tmp_path / "missing"}, tmp_path / "x.png", metric="r")
    argv = ["--compare", str(tmp_path / "cli.png"), "--metric", "r"]
    assert plot_mod.main([*argv, f"one={tmp_path / 'a'}", str(tmp_path / "stopped")]) == 0
    assert (tmp_path / "cli.png").stat().st_size > 0
    with pytest.raises(SystemExit, match="share a label"):
        plot_mod.main([*argv, f"x={tmp_path / 'a'}", f"x={tmp_path / 'stopped'}"])
    with pytest.raises(SystemExit, match="holds no metrics.csv"):
        plot_mod.main([*argv, str(tmp_path / "missing")])
