"""A corrupted latest checkpoint, end to end through the command line (issue 14,
reproduction B): ``train --segments 9 --checkpoint-every 3``, truncate the largest
file of ``checkpoints/9``, train again. The damaged step is set aside (renamed,
not deleted) with one warning line, the run finishes, a third run is an ordinary
resume, and ``eval`` on a damaged latest checkpoint says which step it used.

Each command is a subprocess. The default case is a tiny REINFORCE run (about
20 s per command on two loaded cores); reproduction B's own TD3 + SARNet on
cooperative navigation (tiny sizes) compiles for a minute per command and is
``slow``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import _xla_opt
import pytest

REPO = Path(__file__).resolve().parent.parent
TIMEOUT = 420
TINY_RMADDPG = json.dumps({"name": "rmaddpg", "kwargs": {"encoder_units": 8, "lstm_units": 8}})
TINY_SARNET = json.dumps(
    {
        "name": "sarnet",
        "kwargs": {"encoder_units": 8, "lstm_units": 8, "action_units": 8, "query_units": 4, "value_units": 4},
    }
)

CASES = {
    # 9 epochs = 9 segments: the full budget is B's --segments 9
    "reinforce_tj6": [
        "--env",
        "tj6",
        "--model",
        "rmaddpg",
        "--set",
        f"model={TINY_RMADDPG}",
        "--set",
        "num_envs=2",
        "--set",
        "updates_per_epoch=1",
        "--set",
        "num_epochs=9",
        "--set",
        "eval_envs=2",
    ],
    # B: --env cooperative_navigation --model sarnet --budget ... --set critic_units=...
    # segments of 2 chunks x 2 steps x 2 envs = 8 env steps
    "td3_sarnet_cn": [
        "--env",
        "cooperative_navigation",
        "--env-kwargs",
        '{"max_steps": 4}',
        "--model",
        "sarnet",
        "--budget",
        "72",
        "--set",
        "critic_units=8",
        "--set",
        f"model={TINY_SARNET}",
        "--set",
        "num_envs=2",
        "--set",
        "chunk_len=2",
        "--set",
        "update_every=2",
        "--set",
        "buffer_capacity=16",
        "--set",
        "learning_starts=4",
        "--set",
        "batch_size=2",
        "--set",
        "segment_chunks=2",
        "--set",
        "eval_envs=2",
    ],
}
COMMON = ["--checkpoint-every", "3", "--no-render", "--eval-envs", "2", "--eval-rounds", "1", "--no-progress"]


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("SARNET_JAX_TRACEBACK", None)
    env["XLA_FLAGS"] = _xla_opt.with_flag("")  # one device, as a user's first run; the suite's opt level
    return subprocess.run(
        [sys.executable, "-m", "sarnet_jax", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT
    )


def ok(result: subprocess.CompletedProcess) -> str:
    out = result.stdout + result.stderr
    assert result.returncode == 0, out[-4000:]
    assert "Traceback" not in out and "Event loop is closed" not in out, out[-4000:]
    return result.stderr


def checkpoint_warnings(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "checkpoint" in ln.lower()]


def truncate_largest_file(step_dir: Path) -> None:
    big = max((p for p in step_dir.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    with big.open("r+b") as f:
        f.truncate(big.stat().st_size // 2)


def snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", ["reinforce_tj6", pytest.param("td3_sarnet_cn", marks=pytest.mark.slow)])
def test_corrupted_latest_checkpoint_is_set_aside_and_the_run_finishes(tmp_path, case):
    # B with --segments 9 throughout (the tiny TD3 budget alone would end at segment 8)
    train = ["train", *CASES[case], *COMMON, "--segments", "9", "--run-dir", "runs/c"]
    run_dir, ckpts = tmp_path / "runs" / "c", tmp_path / "runs" / "c" / "checkpoints"

    ok(cli(*train, "--no-eval", cwd=tmp_path))
    assert sorted(p.name for p in ckpts.iterdir()) == ["6", "9"]
    truncate_largest_file(ckpts / "9")
    damaged = snapshot(ckpts / "9")

    # rerun B: falls back to 6, sets 9 aside, trains 7..9 and evaluates
    result = cli(*train, cwd=tmp_path)
    stderr = ok(result)
    warnings = checkpoint_warnings(stderr)
    assert len(warnings) == 1, stderr
    assert warnings[0].startswith("warning: checkpoint 9 in ") and "unreadable (" in warnings[0]
    assert warnings[0].endswith("; set aside as 9.unreadable; using checkpoint 6")
    assert "trained 9 segments" in result.stdout
    assert sorted(p.name for p in ckpts.iterdir()) == ["6", "9", "9.unreadable"]
    assert snapshot(ckpts / "9.unreadable") == damaged  # renamed, byte for byte, not deleted
    assert json.loads((run_dir / "eval.json").read_text())["checkpoint_step"] == 9
    assert json.loads((run_dir / "run.json").read_text())["segments_done"] == 9

    # a third run is an ordinary resume of the finished run: nothing to warn about
    result = cli(*train, "--no-eval", cwd=tmp_path)
    assert checkpoint_warnings(ok(result)) == [] and "trained 9 segments" in result.stdout

    # eval on a damaged latest checkpoint says which step it used, and renames nothing
    truncate_largest_file(ckpts / "9")
    result = cli("eval", "runs/c", "--envs", "2", "--rounds", "1", cwd=tmp_path)
    warnings = checkpoint_warnings(ok(result))
    assert len(warnings) == 1 and warnings[0].endswith("; using checkpoint 6"), warnings
    assert json.loads((run_dir / "eval.json").read_text())["checkpoint_step"] == 6
    assert sorted(p.name for p in ckpts.iterdir()) == ["6", "9", "9.unreadable"]
