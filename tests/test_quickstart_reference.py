"""The quickstart evidence script end to end (smoke sizes) and the CLI's
comparison with its committed reference."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import quickstart
from sarnet_jax import cli


@pytest.mark.slow  # ~3 min on 2 cores: two tiny trainings and three evaluations compile
def test_quickstart_script_writes_results_and_the_cli_compares_with_them(tmp_path, capsys, monkeypatch):
    out = tmp_path / "qs"
    results = quickstart.main(["--quick", "--seeds", "2", "--out", str(out)])
    saved = json.loads((out / "results.json").read_text())
    for part in ("random", "quickstart", "reference"):
        assert set(quickstart.COMPARED) <= set(saved[part]["aggregate"]), part
        assert all(np.isfinite(saved[part]["per_seed"]["agents/reward"]))
    assert len(saved["quickstart"]["per_seed"]["agents/reward"]) == 2
    assert saved["quick"] is True and saved["git_commit"] == results["git_commit"]
    assert (out / "curves" / "quickstart.png").exists() and (out / "runs" / "reference" / "metrics.csv").exists()
    assert not (out / "runs" / "quickstart" / "checkpoints").exists()  # logs only
    text = (out / "README.md").read_text()
    assert "| agents/reward |" in text and "random policy" in text

    monkeypatch.setattr(quickstart, "reference_path", lambda algo="ppo": out / "results.json")
    report = {"per_seed": {k: [1.0, 3.0] for k in quickstart.COMPARED}}
    cli.print_reference_comparison(report, "quickstart_td3")
    printed = capsys.readouterr().out
    line = next(ln for ln in printed.splitlines() if ln.strip().startswith("agents/reward"))
    assert "2.00" in line  # this run's mean over seeds
    ref = saved["reference"]["aggregate"]["agents/reward"]["mean"]
    assert f"{ref:.2f}" in line


def test_cli_comparison_reads_the_committed_layout(tmp_path, capsys, monkeypatch):
    agg = lambda m: {k: {"mean": m, "std": 0.0, "ci95": 0.0, "n": 3} for k in quickstart.COMPARED}  # noqa: E731
    (tmp_path / "results.json").write_text(
        json.dumps(
            {
                "random": {"aggregate": agg(-300.0)},
                "reference": {"aggregate": agg(-20.0), "env_steps_per_seed": 400_000},
            }
        )
    )
    monkeypatch.setattr(quickstart, "reference_path", lambda algo="ppo": tmp_path / "results.json")
    cli.print_reference_comparison({"per_seed": {k: [-40.0, -50.0] for k in quickstart.COMPARED}})
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.strip().startswith("agents/reward"))
    assert line.split()[1:] == ["-45.00", "-300.00", "-20.00"]


@pytest.mark.parametrize("algo", sorted(quickstart.OUTS))
def test_committed_reference_is_readable(algo):
    """The committed results of both quickstarts hold every compared metric for the CLI."""
    saved = json.loads(quickstart.reference_path(algo).read_text())
    assert saved["quick"] is False
    for part in ("random", "quickstart", "reference"):
        assert set(quickstart.COMPARED) <= set(saved[part]["aggregate"]), part


def test_missing_reference_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(quickstart, "reference_path", lambda algo="ppo": tmp_path / "none.json")
    cli.print_reference_comparison({"per_seed": {}})
    assert "no committed reference" in capsys.readouterr().out


def test_uniform_policy_acts_with_random_one_hot_actions():
    import jax

    import envs
    from sarnet_jax import models
    from sarnet_jax.evaluate import Policy

    env, _ = envs.make("cooperative_navigation", num_agents=3)
    model = models.make("rmaddpg", encoder_units=8, lstm_units=8)
    policy = Policy({"agents": model}, {"agents": "uniform"})
    policy.check_env(env)
    params = {"agents": model.init(jax.random.key(0), env.observation_space("agents").shape[0], 5, 3)}
    carry = policy.initial_carry((500,), {"agents": 3})
    obs = {"agents": jax.numpy.zeros((500, 3, env.observation_space("agents").shape[0]))}
    alive = {"agents": jax.numpy.ones((500, 3), bool)}
    _, actions, _ = policy.act(params, carry, obs, alive, jax.random.key(1))
    a = np.asarray(actions["agents"])
    assert a.shape == (500, 3, 5) and np.all(a.sum(-1) == 1.0) and set(np.unique(a)) == {0.0, 1.0}
    counts = a.reshape(-1, 5).sum(0)
    assert counts.min() > 200  # every action drawn (1500 draws, 300 expected each)


def test_reused_reference_must_match_config_seeds_and_protocol(tmp_path):
    """``--reference-from`` copies an earlier reference entry only when the
    reference run would be identical, and says where it came from."""
    config = quickstart.preset_config("ppo", 3_840_000)
    entry = {"config": json.loads(json.dumps(config.to_dict())), "aggregate": {"agents/reward": {"mean": -13.2}}}
    earlier = {
        "command": "python -m experiments.quickstart --seeds 3",
        "git_commit": "abc",
        "date": "d",
        "seeds": [0, 1, 2],
        "protocol": quickstart.PROTOCOL.to_dict(),
        "reference": entry,
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps(earlier))
    got = quickstart.reused_reference(path, config, [0, 1, 2], quickstart.PROTOCOL)
    assert got["aggregate"] == entry["aggregate"] and got["reused_from"]["git_commit"] == "abc"
    with pytest.raises(ValueError, match="seeds"):
        quickstart.reused_reference(path, config, [0, 1], quickstart.PROTOCOL)
    with pytest.raises(ValueError, match="num_epochs"):  # another budget is another run
        quickstart.reused_reference(path, quickstart.preset_config("ppo", 2_880_000), [0, 1, 2], quickstart.PROTOCOL)
    with pytest.raises(ValueError, match="protocol"):
        quickstart.reused_reference(path, config, [0, 1, 2], quickstart.PROTOCOL.replace(num_rounds=1))
    path.write_text(json.dumps(earlier | {"reference": None}))
    with pytest.raises(ValueError, match="no reference"):
        quickstart.reused_reference(path, config, [0, 1, 2], quickstart.PROTOCOL)
