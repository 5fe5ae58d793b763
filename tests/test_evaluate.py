"""The evaluation protocol: episode sums, the int() variant, crash-free
fractions, acting modes, seed statistics and recording."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _counting_env import CountingEnv
from flax import struct

import envs
from sarnet_jax import models
from sarnet_jax.evaluate import (
    EvalConfig,
    Policy,
    evaluate,
    logits_to_action,
    make_evaluate,
    protocol_metrics,
    record_episode,
    run_episodes,
)
from sarnet_jax.models.base import Model, ModelOutput
from sarnet_jax.seed_stats import aggregate_seeds, format_ci, t_quantile_975


# ----------------------------------------------------------- probe setup
@struct.dataclass
class _NoCarry:
    dummy: jax.Array


def constant_model(logits: list[float]) -> Model:
    """A model whose every agent outputs the given logits (no parameters used)."""

    def init(key, obs_dim, action_dim, num_agents):
        return {"bias": jnp.asarray(logits, jnp.float32)}

    def initial_carry(batch_shape, num_agents):
        shape = (batch_shape,) if isinstance(batch_shape, int) else tuple(batch_shape)
        return _NoCarry(jnp.zeros(shape + (num_agents,)))

    def apply(params, carry, obs, alive, key, train):
        out = jnp.broadcast_to(params["bias"], obs.shape[:-1] + params["bias"].shape)
        return carry, ModelOutput(logits=out)

    return Model("constant", init, initial_carry, apply)


def _policy(logits, mode="categorical"):
    model = constant_model(logits)
    return Policy({"agents": model}, {"agents": mode}), {"agents": model.init(None, 1, 2, 2)}


T = 5
ENV = CountingEnv()


@pytest.fixture(scope="module")
def gas_metrics():
    policy, params = _policy([30.0, -30.0])
    cfg = EvalConfig(num_envs=3, num_rounds=2, truncate=True)
    fn = jax.jit(lambda p, k: run_episodes(ENV, ENV.default_params, policy, p, k, cfg))
    return fn(params, jax.random.key(0))


# ------------------------------------------------------------------ tests
def test_episode_sums_are_per_agent_per_episode(gas_metrics):
    sums = gas_metrics
    x = sums.benchmark["agents"]["x"]
    assert x.shape == (2, 3, 2)  # [rounds, envs, agents]
    expected = np.array([sum(t + 0.25 + 0.5 * i for t in range(1, T + 1)) for i in range(2)])
    np.testing.assert_allclose(np.asarray(x), np.broadcast_to(expected, (2, 3, 2)), rtol=1e-6)
    # int() truncates each step's value toward zero before summing
    expected_int = np.array([sum(math.trunc(t + 0.25 + 0.5 * i) for t in range(1, T + 1)) for i in range(2)])
    np.testing.assert_allclose(np.asarray(sums.benchmark_int["agents"]["x"])[0, 0], expected_int)
    expected_neg = np.array([sum(math.trunc(-(t + 0.25 + 0.5 * i)) for t in range(1, T + 1)) for i in range(2)])
    np.testing.assert_allclose(np.asarray(sums.benchmark_int["agents"]["neg"])[0, 0], expected_neg)
    np.testing.assert_allclose(np.asarray(sums.returns["agents"]), -np.asarray(x), rtol=1e-6)


def test_protocol_metrics_means_and_success(gas_metrics):
    m = {k: float(v) for k, v in protocol_metrics(gas_metrics, T).items()}
    per_agent = [sum(t + 0.25 + 0.5 * i for t in range(1, T + 1)) for i in range(2)]
    assert m["agents/x"] == pytest.approx(np.mean(per_agent))
    assert m["agents/x_std"] == pytest.approx(np.std(per_agent))  # over (episode, agent) samples
    assert m["agents/x@int"] == pytest.approx(np.mean([15, 15]))
    assert m["crash_free"] == 1.0 and m["success_steps"] == 1.0
    assert m["return/agents"] == pytest.approx(-sum(per_agent))  # team-summed


def test_crash_free_fraction_counts_episodes_without_any_crash():
    policy, params = _policy([-30.0, 30.0])  # always action 1: crash at step 3
    m = jax.jit(lambda p, k: evaluate(ENV, ENV.default_params, policy, p, k, EvalConfig(num_envs=2, num_rounds=1)))(
        params, jax.random.key(1)
    )
    assert float(m["crash_free"]) == 0.0
    assert float(m["success_steps"]) == pytest.approx(2 / T)  # steps 1, 2 before the first crash
    assert "agents/x@int" not in m  # truncation is opt-in


@pytest.mark.parametrize("mode", ["softmax", "tanh", "greedy", "categorical"])
def test_logits_to_action_modes(mode):
    logits = jnp.array([[0.5, -1.0, 2.0], [3.0, 0.0, -2.0]])
    a = logits_to_action(jax.random.key(0), logits, mode)
    if mode == "softmax":
        np.testing.assert_allclose(a, jax.nn.softmax(logits, -1), rtol=1e-6)
    elif mode == "tanh":
        np.testing.assert_allclose(a, (jnp.tanh(logits) + 1) / 2, rtol=1e-6)
    elif mode == "greedy":
        np.testing.assert_array_equal(a, [2, 0])
    else:
        samples = jax.vmap(lambda k: logits_to_action(k, logits, mode))(jax.random.split(jax.random.key(3), 4000))
        freq = np.mean(np.asarray(samples)[:, 0] == 2)
        assert freq == pytest.approx(float(jax.nn.softmax(logits[0])[2]), abs=0.03)


def test_policy_and_config_validation():
    model = constant_model([0.0, 0.0])
    with pytest.raises(ValueError, match="modes\\['agents'\\]"):
        Policy({"agents": model}, {"agents": "argmax"})
    with pytest.raises(ValueError, match="Discrete"):
        Policy({"agents": model}, {"agents": "softmax"}).check_env(ENV)
    with pytest.raises(ValueError, match="teams"):
        Policy({"red": model}, {"red": "greedy"}).check_env(ENV)
    with pytest.raises(ValueError, match="num_rounds"):
        EvalConfig(num_rounds=0)
    assert EvalConfig().num_episodes == 800  # the paper's 4 x 200


def test_protocol_evaluates_a_curriculum_at_its_final_stage_and_mc_control_greedily():
    from sarnet_jax.algos.reinforce import sarnet_preset
    from sarnet_jax.evaluate import protocol_env_params, reinforce_policy

    _, params = envs.make("tj6", add_rate_min=0.1, add_rate_max=0.3, curr_start=2, curr_end=6)
    assert float(params.add_rate()) == pytest.approx(0.1)
    final = protocol_env_params(params)
    assert int(final.epoch) == params.add_rate_schedule.shape[0] - 1 and float(final.add_rate()) == pytest.approx(0.29)
    _, fixed = envs.make("tj6")
    assert float(protocol_env_params(fixed).add_rate()) == pytest.approx(0.3)
    # the curriculum's max as a fixed rate (what experiments.tj_paper_rate evaluates at), at every epoch
    at_max = params.fixed_rate(0.3)
    assert at_max.add_rate_schedule.shape == (1,) and int(at_max.epoch) == 0
    assert float(at_max.replace(epoch=jnp.int32(5)).add_rate()) == pytest.approx(0.3)
    _, cn = envs.make("cooperative_navigation", num_agents=3)
    assert protocol_env_params(cn) is cn  # no curriculum: unchanged
    # the junction's protocol samples actions, except for Monte-Carlo control, whose logits are Q-values
    assert reinforce_policy(sarnet_preset()).modes == {"agents": "categorical"}
    mc = sarnet_preset(update="mc_control")
    assert reinforce_policy(mc).modes == {"agents": "greedy"}
    with pytest.raises(ValueError, match="acts greedily on its action values"):
        reinforce_policy(mc, sample=True)


def test_aggregate_seeds_student_t():
    assert t_quantile_975(1) == pytest.approx(12.7062, abs=1e-4)
    assert t_quantile_975(4) == pytest.approx(2.7764, abs=1e-4)
    s = aggregate_seeds([1.0, 2.0, 3.0, 4.0, 5.0])
    assert s["mean"] == 3.0 and s["std"] == pytest.approx(np.std([1, 2, 3, 4, 5], ddof=1))
    assert s["ci95"] == pytest.approx(2.7764 * s["std"] / math.sqrt(5), rel=1e-4)
    one = aggregate_seeds([2.5])
    assert one["mean"] == 2.5 and math.isnan(one["ci95"])
    assert format_ci(one) == "2.50" and format_ci(s) == f"3.00 ± {s['ci95']:.2f}"
    with pytest.raises(ValueError):
        aggregate_seeds([])


# --------------------------------------------- a real scenario and model
TINY_SARNET = dict(encoder_units=8, lstm_units=8, action_units=8, query_units=4, value_units=4)


@pytest.fixture(scope="module")
def cn3():
    env, params = envs.make("cooperative_navigation", num_agents=3)
    model = models.make("sarnet", **TINY_SARNET)
    policy = Policy({"agents": model}, {"agents": "softmax"})
    obs_dim = env.observation_space("agents").shape[0]
    seeds = [model.init(jax.random.key(s), obs_dim, 5, 3) for s in (5, 6)]
    stacked = {"agents": jax.tree.map(lambda *x: jnp.stack(x), *seeds)}
    return env, params, policy, stacked


def test_cooperative_navigation_reward_identity_and_seed_vmap(cn3):
    env, params, policy, stacked = cn3
    cfg = EvalConfig(num_envs=3, num_rounds=1, truncate=True)
    keys = jnp.stack([jax.random.key(7), jax.random.key(8)])
    both = make_evaluate(env, params, policy, cfg, seeds=True)(stacked, keys)
    # benchmark reward = -(min_dist + collisions) exactly, per sample
    np.testing.assert_allclose(
        np.asarray(both["agents/reward"]),
        -(np.asarray(both["agents/min_dist"]) + np.asarray(both["agents/collisions"])),
        rtol=1e-5,
    )
    # truncation toward zero can only shrink the magnitude of a non-positive sum
    assert np.all(np.asarray(both["agents/reward@int"]) >= np.asarray(both["agents/reward"]) - 1e-4)
    # the vmapped seed axis equals evaluating seed 1 alone
    one = make_evaluate(env, params, policy, cfg)(jax.tree.map(lambda x: x[1], stacked), keys[1])
    np.testing.assert_allclose(float(one["agents/min_dist"]), float(both["agents/min_dist"][1]), rtol=1e-5)


def test_record_episode_attention(cn3):
    env, params, policy, stacked = cn3
    first = jax.tree.map(lambda x: x[0], stacked)
    traj = jax.jit(lambda p, k: record_episode(env, params, policy, p, k))(first, jax.random.key(0))
    steps = int(params.max_steps)
    assert traj.states.p_pos.shape == (steps, 6, 2)
    att = np.asarray(traj.attention["agents"])
    assert att.shape == (steps, 3, 3)
    np.testing.assert_allclose(att.sum(-1), 1.0, rtol=1e-5)  # softmax over senders
    assert traj.actions["agents"].shape == (steps, 3, 5)
