"""User errors at the command line: one line on stderr naming what is wrong and
what to do, exit status 2 for usage errors and 1 for run failures, no Python
traceback, and (for ``train``) nothing compiled or written first.

Every check runs ``python -m sarnet_jax`` in a subprocess; each one fails before
any JAX compilation, so the whole file takes seconds per case. Issue 14,
section 2, items 2, 3, 4, 7 and 10."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
TIMEOUT = 180  # generous for a loaded 2-core machine; a compile would take longer than the import alone
TINY_MODEL = json.dumps({"name": "rmaddpg", "kwargs": {"encoder_units": 8, "lstm_units": 8}})
JAXMARL_KWARGS = json.dumps({"env_id": "MPE_simple_spread_v3", "action_type": "Continuous"})


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("SARNET_JAX_TRACEBACK", None)
    return env


def cli(*args: str, cwd: Path, code: str | None = None) -> subprocess.CompletedProcess:
    """``python -m sarnet_jax ARGS`` (or ``python -c CODE ARGS``) in ``cwd``."""
    head = ["-c", code] if code is not None else ["-m", "sarnet_jax"]
    return subprocess.run(
        [sys.executable, *head, *args], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT
    )


def assert_error(result: subprocess.CompletedProcess, status: int, *fragments: str, only_line: bool = True) -> str:
    """Exit ``status``, no traceback, exactly one ``sarnet-jax <cmd>: error:``
    line on stderr (the only stderr line when ``only_line``) holding every
    fragment; returns that line."""
    out = result.stdout + result.stderr
    assert "Traceback" not in out, out
    assert result.returncode == status, (result.returncode, out)
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("sarnet-jax") and ": error: " in ln]
    assert len(errors) == 1, result.stderr
    if only_line:
        assert lines == errors, result.stderr
    for fragment in fragments:
        assert fragment in errors[0], (fragment, errors[0])
    return errors[0]


def assert_not_trained(result: subprocess.CompletedProcess) -> None:
    """Rejected before the run started (``training ...`` is printed just before compiling)."""
    assert "training " not in result.stdout, result.stdout


@pytest.fixture
def cwd(tmp_path: Path) -> Path:
    work = tmp_path / "work"
    work.mkdir()
    return work


def _tiny_reinforce_run_dir(path: Path, *, checkpoints: tuple[int, ...] = ()) -> Path:
    """A run directory as ``train`` writes it (config.json + run.json), with
    fake ``checkpoints/<step>/`` directories holding garbage."""
    from sarnet_jax.algos.reinforce import ReinforceConfig
    from sarnet_jax.algos.td3 import TeamModel

    config = ReinforceConfig(
        env="tj6",
        model=TeamModel.from_dict(json.loads(TINY_MODEL)),
        num_envs=3,
        updates_per_epoch=2,
        num_epochs=2,
        eval_envs=2,
    )
    path.mkdir(parents=True)
    (path / "config.json").write_text(config.to_json())
    (path / "run.json").write_text(json.dumps({"algo": "reinforce", "seeds": [0]}))
    for step in checkpoints:
        (path / "checkpoints" / str(step) / "state").mkdir(parents=True)
        (path / "checkpoints" / str(step) / "state" / "garbage").write_text("not a checkpoint")
    return path


def _snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() if p.is_file() else b"<dir>" for p in sorted(path.rglob("*"))}


# ------------------------------------------------------------ item 2: ignored input
def test_budget_zero_is_rejected_not_replaced_by_the_default(cwd):
    result = cli("train", "--budget", "0", "--run-dir", "r", cwd=cwd)
    assert_error(result, 2, "--budget", "got 0")
    assert not (cwd / "r").exists()


def test_env_kwargs_reach_a_preset(cwd):
    # num_agents=4 is not a size cooperative navigation accepts: the error proves it was applied
    result = cli(
        "train", "--preset", "table1/cn6/sarnet", "--env-kwargs", '{"num_agents": 4}', "--run-dir", "r", cwd=cwd
    )
    assert_error(result, 2, "invalid configuration", "num_agents")
    assert_not_trained(result)
    assert not (cwd / "r").exists()


def test_env_kwargs_are_merged_into_the_preset_config():
    from sarnet_jax.cli import build_config, build_parser

    parser = build_parser()
    config, name = build_config(
        parser.parse_args(["train", "--preset", "table1/cn6/sarnet", "--env-kwargs", '{"num_agents": 10}'])
    )
    assert name == "table1_cn6_sarnet" and dict(config.env_kwargs) == {"num_agents": 10}
    config, _ = build_config(parser.parse_args(["train", "--env-kwargs", '{"num_agents": 6}']))
    # merged into the quickstart's
    assert dict(config.env_kwargs) == {
        "num_agents": 6,
        "occupancy_penalty": 0.0,
        "discrete_actions": True,
        "coverage_weight": 1.0,
    }
    config, _ = build_config(
        parser.parse_args(["train", "--preset", "table2/tj6/sarnet", "--env-kwargs", '{"max_steps": 30}'])
    )
    assert dict(config.env_kwargs) == {"max_steps": 30}
    config, _ = build_config(
        parser.parse_args(
            [
                "train",
                "--preset",
                "quickstart_td3",
                "--env-kwargs",
                '{"num_agents": 6}',
                "--set",
                'env_kwargs={"num_agents": 10}',
            ]
        )
    )
    assert dict(config.env_kwargs) == {"num_agents": 10}  # --set applies last


def test_preset_and_env_together_are_refused(cwd):
    result = cli("train", "--preset", "table1/cn6/sarnet", "--model", "tarmac", "--run-dir", "r", cwd=cwd)
    assert_error(result, 2, "--preset", "--env/--model", "alternatives")
    assert not (cwd / "r").exists()


def test_max_steps_zero_is_rejected_at_the_cli(cwd):
    result = cli("train", "--env-kwargs", '{"max_steps": 0}', "--run-dir", "r", cwd=cwd)
    assert_error(result, 2, "max_steps", "got 0")
    assert not (cwd / "r").exists()


@pytest.mark.parametrize("value", [0, -5, 2.5, True, 2**31])
def test_envs_make_rejects_bad_max_steps(value):
    import envs

    for name in ("cooperative_navigation", "tj6"):
        with pytest.raises(ValueError, match="max_steps"):
            envs.make(name, max_steps=value)


def test_configs_reject_max_steps_zero():
    from sarnet_jax.algos.reinforce import ReinforceConfig
    from sarnet_jax.algos.td3 import TD3Config
    from sarnet_jax.training.config import ConfigError

    with pytest.raises(ConfigError, match="env_kwargs.*max_steps"):
        TD3Config(env_kwargs={"num_agents": 3, "max_steps": 0})
    with pytest.raises(ConfigError, match="env_kwargs.*max_steps"):
        ReinforceConfig(env_kwargs={"max_steps": -1})


# ------------------------------------------------------ item 3: no tracebacks
@pytest.mark.parametrize("kwargs, fragment", [("{bad", "not valid JSON"), ("[3]", "expected a JSON object")])
def test_malformed_env_kwargs(cwd, kwargs, fragment):
    assert_error(cli("train", "--env-kwargs", kwargs, cwd=cwd), 2, "--env-kwargs", fragment)


def test_seeds_zero(cwd):
    assert_error(cli("train", "--seeds", "0", "--run-dir", "r", cwd=cwd), 2, "--seeds", "got 0")
    assert not (cwd / "r").exists()


def test_unusable_run_dir(cwd):
    (cwd / "a_file").write_text("")
    result = cli("train", "--run-dir", str(cwd / "a_file" / "run"), cwd=cwd)
    assert_error(result, 2, "--run-dir", "is not a directory")
    assert_not_trained(result)


def test_unknown_preset_field_and_env(cwd):
    assert_error(cli("train", "--preset", "table1/cn7/sarnet", cwd=cwd), 2, "unknown preset", "--list-presets")
    assert_error(cli("train", "--set", "num_env=3", cwd=cwd), 2, "no field 'num_env'")
    assert_error(cli("train", "--env", "nowhere", cwd=cwd), 2, "'nowhere' is not registered")


@pytest.mark.parametrize("command", ["eval", "render"])
def test_eval_and_render_on_a_missing_or_empty_directory(cwd, command):
    assert_error(cli(command, "missing", cwd=cwd), 2, "missing does not exist")
    (cwd / "empty").mkdir()
    assert_error(cli(command, "empty", cwd=cwd), 2, "is not a run directory", "config.json")
    assert list((cwd / "empty").iterdir()) == []


def test_eval_envs_zero(cwd):
    assert_error(cli("eval", "somewhere", "--envs", "0", cwd=cwd), 2, "--envs", "got 0")


def test_corrupt_config_json(cwd):
    run = _tiny_reinforce_run_dir(cwd / "run")
    (run / "config.json").write_text('{"num_envs": ')
    assert_error(cli("eval", "run", cwd=cwd), 2, "config.json", "not a valid ReinforceConfig")
    (run / "config.json").write_text('{"num_envz": 3}')
    assert_error(cli("eval", "run", cwd=cwd), 2, "config.json", "num_envz")
    before = _snapshot(run)
    result = cli("train", "--env", "tj6", "--model", "rmaddpg", "--run-dir", "run", cwd=cwd)
    assert_error(result, 2, "config.json")
    assert _snapshot(run) == before


def test_a_run_directory_without_checkpoints(cwd):
    _tiny_reinforce_run_dir(cwd / "run")
    assert_error(cli("eval", "run", cwd=cwd), 2, "checkpoints does not exist (no checkpoint)", "train")


def test_all_checkpoints_unreadable_is_a_run_failure(cwd):
    _tiny_reinforce_run_dir(cwd / "run", checkpoints=(2,))
    # orbax and the fallback warn about the damaged step on stderr; the error itself is one line
    assert_error(
        cli("eval", "run", "--envs", "2", "--rounds", "1", cwd=cwd), 1, "no readable checkpoint", only_line=False
    )


_PATCHED_TRAIN = """
import sys
from sarnet_jax import rundir, runs
from sarnet_jax.training.checkpoint import CheckpointError
from sarnet_jax.training.loop import NonFiniteMetricError

KIND = sys.argv.pop(1)

def failing_train(*args, **kwargs):
    if KIND == "nan":
        raise NonFiniteMetricError("non-finite metrics in segment 3: loss/critic=nan. Training stopped; "
                                   "this segment's state was not checkpointed, the last good checkpoint is kept.")
    if KIND == "checkpoint":
        raise CheckpointError(
            "no readable checkpoint in /x/checkpoints; tried steps [9, 6]:\\n  step 9: bad\\n  step 6: bad"
        )
    raise OSError(28, "No space left on device")

runs.train = failing_train
from sarnet_jax.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(
    "kind, fragment",
    [
        ("nan", "non-finite metrics in segment 3"),
        ("checkpoint", "no readable checkpoint"),
        ("oserror", "No space left on device"),
    ],
)
def test_run_failures_during_training_exit_1_with_one_line(cwd, kind, fragment):
    """The NaN guard's stop, unreadable checkpoints on resume and I/O errors
    (``runs.train`` replaced by one that raises, so nothing is compiled)."""
    result = cli(kind, "train", "--run-dir", "r", "--no-progress", cwd=cwd, code=_PATCHED_TRAIN)
    line = assert_error(result, 1, fragment)
    assert "\n" not in line and "step 9: bad" not in result.stderr


@pytest.mark.slow
def test_the_nan_guard_stop_end_to_end(cwd):
    """A real REINFORCE run whose learning rate overflows the loss (about 30 s)."""
    result = cli(
        "train",
        "--env",
        "tj6",
        "--model",
        "rmaddpg",
        "--run-dir",
        "r",
        "--no-progress",
        "--no-eval",
        "--no-render",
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
        "--set",
        "learning_rate=1e30",
        cwd=cwd,
    )
    assert_error(result, 1, "non-finite metrics", "Training stopped")


# ----------------------------------------------- item 4: validated before compiling
@pytest.mark.parametrize(
    "option, value",
    [
        ("--checkpoint-every", "0"),
        ("--segments", "-1"),
        ("--segments", "0"),
        ("--eval-envs", "0"),
        ("--eval-rounds", "-2"),
        ("--seed", "-1"),
    ],
)
def test_bad_train_options_are_rejected_before_anything_runs(cwd, option, value):
    result = cli("train", option, value, "--run-dir", "r", cwd=cwd)
    assert_error(result, 2, option, f"got {value}")
    assert not (cwd / "r").exists()


def test_fewer_segments_than_a_finished_run_holds(cwd):
    run = cwd / "r"
    (run / "checkpoints" / "9").mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"algo": "td3", "seeds": [0], "segments_done": 9}))
    before = _snapshot(run)
    result = cli("train", "--run-dir", "r", "--segments", "3", cwd=cwd)
    assert_error(result, 2, "--segments 3", "9 segments", "--segments 9 or more")
    assert_not_trained(result)
    assert _snapshot(run) == before  # run.json untouched, no config.json written


def test_runs_train_checks_before_writing(tmp_path):
    from sarnet_jax import rundir, runs
    from sarnet_jax.algos.td3 import TD3Config
    from sarnet_jax.training.config import ConfigError

    config = TD3Config(
        num_envs=4,
        buffer_capacity=64,
        learning_starts=8,
        batch_size=8,
        segment_chunks=1,
        total_env_steps=160,
        critic_units=16,
    )
    run = tmp_path / "r"
    for kwargs, match in [
        (dict(seeds=()), "seeds"),
        (dict(seeds=(-1,)), "seeds"),
        (dict(num_segments=0), "num_segments"),
        (dict(checkpoint_every=0), "checkpoint_every"),
    ]:
        with pytest.raises(ConfigError, match=match):
            runs.train(config, run, progress=False, **kwargs)
    assert not run.exists()
    (run / "checkpoints" / "5").mkdir(parents=True)
    with pytest.raises(ConfigError, match="num_segments=2 is below the 5 segments"):
        runs.train(config, run, num_segments=2, progress=False)
    assert sorted(p.name for p in run.iterdir()) == ["checkpoints"]
    (tmp_path / "f").write_text("")
    with pytest.raises(rundir.RunDirError, match="not a directory"):
        runs.train(config, tmp_path / "f" / "r", progress=False)


# ------------------------------------------------------- item 7: int32 and numpy
@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--budget", str(2**31)], "--budget"),
        (["--set", f"num_envs={2**31}"], "num_envs must be <= 2147483647"),
        (
            ["--preset", "quickstart_td3", "--set", f"total_env_steps={3 * 10**9}"],
            "total_env_steps must be <= 2147483647",
        ),
        (["--seed", str(2**31 - 1), "--seeds", "2"], "--seed"),
    ],
)
def test_sizes_beyond_int32_are_rejected(cwd, args, fragment):
    result = cli("train", *args, "--run-dir", "r", cwd=cwd)
    assert_error(result, 2, fragment)
    assert not (cwd / "r").exists()


def test_numpy_scalars_are_accepted_and_stored_as_python_scalars():
    from sarnet_jax.algos.reinforce import ReinforceConfig
    from sarnet_jax.algos.td3 import TD3Config
    from sarnet_jax.evaluate import EvalConfig
    from sarnet_jax.training.config import ConfigError, check_float, check_int

    config = TD3Config(
        num_envs=np.int64(4),
        buffer_capacity=np.int32(64),
        learning_starts=np.uint16(8),
        batch_size=8,
        segment_chunks=1,
        total_env_steps=np.int64(160),
        gamma=np.float32(0.5),
        prioritized=np.bool_(False),
        env_kwargs={"num_agents": np.int64(3)},
    )
    assert type(config.num_envs) is int and type(config.gamma) is float and type(config.prioritized) is bool
    assert type(config.env_kwargs["num_agents"]) is int
    assert TD3Config.from_json(config.to_json()) == config
    assert type(ReinforceConfig(num_envs=np.int8(3)).num_envs) is int
    assert EvalConfig(num_envs=np.int64(3), num_rounds=np.int32(1)).num_episodes == 3
    assert check_int(np.int64(3), "n") == 3 and type(check_int(np.int64(3), "n")) is int
    assert check_float(np.float32(0.5), "x") == 0.5
    for bad, match in [
        (2**31, "<= 2147483647"),
        (np.int64(2**40), "<= 2147483647"),
        (3.0, "must be an int"),
        (np.bool_(True), "must be an int"),
        (np.float64(3.0), "must be an int"),
    ]:
        with pytest.raises(ConfigError, match=match):
            check_int(bad, "n")
    with pytest.raises(ConfigError, match="finite"):
        check_float(10**400, "x")
    with pytest.raises(ConfigError, match="num_envs must be <= 2147483647"):
        TD3Config(num_envs=2**31)


# ----------------------------------------------------- item 10: the JaxMARL path
def _jaxmarl_available() -> bool:
    try:
        import jaxmarl  # noqa: F401
    except Exception:  # noqa: BLE001
        return False
    return True


needs_jaxmarl = pytest.mark.skipif(not _jaxmarl_available(), reason="needs the jaxmarl extra")


def test_overrides_apply_before_one_validation():
    from sarnet_jax.algos.td3 import TD3Config
    from sarnet_jax.training.config import ConfigError, deferred_validation, validate_all

    with deferred_validation():
        config = TD3Config(num_envs=0)  # invalid on its own
        config = config.replace(
            num_envs=4, buffer_capacity=64, learning_starts=8, batch_size=8, segment_chunks=1, total_env_steps=160
        )
    assert validate_all(config) is config
    with deferred_validation():
        bad = TD3Config(chunk_len=7)
    with pytest.raises(ConfigError, match="chunk_len=7"):
        validate_all(bad)
    with pytest.raises(ConfigError, match="num_envs"):
        TD3Config(num_envs=0)  # outside the context configs validate on construction again


@needs_jaxmarl
def test_jaxmarl_chunk_len_set_or_fitted(capsys):
    from sarnet_jax.cli import UsageError, build_config, build_parser

    parser = build_parser()
    base = ["train", "--env", "jaxmarl", "--env-kwargs", JAXMARL_KWARGS, "--model", "rmaddpg"]
    config, name = build_config(parser.parse_args([*base, "--set", "chunk_len=5"]))
    assert name == "jaxmarl_rmaddpg" and config.chunk_len == 5
    capsys.readouterr()
    config, _ = build_config(parser.parse_args(base))  # the preset's 10 does not divide the 25-step episode
    assert 25 % config.chunk_len == 0 and config.chunk_len % config.update_every == 0
    assert "chunk_len=5" in capsys.readouterr().out
    with pytest.raises(UsageError, match="chunk_len=10 must divide the episode length max_steps=25"):
        build_config(parser.parse_args([*base, "--set", "chunk_len=10"]))


@needs_jaxmarl
def test_jaxmarl_readme_command_passes_validation(cwd):
    """The README's command gets past the config: an unusable --run-dir is
    what then stops it, before compiling (a bad chunk_len is checked in process
    above)."""
    (cwd / "a_file").write_text("")
    result = cli(
        "train",
        "--env",
        "jaxmarl",
        "--env-kwargs",
        JAXMARL_KWARGS,
        "--model",
        "rmaddpg",
        "--set",
        "chunk_len=5",
        "--run-dir",
        "a_file/r",
        cwd=cwd,
    )
    assert_error(result, 2, "--run-dir")
