"""The MAPPO side-by-side tooling: ``experiments.jaxmarl_mappo`` runs a
JaxMARL-layout baseline file from a checkout (here a stand-in checkout whose
``make_train`` logs through ``wandb`` from inside the jit, as JaxMARL's does)
and records its curve with wall-clock times; ``experiments.jaxmarl_spread``
turns both sides' records into returns at equal wall clock and a plot."""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest

from experiments import configs, jaxmarl_mappo, jaxmarl_spread

FAKE_BASELINE = """
import hydra, wandb
import jax, jax.numpy as jnp
from omegaconf import OmegaConf

def make_train(config):
    assert isinstance(config["LR"], float), config["LR"]  # "2e-3" in the YAML
    updates = int(config["TOTAL_TIMESTEPS"]) // (config["NUM_ENVS"] * config["NUM_STEPS"])
    def train(rng):
        def step(count, _):
            def callback(m):
                wandb.log({"returns": m["r"], "env_step": m["u"] * config["NUM_ENVS"] * config["NUM_STEPS"],
                           "vector": jnp.zeros(2)})
            jax.experimental.io_callback(callback, None, {"r": -10.0 + count, "u": count})
            return count + 1, None
        return jax.lax.scan(step, 0, None, updates)[0]
    return train
"""


@pytest.fixture
def fake_jaxmarl(tmp_path):
    root = tmp_path / "JaxMARL"
    (root / jaxmarl_mappo.CONFIG).parent.mkdir(parents=True)
    (root / jaxmarl_mappo.BASELINE).write_text(textwrap.dedent(FAKE_BASELINE))
    (root / jaxmarl_mappo.CONFIG).write_text(
        '"LR": 2e-3\n"NUM_ENVS": 2\n"NUM_STEPS": 5\n"TOTAL_TIMESTEPS": 30\n"SEED": 1\n"WANDB_MODE": "online"\n'
        '"ENV_NAME": "MPE_simple_spread_v3"\n'
    )
    return root


def test_mappo_driver_records_the_baselines_own_logged_curve(fake_jaxmarl, tmp_path):
    out = tmp_path / "mappo.json"
    args = ["--jaxmarl-repo", str(fake_jaxmarl), "--seed", "3", "--out", str(out), "--eval-episodes", "0"]
    assert jaxmarl_mappo.main(args) == 0
    record = json.loads(out.read_text())
    assert record["config"]["SEED"] == 3 and record["config"]["WANDB_MODE"] == "disabled"
    assert record["config"]["LR"] == pytest.approx(2e-3)
    curve = record["curve"]
    assert [r["returns"] for r in curve] == [-10.0, -9.0, -8.0]
    assert [r["env_step"] for r in curve] == [0.0, 10.0, 20.0]
    assert "vector" not in curve[0]  # only scalars are kept
    walls = [r["wall_s"] for r in curve]
    assert walls == sorted(walls) and record["wall_time_s"] >= walls[-1]
    # the steps done after each update count that update's rollout
    steps = [p["env_steps"] for p in jaxmarl_spread.mappo_curve(record)]
    assert steps == [10.0, 20.0, 30.0]


def test_mappo_driver_rejects_a_directory_that_is_not_a_checkout(tmp_path):
    with pytest.raises(SystemExit, match="JaxMARL checkout"):
        jaxmarl_mappo.main(["--jaxmarl-repo", str(tmp_path), "--out", str(tmp_path / "x.json")])


def test_returns_at_equal_wall_clock_and_the_report(tmp_path):
    ours_rows = [{"env_steps": 1000.0 * i, "wall_s": 10.0 * i, "train/reward": -50.0 + i} for i in range(1, 7)]
    curve = jaxmarl_spread.our_curve(ours_rows)
    assert jaxmarl_spread.at_time(curve, 35.0) == pytest.approx(-48.0)  # the points at 10, 20, 30 s
    assert math.isnan(jaxmarl_spread.at_time(curve, 5.0))
    mappo = {
        "config": {"SEED": 0, "NUM_ENVS": 2, "NUM_STEPS": 5},
        "jaxmarl_commit": "abc",
        "wall_time_s": 50.0,
        "curve": [{"env_steps": 10.0 * i, "wall_s": 12.0 * i, "returns": -60.0 + i} for i in range(1, 5)],
    }
    results = {
        "command": "cmd",
        "git_commit": "def",
        "date": "today",
        "machine": "test",
        "ours": [{"seed": 0, "wall_time_s": 60.0, "curve": curve}],
        "mappo": [mappo],
    }
    text = jaxmarl_spread.markdown(results)
    assert "| 50 | -46.00 | -57.00 |" in text  # the last 3 points up to the shorter run's end
    jaxmarl_spread.plot(results, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_spread_v3_preset_is_valid_and_anneals_over_the_whole_run():
    config = configs.spread_v3_ppo_config(budget=300_000)
    config.validate()
    assert config.env == "jaxmarl" and config.detach_gap == 25 and config.episodes_per_update == 2
    assert config.lr_anneal_updates == config.num_epochs * config.updates_per_epoch
    assert configs.env_steps_of(config) == 288_000  # whole epochs of 10 updates × 64 envs × 2 × 25 steps


def test_spread_v3_td3_preset_is_the_fast_td3_preset_with_soft_actions_and_5_step_chunks():
    pytest.importorskip("jaxmarl")
    config = configs.spread_v3_td3_config(budget=200_000)
    config.validate()  # TD3 refuses the discrete action type (an index cannot take a soft action vector)
    assert dict(config.env_kwargs) == {"env_id": "MPE_simple_spread_v3", "action_type": "Continuous"}
    assert (config.chunk_len, config.num_envs, config.update_every, config.batch_size) == (5, 32, 1, 32)
    fast = configs.fast_td3_config("jaxmarl", configs.SPREAD_V3_TD3_ENV, "sarnet", budget=200_000, chunk_len=5)
    assert config == fast and configs.env_steps_of(config) == 199_200  # whole rounds of 32 envs × 5 steps
    with pytest.raises(Exception, match="must divide the episode length"):
        configs.fast_td3_config("jaxmarl", configs.SPREAD_V3_TD3_ENV, "sarnet", budget=200_000)
    quick = configs.spread_v3_td3_config(budget=1, quick=True)
    quick.validate()
    assert quick.chunk_len == 5 and configs.env_steps_of(quick) == 80
    assert jaxmarl_spread.our_label(config) == "SARNet-TD3" and jaxmarl_spread.algo_tag(config) == "td3"
    assert jaxmarl_spread.our_label(configs.spread_v3_ppo_config(budget=300_000)) == "SARNet-PPO"


def test_mappo_records_reused_from_an_earlier_results_file(tmp_path):
    entry = {"config": {"SEED": 0}, "curve": [{"env_steps": 10.0, "wall_s": 1.0, "returns": -5.0}]}
    earlier = tmp_path / "results.json"
    earlier.write_text(json.dumps({"mappo": [entry], "ours": []}))
    assert jaxmarl_spread.load_mappo(None, earlier) == [entry]
    for bad, match in (({"ours": []}, "not a results.json"), ({"mappo": [{"curve": []}]}, "hold no curve")):
        earlier.write_text(json.dumps(bad))
        with pytest.raises(SystemExit, match=match):
            jaxmarl_spread.load_mappo(None, earlier)
    with pytest.raises(SystemExit, match="not a results.json"):
        jaxmarl_spread.load_mappo(None, tmp_path / "missing.json")
    # the report names our side from the record; a TD3 run's evaluation is its deterministic policy
    results = {
        "command": "cmd",
        "git_commit": "def",
        "date": "today",
        "machine": "test",
        "label": "SARNet-TD3",
        "our_key": "return/agents",
        "ours": [
            {
                "seed": 0,
                "wall_time_s": 60.0,
                "curve": entry["curve"],
                "evaluation_per_agent_return": {"episodes": 8, "deterministic": -12.5},
            }
        ],
        "mappo": [entry | {"wall_time_s": 50.0}],
    }
    text = jaxmarl_spread.markdown(results)
    assert text.startswith("# SARNet-TD3 against") and "ours `return/agents`" in text
    assert "| SARNet-TD3 seed 0 | 60 | 10 | n/a | -12.50 |" in text


def test_mappo_driver_leaves_no_stand_in_module_behind(fake_jaxmarl, tmp_path):
    import sys

    before = {name: sys.modules.get(name) for name in ("hydra", "omegaconf", "wandb")}
    jaxmarl_mappo.main(["--jaxmarl-repo", str(fake_jaxmarl), "--out", str(tmp_path / "m.json"), "--eval-episodes", "0"])
    assert {name: sys.modules.get(name) for name in before} == before


def test_mappo_actor_evaluation_is_the_per_agent_episode_return():
    """A stand-in ``ActorRNN`` that always picks action 1 for agent 0 and the
    no-op for the others (its logits read the agent from the observation
    batch layout): the evaluation equals a plain step loop with those actions."""
    jaxmarl = pytest.importorskip("jaxmarl")
    import types

    import distrax
    import jax
    import jax.numpy as jnp

    episodes = 4

    class FixedActor:
        def __init__(self, action_dim, config):
            self.action_dim = action_dim

        def apply(self, params, hidden, x):
            obs, _ = x  # [1, N·E, obs], agent-major rows
            agent = jnp.arange(obs.shape[1]) // episodes
            logits = jnp.where((agent == 0)[:, None], jnp.eye(self.action_dim)[1], jnp.eye(self.action_dim)[0])
            return hidden, distrax.Categorical(logits=10.0 * logits[None])

    config = {"ENV_NAME": "MPE_simple_spread_v3", "ENV_KWARGS": {}, "GRU_HIDDEN_DIM": 8}
    key = jax.random.PRNGKey(7)
    got = jaxmarl_mappo.evaluate_actor(
        types.SimpleNamespace(ActorRNN=FixedActor), config, None, key, episodes=episodes, greedy=True
    )
    env = jaxmarl.make("MPE_simple_spread_v3")
    key_reset, key_run = jax.random.split(key)
    _, state = jax.vmap(env.reset)(jax.random.split(key_reset, episodes))
    actions = {a: jnp.full(episodes, 1 if i == 0 else 0, jnp.int32) for i, a in enumerate(env.agents)}
    total = 0.0
    for k in jax.random.split(key_run, env.max_steps):
        _, k_env = jax.random.split(k)
        _, state, reward, _, _ = jax.vmap(env.step)(jax.random.split(k_env, episodes), state, actions)
        total += np.mean([np.asarray(reward[a]) for a in env.agents])
    assert got == pytest.approx(float(total), rel=1e-5) and got < 0


@pytest.mark.slow  # ~27 s: trains a tiny run end to end
def test_our_run_survives_a_failed_evaluation_and_evaluates_per_agent(tmp_path, monkeypatch):
    """``train_ours`` at smoke sizes: when the evaluation fails, the rerun
    resumes the finished run (no retraining: the same curve and wall time)
    instead of deleting it, and the evaluation is the per-agent return."""
    pytest.importorskip("jaxmarl")
    import json

    config = configs.spread_v3_ppo_config(budget=1, quick=True)
    real = jaxmarl_spread.evaluate_ours

    def broken(*args, **kwargs):
        raise RuntimeError("evaluation failed")

    monkeypatch.setattr(jaxmarl_spread, "evaluate_ours", broken)
    with pytest.raises(RuntimeError):
        jaxmarl_spread.train_ours(config, 0, tmp_path, eval_episodes=4)
    run_dir = tmp_path / "runs" / "sarnet_ppo_seed0"
    assert jaxmarl_spread._same_run(run_dir, config, 0)
    assert not jaxmarl_spread._same_run(run_dir, config.replace(entropy_coeff=0.02), 0)
    assert not jaxmarl_spread._same_run(run_dir, config, 1)
    trained = json.loads((run_dir / "run.json").read_text())
    monkeypatch.setattr(jaxmarl_spread, "evaluate_ours", real)
    got = jaxmarl_spread.train_ours(config, 0, tmp_path, eval_episodes=4)
    assert got["wall_time_s"] == pytest.approx(trained["wall_time_s"], abs=5.0)  # only the reload added
    assert len(got["curve"]) == config.num_segments
    ev = got["evaluation_per_agent_return"]
    assert ev["episodes"] == 4 and math.isfinite(ev["sampled"])
    assert -200.0 < ev["greedy"] < 0.0  # a per-agent 25-step return, not summed over agents
    assert not (run_dir / "checkpoints").exists()  # logs only once it is done


@pytest.mark.slow  # ~40 s: trains a tiny TD3 run end to end
def test_our_td3_run_evaluates_its_deterministic_policy_per_agent(tmp_path):
    pytest.importorskip("jaxmarl")
    # two segments of 5 chunk rounds: one whole 25-step episode per environment each
    config = configs.spread_v3_td3_config(budget=1, quick=True).replace(total_env_steps=4 * 5 * 10, segment_chunks=5)
    got = jaxmarl_spread.train_ours(config, 0, tmp_path, eval_episodes=4)
    assert (tmp_path / "runs" / "sarnet_td3_seed0" / "metrics.csv").is_file()
    assert len(got["curve"]) == config.num_segments and all(math.isfinite(p["returns"]) for p in got["curve"])
    ev = got["evaluation_per_agent_return"]
    assert set(ev) == {"episodes", "deterministic"} and -200.0 < ev["deterministic"] < 0.0
