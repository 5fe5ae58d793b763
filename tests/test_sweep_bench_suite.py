"""The benchmark suite's plumbing: component calls, report rendering, CLI.

Only tiny workloads run here (one traffic-junction batch); the figures
themselves come from ``python -m experiments.bench_suite`` on a quiet machine.
"""

from __future__ import annotations

import pytest

from experiments import bench_suite


@pytest.fixture(scope="module")
def tj_component(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite") / "bench_tj"
    args = ["--presets", "tj6", "--batch-sizes", "2", "--steps", "2", "--min-time", "0.01"]
    return bench_suite.run_component("tj", args, out)


def test_component_runs_in_process_and_is_read_back(tj_component):
    assert tj_component["status"] == "ok", tj_component.get("detail")
    rows = tj_component["json"]["jax"]
    assert [(r["preset"], r["num_envs"]) for r in rows] == [("tj6", 2)]
    assert rows[0]["env_steps_per_s"] > 0
    assert "# Traffic junction throughput" in tj_component["markdown"]


def test_missing_or_failing_components_do_not_stop_the_suite(tmp_path):
    missing = bench_suite.run_component("nonexistent", [], tmp_path / "x")
    assert missing["status"] == "missing" and "bench_nonexistent.py" in missing["detail"]
    failed = bench_suite.run_component("tj", ["--presets", "tj99"], tmp_path / "y")
    assert failed["status"] == "failed" and failed["detail"].startswith("ValueError: presets: 'tj99'")


def test_report_has_a_column_per_backend(tj_component):
    # Two backends with made-up timings: the layout, not the numbers, is tested.
    scaling = {
        "config": "tiny",
        "segment_env_steps_per_seed": 160,
        "target": "8 seeds <= 4x one seed",
        "rows": [
            {"seeds": 1, "segment_s": 1.0, "vs_one_seed": 1.0, "env_steps_per_s": 160.0, "first_call_s": 2.0},
            {
                "seeds": 8,
                "devices": 1,
                "segment_s": 5.0,
                "vs_one_seed": 5.0,
                "env_steps_per_s": 256.0,
                "first_call_s": 5.0,
            },
            {
                "seeds": 8,
                "devices": 2,
                "segment_s": 3.0,
                "vs_one_seed": 3.0,
                "env_steps_per_s": 426.7,
                "first_call_s": 5.0,
            },
        ],
        "eight_vs_one": 3.0,
        "meets_target": True,
    }
    compile_rows = {
        "rows": [
            {
                "trainer": "td3",
                "config": "tiny",
                "lower_s": 1.0,
                "compile_s": 2.0,
                "total_s": 3.0,
                "process_cpu_s": 4.0,
                "meets_target": True,
            }
        ],
        "target_s": 60.0,
    }
    report = {
        "quick": True,
        "machine": bench_suite.machine_info(),
        "load_before": [1.0, 1.0, 1.0],
        "load_after": [1.0, 1.0, 1.0],
        "wall_s": 10.0,
        "backends": {
            "cpu": {"components": {"tj": tj_component}, "sweep_scaling": scaling, "first_compile": compile_rows},
            "gpu": {
                "components": {},
                "sweep_scaling": {**scaling, "rows": scaling["rows"][:1], "eight_vs_one": None, "meets_target": None},
                "first_compile": compile_rows,
            },
        },
    }
    md = bench_suite.to_markdown(report)
    assert "| seeds | devices | cpu: s/segment | cpu: × one seed | cpu: env steps/s | gpu: s/segment |" in md
    assert "| 1 | 1 | 1 | 1 | 160 | 1 | 1 | 160 |" in md  # rows without a device count: one device
    assert "| 8 | 1 | 5 | 5 | 256 | – | – | – |" in md
    assert "| 8 | 2 | 3 | 3 | 427 | – | – | – |" in md
    assert "Meets the target: cpu: yes (3×), gpu: – (–×)." in md
    assert "## `bench_tj` (cpu)" in md and "### Traffic junction throughput" in md
    assert "| td3 | tiny | 1 | 2 | 3 | 4 | 1 | 2 | 3 | 4 |" in md
    versions = report["machine"]["versions"]
    assert versions["jax"] and versions["numpy"]


def test_unknown_section_is_an_error():
    with pytest.raises(SystemExit):
        bench_suite.main(["--only", "roofline"])
