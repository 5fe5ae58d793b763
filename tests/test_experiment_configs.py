"""Experiment presets: every table's cells build valid configs with the
recorded budgets; the markdown writer labels missing paper numbers."""

from __future__ import annotations

import numpy as np
import pytest

import envs
from experiments import configs
from experiments.tables import markdown
from sarnet_jax.algos.reinforce import ReinforceConfig
from sarnet_jax.algos.td3 import TD3Config

EXPECTED_CELLS = {
    "table1": 10,
    "table2": 28,
    "deception": 5,
    "memory": 2,
    "attention": 1,
    "fast": 70,
    "ppo": 10,
    "tj_fast": 116,
}
# fast: 4 cells × 5 models, each predator-prey cell's distance-shaped row (2 × 5) and each plain cell's
# shared-trunk row (4 × 5);
# table2: 10 predator-prey cells, 15 junction cells and IC3Net's learned-gate row for each junction size;
# tj_fast: four junctions × 5 models, each with its value-scaled row, IC3Net's learned-gate row and TarMAC's
# value-scaled row with a head layer for each; on TJ10 / TJ20 each model's value-scaled row (TarMAC's with
# the head layer) also at fewer environments per update, and that row again with the teacher, the teacher
# row at actor widths 64 (5 × 2), that row with the short curriculum (5 × 2) and CommNet's and IC3Net's
# teacher rows sum- and max-pooled (2 × 2 × 2)


@pytest.mark.parametrize("table", configs.TABLES)
def test_every_cell_builds_a_valid_config(table):
    cells = configs.cells(table)
    assert len(cells) == EXPECTED_CELLS[table]
    assert len({c.name for c in cells}) == len(cells)
    for cell in cells:
        assert cell.budget == configs.DEFAULT_BUDGETS[table]
        cls = TD3Config if cell.algo == "td3" else ReinforceConfig
        assert isinstance(cell.config, cls)
        if cell.algo == "td3":
            assert cell.config.total_env_steps == cell.budget
            assert cell.config.num_segments >= 1
        # whole rounds/epochs only: never more than the budget, at least half of it
        assert cell.budget / 2 <= configs.env_steps_of(cell.config) <= cell.budget
        assert set(cell.paper) == {label for label, _ in cell.columns}


def test_table1_cells_cover_the_paper_grid():
    cells = configs.cells("table1")
    grid = {(c.config.env_kwargs["num_agents"], c.config.model.name) for c in cells}
    assert grid == {(n, m) for n in (6, 10) for m in configs.MODELS}
    # the paper's update-to-data ratio: batch x chunk per (update_every x envs) env steps = 2.56
    c = cells[0].config
    assert c.batch_size * c.chunk_len / (c.update_every * c.num_envs) == pytest.approx(2.56)


def test_fast_cells_stand_next_to_the_paper_and_the_quickstart_is_one():
    fast = {c.name: c for c in configs.cells("fast")}
    plain = {f"{g}/{m}" for g in ("cn6", "cn10", "pp6v2", "pp12v4") for m in configs.MODELS}
    shaped_names = {f"{g}/{m}-shaped" for g in ("pp6v2", "pp12v4") for m in configs.MODELS}
    prey_names = {
        f"{g}/{m}-{v}" for g in ("pp6v2", "pp12v4") for m in configs.MODELS for v in ("origprey", "fixedprey")
    }
    assert set(fast) == plain | shaped_names | prey_names | {f"{c}-trunk" for c in plain}
    table1 = {c.name: c for c in configs.cells("table1")}
    assert fast["cn6/sarnet"].paper == table1["cn6/sarnet"].paper and fast["cn6/sarnet"].paper["Reward"] == -12.39
    assert fast["pp12v4/tarmac"].paper["# captures"] == 23.33
    cn = fast["cn10/commnet"].config
    assert cn.env_kwargs == {"num_agents": 10, "occupancy_penalty": 0.0}  # trained on the benchmark reward
    assert dict(cn.model.kwargs) == {"encoder_units": 64, "lstm_units": 64}  # action_units: SARNet only
    pp = fast["pp6v2/sarnet"].config
    assert "occupancy_penalty" not in pp.env_kwargs and pp.model_for("prey").name == "commnet"
    assert (pp.num_envs, pp.update_every, pp.batch_size, pp.critic_units) == (32, 1, 32, 64)
    # the shaped row is the same preset with the predators' distance shaping, next to the same paper number
    shaped = fast["pp6v2/sarnet-shaped"]
    assert shaped.config.env_kwargs == {**pp.env_kwargs, "distance_shaping": configs.PP_DISTANCE_SHAPING}
    assert shaped.config.replace(env_kwargs=pp.env_kwargs) == pp
    assert shaped.paper == fast["pp6v2/sarnet"].paper and shaped.paper["# captures"] == 17.51
    # the origprey rows: the prey (and a CommNet predator team) with the original's cross-team message
    orig = fast["pp6v2/sarnet-origprey"]
    prey = orig.config.model_for("prey")
    assert prey.name == "commnet" and dict(prey.kwargs) == {
        "encoder_units": 64,
        "lstm_units": 64,
        "foreign_senders": True,
    }
    assert orig.config.replace(team_models=pp.team_models) == pp and orig.paper == fast["pp6v2/sarnet"].paper
    assert fast["pp12v4/commnet-origprey"].config.model.kwargs["foreign_senders"] is True
    assert "foreign_senders" not in fast["pp12v4/ic3net-origprey"].config.model.kwargs
    fixed = fast["pp6v2/sarnet-fixedprey"]
    assert fixed.config == pp.replace(frozen_teams=("prey",)) and fixed.paper == fast["pp6v2/sarnet"].paper
    # the trunk row is the same preset with the shared-trunk critic on a shared batch, next to the same number
    trunk = fast["cn10/commnet-trunk"]
    assert trunk.config == cn.replace(critic_arch="shared_trunk", shared_batch=True)
    assert trunk.paper == fast["cn10/commnet"].paper and trunk.label == "CN N=10 CommNet (fast, shared trunk)"
    # the TD3 quickstart is the fast preset's CN N = 3 SARNet instance
    q = configs.quickstart_td3_config()
    assert q == configs.fast_td3_config("cooperative_navigation", {"num_agents": 3}, "sarnet", budget=q.total_env_steps)
    assert all(c.config.num_envs == 4 for c in configs.cells("fast", quick=True, models=("sarnet",)))


def test_ppo_cells_are_the_quickstart_preset_next_to_table1():
    ppo = {c.name: c for c in configs.cells("ppo")}
    table1 = {c.name: c for c in configs.cells("table1")}
    assert set(ppo) == set(table1)
    assert all(ppo[n].paper == table1[n].paper for n in ppo)
    c = ppo["cn10/tarmac"].config
    assert isinstance(c, ReinforceConfig) and c.update == "ppo" and c.env_kwargs["num_agents"] == 10
    assert c == configs.fast_ppo_config({"num_agents": 10}, "tarmac", budget=configs.DEFAULT_BUDGETS["ppo"])
    # the quickstart is this table's preset on N = 3, its environments in one shard per core
    assert configs.quickstart_config() == configs.fast_ppo_config(
        configs.QUICKSTART_ENV, "sarnet", budget=configs.QUICKSTART_BUDGET
    ).replace(env_shards=2)
    quick = configs.cells("ppo", quick=True, models=("commnet",))
    assert all(q.config.num_envs == 4 and q.config.num_epochs == 2 for q in quick)


def test_tj_fast_cells_are_monte_carlo_control_with_the_curriculum():
    cells = {c.name: c for c in configs.cells("tj_fast")}
    table2 = {c.name: c for c in configs.cells("table2")}
    head = f"tarmac-scaled-head{configs.TJ_HEAD_UNITS}"
    rows = [*configs.MODELS, *(f"{m}-scaled" for m in configs.MODELS), "ic3net-learned-gate", head]
    envs_rows = {
        f"{j}/{m}-scaled{'-head128' if m == 'tarmac' else ''}-envs{k}"
        for j, k in (("tj10", 200), ("tj20", 100))
        for m in configs.MODELS
    }
    teacher_rows = {f"{r}-teacher" for r in envs_rows}
    w64_rows = {f"{r}-w64" for r in teacher_rows}
    curr_rows = {f"{r}-curr4m" for r in w64_rows}
    fixed_rows = {f"{r}-fixed" for r in w64_rows}
    recipe_rows = {f"{r}{configs.TJ_FIXED_RECIPE}" for r in w64_rows}
    pool_rows = {
        f"{r}-pool{pool}"
        for r in teacher_rows
        for pool in ("sum", "max")
        if r.split("/")[1].startswith(("commnet", "ic3net"))
    }
    assert len(pool_rows) == 8
    assert sorted(cells) == sorted(
        {f"{e}/{m}" for e in ("easy", "tj6", "tj10", "tj20") for m in rows}
        | envs_rows
        | teacher_rows
        | w64_rows
        | curr_rows
        | fixed_rows
        | recipe_rows
        | pool_rows
    )
    for j in ("tj6", "tj10", "tj20"):
        assert all(cells[f"{j}/{m}"].paper == table2[f"{j}/{m}"].paper for m in configs.MODELS)
        assert all(cells[f"{j}/{m}-scaled"].paper == table2[f"{j}/{m}"].paper for m in configs.MODELS)
    assert all(v is None for v in cells["easy/commnet"].paper.values())  # no paper number for IC3Net's easy junction
    c = cells["easy/sarnet"].config
    assert (c.update, c.q_bootstrap, c.gae_lambda, c.q_temperature, c.num_envs) == ("mc_control", "max", 0.8, 0.3, 400)
    curriculum = {"add_rate_min": 0.1, "add_rate_max": 0.3, "curr_start": 10, "curr_end": 100}
    assert dict(c.env_kwargs) == {**configs.EASY_JUNCTION, **curriculum}
    assert dict(cells["tj6/sarnet"].config.env_kwargs) == curriculum
    assert c.num_epochs == 225 and configs.env_steps_of(c) == configs.DEFAULT_BUDGETS["tj_fast"]
    assert cells["tj6/ic3net"].config.model.kwargs == {"gate": "always"}
    learned = cells["tj6/ic3net-learned-gate"].config
    assert learned.model.kwargs == {"gate": "learned", "gate_mode": "sample"} and learned.update == "mc_control"
    assert learned.replace(model=c.model).env_kwargs == cells["tj6/ic3net"].config.env_kwargs
    with pytest.raises(ValueError, match="only ic3net has a gate"):
        configs.fast_tj_config("tj6", {}, "sarnet", budget=10**7, gate="learned")
    with pytest.raises(ValueError, match="fewer than the curriculum's 100"):
        configs.fast_tj_config("tj6", {}, "sarnet", budget=1_000_000)
    # the curriculum ramps over the same env steps (0.8M → 8M) on every junction, between its difficulty's rates
    for j, epoch_steps, rates in (("tj10", 160_000, (0.05, 0.2)), ("tj20", 320_000, (0.02, 0.05))):
        cfg = configs.fast_tj_config(j, {}, "sarnet", budget=10**7)
        kw = dict(cfg.env_kwargs)
        assert (kw["add_rate_min"], kw["add_rate_max"]) == rates
        assert (kw["curr_start"], kw["curr_end"]) == (800_000 // epoch_steps, 8_000_000 // epoch_steps)
        assert cfg.num_epochs == 10**7 // epoch_steps and "add_rate" not in kw
    with pytest.raises(ValueError, match="fewer than the curriculum's 25"):
        configs.fast_tj_config("tj20", {}, "sarnet", budget=7_000_000)
    # the scaled rows: rewards and temperature × 0.1, nothing else
    scaled = cells["tj6/commnet-scaled"].config
    assert (scaled.reward_scale, scaled.q_temperature) == (configs.TJ_VALUE_SCALE, 0.03)
    base = cells["tj6/commnet"].config
    assert scaled.replace(reward_scale=base.reward_scale, q_temperature=base.q_temperature) == base
    assert cells["tj6/ic3net-scaled"].config.model.kwargs == {"gate": "always"}
    for bad in (0, -0.1, "0.1"):
        with pytest.raises(ValueError, match="value_scale must be a number > 0"):
            configs.fast_tj_config("tj6", {}, "commnet", budget=10**7, value_scale=bad)
    # the head rows: the scaled TarMAC row with a ReLU layer under its action values, nothing else
    headed = cells[f"tj6/{head}"]
    assert headed.config.model.kwargs == {"head_units": 128} and headed.paper == cells["tj6/tarmac"].paper
    assert headed.config.replace(model=cells["tj6/tarmac-scaled"].config.model) == cells["tj6/tarmac-scaled"].config
    assert configs.fast_tj_config("tj6", {}, "ic3net", budget=10**7, head_units=64).model.kwargs == {
        "gate": "always",
        "head_units": 64,
    }
    for model, bad, match in (
        ("sarnet", 128, "head_units is for TarMAC, CommNet and IC3Net"),
        ("rmaddpg", 128, "head_units is for TarMAC, CommNet and IC3Net"),
        ("tarmac", -1, "fast_tj_config.head_units must be >= 0"),
        ("tarmac", 1.5, "fast_tj_config.head_units must be an int"),
    ):
        with pytest.raises(ValueError, match=match):
            configs.fast_tj_config("tj6", {}, model, budget=10**7, head_units=bad)
    # the envs rows: TJ6's 8,000 env steps per update on TJ10 / TJ20, so more updates in the same budget;
    # the curriculum's env-step ramp, the budget and the evaluation are the scaled (head) row's
    for j, row, envs_k, epochs in (
        ("tj10", "sarnet-scaled", 200, 225),
        ("tj10", head, 200, 225),
        ("tj20", "commnet-scaled", 100, 225),
    ):
        fewer, wide = cells[f"{j}/{row}-envs{envs_k}"], cells[f"{j}/{row}"]
        assert fewer.paper == wide.paper and configs.tj_update_envs(j) == envs_k
        assert f"fast_tj_config: {envs_k} envs," in fewer.note and "400 envs," not in fewer.note
        c, w = fewer.config, wide.config
        assert (c.num_envs, c.num_epochs, c.eval_envs) == (envs_k, epochs, w.eval_envs)
        # whole epochs: the budget's 18M at 80k-step epochs, 17.92M at TJ10's 160k
        assert configs.env_steps_of(w) <= configs.env_steps_of(c) == configs.DEFAULT_BUDGETS["tj_fast"]
        kw, wkw = dict(c.env_kwargs), dict(w.env_kwargs)
        # the same ramp in env steps: twice (four times) the epochs, each half (a quarter) as long
        assert (kw["curr_start"], kw["curr_end"]) == (10, 100) and wkw["curr_end"] * (400 // envs_k) == 100
        assert c.replace(num_envs=400, num_epochs=w.num_epochs, env_kwargs=wkw, epochs_per_segment=1) == w.replace(
            epochs_per_segment=1
        )
    assert configs.fast_tj_config("tj6", {}, "sarnet", budget=10**7, num_envs=400) == configs.fast_tj_config(
        "tj6", {}, "sarnet", budget=10**7
    )
    for bad, match in ((0, "fast_tj_config.num_envs must be >= 1"), (2.0, "fast_tj_config.num_envs must be an int")):
        with pytest.raises(ValueError, match=match):
            configs.fast_tj_config("tj10", {}, "sarnet", budget=10**7, num_envs=bad)
    # the teacher rows: the envs row with the yielding rule's imitation term at a constant weight and
    # the route as a one-hot; nothing else
    for j, row in (("tj10", "sarnet-scaled-envs200"), ("tj20", f"{head}-envs100")):
        taught, plain = cells[f"{j}/{row}-teacher"], cells[f"{j}/{row}"]
        t, p = taught.config, plain.config
        assert (t.teacher, t.imitation_coeff) == ("yield_rule", configs.TJ_IMITATION_COEFF) and p.teacher == "none"
        assert (t.imitation_brake_weight, p.imitation_brake_weight) == (configs.TJ_IMITATION_BRAKE_WEIGHT, 1.0)
        assert t.imitation_anneal_updates == 0 and dict(t.env_kwargs)["route_onehot"] is True
        assert taught.paper == plain.paper and "yielding rule" in taught.note and "imitation" in taught.label
        assert t.imitation_target == configs.TJ_IMITATION_TARGET
        assert (
            t.replace(
                teacher="none",
                imitation_coeff=0.0,
                imitation_anneal_updates=0,
                imitation_target=p.imitation_target,
                imitation_brake_weight=1.0,
                env_kwargs=p.env_kwargs,
            )
            == p
        )
    # the w64 and pool rows: the teacher row with the actor's widths, or CommNet's pooling, changed; nothing else
    for name, kwargs in (
        ("tj20/sarnet-scaled-envs100-teacher-w64", {"encoder_units": 64, "lstm_units": 64, "action_units": 64}),
        ("tj10/tarmac-scaled-head128-envs200-teacher-w64", {"head_units": 128, "encoder_units": 64, "lstm_units": 64}),
        ("tj10/commnet-scaled-envs200-teacher-poolsum", {"pool": "sum"}),
        ("tj20/ic3net-scaled-envs100-teacher-poolmax", {"gate": "always", "pool": "max"}),
    ):
        row, teacher = cells[name], cells[name.rsplit("-", 1)[0]]
        assert row.config.model.kwargs == kwargs and row.paper == teacher.paper
        assert row.config.replace(model=teacher.config.model) == teacher.config
        assert row.note.startswith(teacher.note) and row.note != teacher.note
        assert ("fast_widths" in row.note) == name.endswith("-w64")  # each note names its own change only
    # the curr4m rows: the w64 row with the add-rate ramp over 0.4M-4M env steps (epochs 5 -> 50 of 80k
    # steps on both junctions); on TJ20 the floored rate then ends at the paper's 0.05
    for j in ("tj10", "tj20"):
        for m in configs.MODELS:
            envs_k = configs.tj_update_envs(j)
            name = f"{j}/{m}-scaled{'-head128' if m == 'tarmac' else ''}-envs{envs_k}-teacher-w64"
            short, w64 = cells[f"{name}-curr4m"], cells[name]
            kw = dict(short.config.env_kwargs)
            assert (kw["curr_start"], kw["curr_end"]) == (5, 50) and short.paper == w64.paper
            assert short.config.replace(env_kwargs=w64.config.env_kwargs) == w64.config
            assert short.note.startswith(w64.note) and "curriculum_steps" in short.note
    assert dict(cells["tj20/sarnet-scaled-envs100-teacher-w64-curr4m"].config.env_kwargs)["curr_end"] == 50
    # the fixed rows: the w64 row at the paper's fixed add rate from the first update (no curriculum)
    for j, rate in (("tj10", 0.2), ("tj20", 0.05)):
        assert configs.tj_fixed_rate(j) == rate
        for m in configs.MODELS:
            envs_k = configs.tj_update_envs(j)
            name = f"{j}/{m}-scaled{'-head128' if m == 'tarmac' else ''}-envs{envs_k}-teacher-w64"
            fixed, w64 = cells[f"{name}-fixed"], cells[name]
            assert dict(fixed.config.env_kwargs) == {"add_rate": rate, "route_onehot": True}
            assert fixed.config.replace(env_kwargs=w64.config.env_kwargs) == w64.config
            assert fixed.note.startswith(w64.note) and "fixed_rate" in fixed.note and fixed.paper == w64.paper
            env, params = envs.make(j, **fixed.config.env_kwargs)
            assert np.asarray(params.add_rate_schedule).tolist() == [np.float32(rate)]
    # the fixed-rate recipe rows: the fixed row with the sweeps' brake weight and learning rate
    assert configs.TJ_FIXED_RECIPE == "-fixed-b4-lr4e3"
    for j in ("tj10", "tj20"):
        for m in configs.MODELS:
            name = f"{j}/{m}-scaled{'-head128' if m == 'tarmac' else ''}-envs{configs.tj_update_envs(j)}-teacher-w64"
            recipe, fixed = cells[f"{name}{configs.TJ_FIXED_RECIPE}"], cells[f"{name}-fixed"]
            c = recipe.config
            assert (c.imitation_brake_weight, c.learning_rate) == (4.0, 4e-3)
            assert (fixed.config.imitation_brake_weight, fixed.config.learning_rate) == (16.0, 1e-3)
            assert c.replace(imitation_brake_weight=16.0, learning_rate=1e-3) == fixed.config
            assert (
                recipe.note.startswith(fixed.note) and "brake_weight" in recipe.note and "learning_rate" in recipe.note
            )
            assert recipe.paper == fixed.paper and recipe.label.startswith(fixed.label[:-1])
    assert [configs._lr_tag(x) for x in (4e-3, 2.5e-4, 1e-2)] == ["4e3", "2.5e4", "1e2"]
    for kwargs, match in (
        ({"brake_weight": 4.0}, "brake_weight weights the teacher's brakes; it needs teacher=True"),
        ({"teacher": True, "brake_weight": 0.0}, r"fast_tj_config.brake_weight must be in \(0.0, inf\], got 0.0"),
        ({"learning_rate": -1e-3}, r"fast_tj_config.learning_rate must be in \(0.0, inf\], got -0.001"),
        ({"learning_rate": True}, r"fast_tj_config.learning_rate must be a number, got True \(bool\)"),
    ):
        with pytest.raises(ValueError, match=match):
            configs.fast_tj_config("tj20", {}, "sarnet", budget=10**7, **kwargs)
    with pytest.raises(ValueError, match="fixed_rate has no curriculum"):
        configs.fast_tj_config(
            "tj20", {}, "sarnet", budget=10**7, fixed_rate=True, curriculum_steps=configs.TJ_SHORT_CURRICULUM_STEPS
        )
    for bad, match in (
        ((400_000,), "curriculum_steps must be \\(start, end\\)"),
        ((4_000_000, 400_000), "span no whole epoch"),
        ((0, 10_000), "span no whole epoch"),
        ((-1, 4_000_000), "fast_tj_config.curriculum_steps must be >= 0"),
    ):
        with pytest.raises(ValueError, match=match):
            configs.fast_tj_config("tj20", {}, "sarnet", budget=10**7, num_envs=100, curriculum_steps=bad)
    with pytest.raises(ValueError, match="pool is for CommNet and IC3Net"):
        configs.fast_tj_config("tj10", {}, "sarnet", budget=10**7, pool="sum")
    quick = configs.cells("tj_fast", quick=True, models=("commnet",))
    assert all(q.config.num_envs == 4 and q.config.update == "mc_control" for q in quick)


def test_table2_teams_and_tj_budget():
    cells = {c.name: c for c in configs.cells("table2", budget=200_000)}
    pp = cells["pp12v4/tarmac"].config
    assert pp.model_for("predators").name == "tarmac" and pp.model_for("prey").name == "commnet"
    tj = cells["tj10/ic3net"].config
    # IC3Net's junction runs force the gate on; the learned gate is its own, labelled row
    assert tj.env == "tj10" and dict(tj.model.kwargs) == {"gate": "always"}
    learned = cells["tj10/ic3net-learned-gate"]
    assert dict(learned.config.model.kwargs) == {"gate": "learned", "gate_mode": "sample"}
    assert "learned gate" in learned.label and learned.paper == {k: None for k in learned.paper}
    assert cells["tj6/ic3net"].paper[next(iter(cells["tj6/ic3net"].paper))] is not None
    # 200k steps / (50 envs x 40 steps x 10 updates) = 10 epochs
    assert tj.num_epochs == 10


def test_memory_ablation_and_quick_mode():
    full, ablated = configs.cells("memory")
    assert "memory" not in full.config.model.kwargs and ablated.config.model.kwargs["memory"] is False
    # the full model is table1's cn6/sarnet exactly (the memory unit is SARNet's default)
    assert full.config == next(c for c in configs.cells("table1") if c.name == "cn6/sarnet").config.replace(
        total_env_steps=full.config.total_env_steps,
        segment_chunks=full.config.segment_chunks,
        learning_starts=full.config.learning_starts,
        buffer_capacity=full.config.buffer_capacity,
    )
    quick = configs.cells("table1", quick=True, models=("sarnet",))
    assert [c.name for c in quick] == ["cn6/sarnet", "cn10/sarnet"]
    assert quick[0].eval.num_episodes == 4
    assert quick[0].budget == configs.env_steps_of(quick[0].config) == 160


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValueError, match="unknown table"):
        configs.cells("table3")
    with pytest.raises(ValueError, match="unknown model"):
        configs.cells("table1", models=("maddpg",))
    with pytest.raises(ValueError, match="budget"):
        configs.cells("table1", budget=0)


def test_markdown_marks_unknown_paper_numbers():
    cells = configs.cells("memory")
    agg = {key: {"mean": -1.5, "std": 0.1, "ci95": 0.2, "n": 3} for _, key in cells[0].columns}
    results = {
        "table": "memory",
        "command": "python -m experiments.memory",
        "git_commit": "abc",
        "date": "d",
        "seeds": [0, 1, 2],
        "quick": False,
        "cells": {cells[0].name: {"aggregate": agg, "train_wall_time_s": 60.0}},
    }
    text = markdown(results, cells)
    assert "| CN N=6 SARNet |" in text and "-1.50 ± 0.20" in text and "unknown" in text
    assert "CN N=6 SARNet (no memory)" not in text  # cells without results are left out


def test_markdown_puts_int_truncated_columns_next_to_the_paper():
    cells = [c for c in configs.cells("table1") if c.name == "cn6/sarnet"]
    agg = {}
    for i, (_, key) in enumerate(cells[0].columns):
        agg[key] = {"mean": -100.0 - i, "std": 1.0, "ci95": 2.0, "n": 2}
        agg[f"{key}@int"] = {"mean": -10.0 - i, "std": 1.0, "ci95": 2.0, "n": 2}
    results = {
        "table": "table1",
        "command": "c",
        "git_commit": "abc",
        "date": "d",
        "seeds": [0, 1],
        "quick": False,
        "cells": {"cn6/sarnet": {"aggregate": agg, "train_wall_time_s": 1.0}},
    }
    text = markdown(results, cells)
    header = next(line for line in text.splitlines() if line.startswith("| cell |"))
    assert "| Reward (int) | Reward (paper) | Reward | Coll. (int) |" in header
    row = next(line for line in text.splitlines() if line.startswith("| CN N=6 SARNet |"))
    # int-truncated mean, the paper's -12.39 from paper_results.md, then the untruncated sum
    assert "| -10.00 ± 2.00 | -12.39 | -100.00 ± 2.00 |" in row
    assert "| 11.17 |" in row and "| 0.77 |" in row


def test_paper_numbers_cover_tables_1_and_2():
    p = configs.PAPER_NUMBERS
    assert p[("table1", "cn10/rmaddpg", "Reward")] == -20.97
    assert p[("table2", "pp12v4/sarnet", "# captures")] == 25.34
    assert p[("table2", "tj20/commnet", "Success (crash-free)")] == 0.5371
    assert all(c.eval.truncate for t in ("table1", "deception") for c in configs.cells(t))


def test_render_rewrites_the_table_and_keeps_hand_written_notes(tmp_path):
    import json

    from experiments.tables import render

    cells = configs.cells("memory")
    agg = {key: {"mean": -1.5, "std": 0.1, "ci95": 0.2, "n": 3} for _, key in cells[0].columns}
    results = {
        "table": "memory",
        "command": "c",
        "git_commit": "abc",
        "date": "d",
        "seeds": [0],
        "quick": False,
        "cells": {cells[0].name: {"aggregate": agg, "train_wall_time_s": 60.0}},
    }
    (tmp_path / "results.json").write_text(json.dumps(results))
    (tmp_path / "README.md").write_text("# old\n\nNotes:\n- generated\nHow it was made: by hand.\n")
    render(tmp_path)
    first = (tmp_path / "README.md").read_text()
    assert "How it was made: by hand." in first and "- generated" not in first and "-1.50 ± 0.20" in first
    render(tmp_path)  # idempotent through the marker
    assert (tmp_path / "README.md").read_text() == first


def _fake_run(path, table, cell_names, *, budget, command, quick=False):
    """A results directory as ``run_table`` writes it (synthetic numbers)."""
    import json

    from experiments.tables import _provenance

    cells = {c.name: c for c in configs.cells(table, budget=budget)}
    results = {
        "table": table,
        "command": command,
        "git_commit": "abc",
        "date": "d",
        "seeds": [0, 1],
        "quick": quick,
        "cells": {},
    }
    for i, name in enumerate(cell_names):
        agg = {key: {"mean": -float(i + 1), "std": 0.1, "ci95": 0.2, "n": 2} for _, key in cells[name].columns}
        results["cells"][name] = {
            "aggregate": agg,
            "train_wall_time_s": 60.0,
            "budget_env_steps": budget,
            "config": cells[name].config.to_dict(),
            "label": cells[name].label,
            "algo": cells[name].algo,
        }
    results["parts"] = [_provenance(results) | {"cells": list(cell_names)}]
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps(results))
    (path / "curves").mkdir()
    for name in cell_names:
        slug = name.replace("/", "_")
        (path / "curves" / f"{slug}.png").write_bytes(b"png")
        (path / "runs" / slug / "checkpoints").mkdir(parents=True)
        (path / "runs" / slug / "metrics.csv").write_text(
            "segment,env_steps,return/agents,loss/critic,loss/actor\n"
            + "".join(f"{i},{100 * i},{'nan' if i % 2 else -i},{1 / i},{i}\n" for i in range(1, 6))
        )
    return path


def test_merge_combines_parts_keeps_provenance_and_reuses_shared_cells(tmp_path):
    from experiments.tables import merge, replot

    a = _fake_run(tmp_path / "a", "table1", ["cn6/sarnet"], budget=20_000, command="cmd-a")
    b = _fake_run(tmp_path / "b", "table1", ["cn10/tarmac"], budget=10_000, command="cmd-b")
    merged = merge(tmp_path / "out", [a, b])
    assert sorted(merged["cells"]) == ["cn10/tarmac", "cn6/sarnet"]
    # the paper's numbers come from the current table, whatever a source recorded
    cn6 = next(c for c in configs.cells("table1") if c.name == "cn6/sarnet")
    assert merged["cells"]["cn6/sarnet"]["paper"] == dict(cn6.paper) and cn6.paper["Reward"] == -12.39
    text = (tmp_path / "out" / "README.md").read_text()
    assert "`cmd-a`" in text and "`cmd-b`" in text and "(cells cn10/tarmac)" in text
    assert "| CN N=10 TarMAC | 1e+04 (5e+06) |" in text and "| CN N=6 SARNet | 2e+04 (5e+06) |" in text
    assert sorted(p.name for p in (tmp_path / "out" / "curves").iterdir()) == ["cn10_tarmac.png", "cn6_sarnet.png"]
    # the run directories' logs travel with the table, their checkpoints do not
    assert sorted(p.name for p in (tmp_path / "out" / "runs" / "cn6_sarnet").iterdir()) == ["metrics.csv"]
    replot(tmp_path / "out")  # redraws the curves from the committed logs
    assert (tmp_path / "out" / "curves" / "cn6_sarnet.png").read_bytes()[:4] == b"\x89PNG"

    # table1's cn6/sarnet is the memory table's full-model cell (same config): reused
    m = _fake_run(tmp_path / "m", "memory", ["cn6/sarnet-no-memory"], budget=20_000, command="cmd-m")
    mem = merge(tmp_path / "mem", [a, m], table="memory")
    assert sorted(mem["cells"]) == ["cn6/sarnet", "cn6/sarnet-no-memory"]
    assert [p["table"] for p in mem["parts"]] == ["table1", "memory"]
    # a cell of another table that the target does not define identically is refused
    with pytest.raises(ValueError, match="same config"):
        merge(tmp_path / "bad", [b], table="memory")
    with pytest.raises(ValueError, match="name the target table"):
        merge(tmp_path / "bad", [a, m])
    # a later source replaces a cell: the earlier part no longer claims it
    a2 = _fake_run(tmp_path / "a2", "table1", ["cn6/sarnet"], budget=50_000, command="cmd-a2")
    again = merge(tmp_path / "again", [a, b, a2])
    assert [(p["command"], p["cells"]) for p in again["parts"]] == [
        ("cmd-b", ["cn10/tarmac"]),
        ("cmd-a2", ["cn6/sarnet"]),
    ]
    assert again["cells"]["cn6/sarnet"]["budget_env_steps"] == 50_000
    q = _fake_run(tmp_path / "q", "table1", ["cn6/tarmac"], budget=20_000, command="q", quick=True)
    with pytest.raises(ValueError, match="quick"):
        merge(tmp_path / "bad", [a, q])


def test_markdown_of_a_partial_table_has_no_empty_group_and_only_its_cells_notes():
    cells = configs.cells("fast")
    agg = {key: {"mean": -2.0, "std": 0.1, "ci95": 0.2, "n": 2} for _, key in cells[0].columns}
    results = {
        "table": "fast",
        "command": "c",
        "git_commit": "abc",
        "date": "d",
        "seeds": [0, 1],
        "quick": False,
        "cells": {"cn6/sarnet": {"aggregate": agg, "train_wall_time_s": 1.0}},
    }
    text = markdown(results, cells)
    assert "| CN N=6 SARNet (fast) |" in text and "# captures" not in text  # no predator-prey table
    assert "trained on the benchmark reward" in text and "prey: CommNet" not in text


def test_quickstart_is_the_fast_ppo_preset_on_discrete_cn3():
    q = configs.quickstart_config()
    assert q.update == "ppo" and q.env == "cooperative_navigation"
    assert dict(q.env_kwargs) == {
        "discrete_actions": True,
        "occupancy_penalty": 0.0,
        "coverage_weight": 1.0,
        "num_agents": 3,
    }
    assert dict(q.model.kwargs) == configs.QUICKSTART_MODEL
    assert configs.QUICKSTART_MODEL == {**configs.FAST_MODEL, "memory_keep": 1.0, "read_keep": 1.0, "memory_clip": 10.0}
    assert "memory_clip" not in configs.fast_ppo_config({"num_agents": 3}, "tarmac", budget=64_000).model.kwargs
    assert q.model.name == "sarnet"
    assert (q.reward_scale, q.gamma, q.learning_rate, q.value_clip_eps) == (0.05, 0.95, 2e-3, 1e6)
    # the learning rate anneals to 1e-3 over exactly the run's updates, whatever the budget
    assert q.learning_rate_final == 1e-3 and q.lr_anneal_updates == q.num_epochs * q.updates_per_epoch == 500
    assert configs.quickstart_config(128_000).lr_anneal_updates == 20
    # whole epochs of 10 updates x 64 environments x one 100-step episode
    assert configs.env_steps_of(q) == configs.QUICKSTART_BUDGET == 3_200_000
    # data-parallel: one shard of 32 environments per core of the 2-core machine, 8 per minibatch
    assert (q.num_envs, q.env_shards, q.num_minibatches) == (64, 2, 4)
    assert configs.env_steps_of(configs.quickstart_config(100)) == 64_000  # at least one epoch
    assert configs.quickstart_config(128_000).num_epochs == 2
    assert runs_algo(q) == "reinforce"


def runs_algo(config):
    from sarnet_jax import runs

    return runs.algo_of(config).name


def test_cells_option_selects_a_whole_name_alone_and_substrings_broadly():
    from experiments.tables import select_cells

    cells = configs.cells("tj_fast")
    names = lambda wanted: [c.name for c in select_cells(cells, wanted)]
    assert names(["tj6/ic3net"]) == ["tj6/ic3net"]
    assert names(["tj6/ic3net-learned-gate"]) == ["tj6/ic3net-learned-gate"]
    assert names(["tj6/ic3net-scaled"]) == ["tj6/ic3net-scaled"]
    assert names(["ic3net"]) == [
        "easy/ic3net",
        "easy/ic3net-scaled",
        "easy/ic3net-learned-gate",
        "tj6/ic3net",
        "tj6/ic3net-scaled",
        "tj6/ic3net-learned-gate",
        "tj10/ic3net",
        "tj10/ic3net-scaled",
        "tj10/ic3net-scaled-envs200",
        "tj10/ic3net-scaled-envs200-teacher",
        "tj10/ic3net-scaled-envs200-teacher-w64",
        "tj10/ic3net-scaled-envs200-teacher-w64-curr4m",
        "tj10/ic3net-scaled-envs200-teacher-w64-fixed",
        "tj10/ic3net-scaled-envs200-teacher-w64-fixed-b4-lr4e3",
        "tj10/ic3net-scaled-envs200-teacher-poolsum",
        "tj10/ic3net-scaled-envs200-teacher-poolmax",
        "tj10/ic3net-learned-gate",
        "tj20/ic3net",
        "tj20/ic3net-scaled",
        "tj20/ic3net-scaled-envs100",
        "tj20/ic3net-scaled-envs100-teacher",
        "tj20/ic3net-scaled-envs100-teacher-w64",
        "tj20/ic3net-scaled-envs100-teacher-w64-curr4m",
        "tj20/ic3net-scaled-envs100-teacher-w64-fixed",
        "tj20/ic3net-scaled-envs100-teacher-w64-fixed-b4-lr4e3",
        "tj20/ic3net-scaled-envs100-teacher-poolsum",
        "tj20/ic3net-scaled-envs100-teacher-poolmax",
        "tj20/ic3net-learned-gate",
    ]
    assert names(["tj10/sarnet-scaled"]) == ["tj10/sarnet-scaled"]  # a whole name, not its envs row
    assert names(["tj6/ic3net", "easy/sar"]) == ["easy/sarnet", "easy/sarnet-scaled", "tj6/ic3net"]
    assert names(["nothing"]) == []
