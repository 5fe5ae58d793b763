"""The command line, in process: train → eval → render on a tiny REINFORCE run,
typed ``--set`` parsing, presets, dispatch errors. The TD3 end-to-end run is
``slow`` (its compilation alone takes a minute or more on two CPU cores)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sarnet_jax import rundir
from sarnet_jax.algos.reinforce import ReinforceConfig
from sarnet_jax.algos.td3 import TD3Config, TeamModel
from sarnet_jax.cli import main, parse_field_value, preset_names

TINY_MODEL = json.dumps({"name": "rmaddpg", "kwargs": {"encoder_units": 8, "lstm_units": 8}})
TINY_SARNET = json.dumps(
    {
        "name": "sarnet",
        "kwargs": {"encoder_units": 8, "lstm_units": 8, "action_units": 8, "query_units": 4, "value_units": 4},
    }
)


def _tj_train_args(run_dir: Path) -> list[str]:
    return [
        "train",
        "--env",
        "tj6",
        "--model",
        "rmaddpg",
        "--run-dir",
        str(run_dir),
        "--no-progress",
        "--set",
        "num_envs=3",
        "--set",
        "updates_per_epoch=2",
        "--set",
        "num_epochs=2",
        "--set",
        "eval_envs=2",
        "--set",
        f"model={TINY_MODEL}",
        "--eval-envs",
        "3",
        "--eval-rounds",
        "2",
    ]


@pytest.fixture(scope="module")
def tj_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("cli") / "tj"
    assert main(_tj_train_args(run_dir)) == 0
    return run_dir


def test_train_writes_the_run_directory(tj_run, capsys):
    for name in ("config.json", "run.json", "metrics.csv", "eval.json", "curves.png", "episode.gif"):
        assert (tj_run / name).is_file(), name
    meta = json.loads((tj_run / "run.json").read_text())
    assert meta["algo"] == "reinforce" and meta["seeds"] == [0] and meta["segments_done"] == 2
    assert meta["env_steps_per_seed"] == 2 * 2 * 3 * 20  # epochs x updates x envs x steps
    config = ReinforceConfig.from_json((tj_run / "config.json").read_text())
    assert config.model.name == "rmaddpg" and config.num_envs == 3
    report = json.loads((tj_run / "eval.json").read_text())
    assert report["protocol"]["num_envs"] == 3 and report["acting"] == {"agents": "categorical"}
    assert 0.0 <= report["per_seed"]["crash_free"][0] <= 1.0
    assert len(rundir.read_metrics(tj_run)) == 2


def test_train_again_resumes_instead_of_retraining(tj_run, capsys):
    before = (tj_run / "metrics.csv").read_text()
    assert main(_tj_train_args(tj_run) + ["--no-eval", "--no-render"]) == 0
    assert "trained 2 segments" in capsys.readouterr().out
    assert (tj_run / "metrics.csv").read_text() == before


def test_train_with_a_longer_length_trains_the_run_on(tj_run, tmp_path, capsys):
    """The same command with more epochs (and the coarser segment a longer
    budget might pick) trains 2 more segments at the run's own segment size."""
    import shutil

    run_dir = tmp_path / "tj"
    shutil.copytree(tj_run, run_dir)
    args = _tj_train_args(run_dir) + ["--no-eval", "--no-render", "--set", "epochs_per_segment=2"]
    args[args.index("num_epochs=2")] = "num_epochs=4"
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "extending" in out and "num_epochs 2 -> 4 (epochs_per_segment=1)" in out and "trained 4 segments" in out
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["length_changes"] == [{"field": "num_epochs", "from": 2, "to": 4, "at_segment": 2}]
    assert [r["segment"] for r in rundir.read_metrics(run_dir)] == [1, 2, 3, 4]
    args[args.index("num_epochs=4")] = "num_epochs=5"  # 5 epochs at the run's 1 per segment: fine; at 2: refused
    args[args.index("epochs_per_segment=2")] = "epochs_per_segment=5"
    assert main(args) == 0 and "trained 5 segments" in capsys.readouterr().out


def test_eval_and_render_commands(tj_run, tmp_path, capsys):
    assert main(["eval", str(tj_run), "--envs", "2", "--rounds", "1", "--greedy"]) == 0
    out = capsys.readouterr().out
    assert "crash_free" in out and "greedy" in out
    report = json.loads((tj_run / "eval.json").read_text())
    assert report["protocol"]["num_rounds"] == 1 and report["acting"] == {"agents": "greedy"}
    gif = tmp_path / "ep.gif"
    assert main(["render", str(tj_run), "--out", str(gif)]) == 0
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 20  # one frame per step of a tj6 episode


def test_a_different_config_in_the_same_run_dir_is_refused(tj_run):
    args = _tj_train_args(tj_run)
    args[args.index("num_envs=3")] = "num_envs=4"
    with pytest.raises(SystemExit, match="different config"):
        main(args)


def test_parse_field_value_is_typed():
    assert parse_field_value(TD3Config, "num_envs=8") == ("num_envs", 8)
    assert parse_field_value(TD3Config, "gamma=0.9") == ("gamma", 0.9)
    assert parse_field_value(TD3Config, "prioritized=true") == ("prioritized", True)
    assert parse_field_value(TD3Config, 'env_kwargs={"num_agents": 3}') == ("env_kwargs", {"num_agents": 3})
    assert parse_field_value(TD3Config, f"model={TINY_SARNET}")[1] == TeamModel(
        "sarnet", json.loads(TINY_SARNET)["kwargs"]
    )
    assert parse_field_value(ReinforceConfig, "max_grad_norm=none") == ("max_grad_norm", None)
    with pytest.raises(ValueError, match="no field 'num_env'"):
        parse_field_value(TD3Config, "num_env=8")
    with pytest.raises(ValueError, match="num_envs"):
        parse_field_value(TD3Config, "num_envs=eight")
    with pytest.raises(ValueError, match="true/false"):
        parse_field_value(TD3Config, "prioritized=maybe")


def test_invalid_config_exits_naming_the_field(tmp_path):
    with pytest.raises(SystemExit, match="batch_size"):
        main(["train", "--run-dir", str(tmp_path / "x"), "--set", "batch_size=100000"])


def test_help_presets_and_dispatch_errors(capsys):
    assert main([]) == 0
    assert "train" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    assert "--preset" in capsys.readouterr().out
    names = preset_names()
    assert (
        names[:2] == ["quickstart", "quickstart_td3"] and "table1/cn6/sarnet" in names and "table2/tj20/ic3net" in names
    )
    assert main(["train", "--list-presets"]) == 0
    assert "table2/pp12v4/sarnet" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown table"):
        main(["table", "table9"])
    with pytest.raises(SystemExit, match="no benchmark"):
        main(["bench", "nonexistent"])
    with pytest.raises(SystemExit, match="unknown preset"):
        main(["train", "--preset", "table1/cn7/sarnet"])


@pytest.mark.slow
def test_td3_train_eval_render_end_to_end(tmp_path, capsys):
    run_dir = tmp_path / "cn3"
    args = [
        "train",
        "--env",
        "cooperative_navigation",
        "--env-kwargs",
        '{"num_agents": 3}',
        "--run-dir",
        str(run_dir),
        "--set",
        "total_env_steps=160",
        "--set",
        "num_envs=4",
        "--set",
        "buffer_capacity=64",
        "--set",
        "learning_starts=8",
        "--set",
        "batch_size=8",
        "--set",
        "segment_chunks=1",
        "--set",
        "critic_units=16",
        "--set",
        f"model={TINY_SARNET}",
        "--eval-envs",
        "4",
        "--eval-rounds",
        "1",
        "--no-progress",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    for metric in ("agents/reward", "agents/collisions", "agents/min_dist", "agents/occupied"):
        assert metric in out
    report = json.loads((run_dir / "eval.json").read_text())
    reward = report["per_seed"]["agents/reward"][0]
    dist, coll = report["per_seed"]["agents/min_dist"][0], report["per_seed"]["agents/collisions"][0]
    assert reward == pytest.approx(-(dist + coll), rel=1e-5)
    assert (run_dir / "episode.gif").is_file() and (run_dir / "curves.png").is_file()


def test_bench_defaults_to_the_suite_and_sweep_is_registered():
    from sarnet_jax.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["bench"])
    assert args.name == "suite"
    args = parser.parse_args(["bench", "envs", "--quick"])
    assert args.name == "envs" and args.rest == ["--quick"]
    args = parser.parse_args(
        ["sweep", "--metric", "return/agents", "--grid", "actor_lr=0.001,0.0003", "--out", "sweep_out"]
    )
    assert callable(args.func)
