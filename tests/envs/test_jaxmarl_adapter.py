"""The JaxMARL adapters (envs/jaxmarl_adapter.py): our environments through
JaxMARL's dict API (with JaxMARL's own LogWrapper), and JaxMARL's homogeneous
MPE environments through ours (step parity with JaxMARL, and a TD3 run).

The registered ``"jaxmarl"`` environment is also covered by the conformance
suite (tests/envs/test_conformance.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")

import jaxmarl  # noqa: E402
from jaxmarl.wrappers.baselines import LogWrapper  # noqa: E402

import envs  # noqa: E402
from envs.jaxmarl_adapter import FromJaxMARL, ToJaxMARL  # noqa: E402

STEPS = 7


def _rollout_ours(env, params, key):
    """Our auto-reset API: random actions, STEPS transitions."""

    def body(carry, k):
        state = carry
        k_act, k_step = jax.random.split(k)
        actions = env.sample_actions(k_act)
        obs, state, rew, term, trunc, _ = env.step(k_step, state, actions, params)
        return state, (actions, obs, rew, term | trunc)

    k0, k1 = jax.random.split(key)
    obs0, state = env.reset(k0, params)
    _, out = jax.lax.scan(body, state, jax.random.split(k1, STEPS))
    return obs0, out


def _rollout_jaxmarl(wrapped, actions, key):
    """JaxMARL's API (LogWrapper around ToJaxMARL) replaying our actions."""
    log = LogWrapper(wrapped)

    def body(state, xs):
        k, acts = xs
        k_act, k_step = jax.random.split(k)
        obs, state, rew, dones, info = log.step(k_step, state, wrapped._split(acts))
        return state, (obs, rew, dones, info["returned_episode_returns"])

    k0, k1 = jax.random.split(key)
    obs0, state = log.reset(k0)
    _, out = jax.lax.scan(body, state, (jax.random.split(k1, STEPS), actions))
    return obs0, out


@pytest.mark.parametrize("name,kwargs", [("predator_prey", {"num_predators": 3, "num_prey": 1}), ("tj6", {})])
def test_ours_through_jaxmarl_matches_our_api_and_logs_returns(name, kwargs):
    env, params = envs.make(name, **kwargs)
    params = params.replace(max_steps=3)  # the rollout crosses two episode ends
    wrapped = ToJaxMARL(env, params)
    key = jax.random.key(3)
    obs0, (actions, obs, rew, done) = jax.jit(lambda k: _rollout_ours(env, params, k))(key)
    jm_obs0, (jm_obs, jm_rew, jm_dones, returned) = jax.jit(lambda a, k: _rollout_jaxmarl(wrapped, a, k))(actions, key)

    assert wrapped.agents == [f"{t}_{i}" for t in env.teams for i in range(env.num_agents(t))]
    assert wrapped.agent_classes == {t: [f"{t}_{i}" for i in range(env.num_agents(t))] for t in env.teams}
    done = np.asarray(done)
    assert done.tolist() == [False, False, True] * 2 + [False]
    np.testing.assert_array_equal(np.asarray(jm_dones["__all__"]), done)
    for t in env.teams:
        space = env.observation_space(t)
        for i in range(env.num_agents(t)):
            a = f"{t}_{i}"
            assert wrapped.observation_space(a).shape == space.shape
            np.testing.assert_array_equal(np.asarray(jm_obs0[a]), np.asarray(obs0[t][i]))
            np.testing.assert_array_equal(np.asarray(jm_obs[a]), np.asarray(obs[t][:, i]))
            np.testing.assert_array_equal(np.asarray(jm_rew[a]), np.asarray(rew[t][:, i]))
    # LogWrapper's episode return of each agent = the sum of our rewards over that episode
    ours = np.concatenate([np.asarray(rew[t]) for t in env.teams], axis=1)  # [T, total agents]
    np.testing.assert_allclose(np.asarray(returned)[2], ours[:3].sum(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(returned)[5], ours[3:6].sum(0), rtol=1e-5, atol=1e-5)
    avail = wrapped.get_avail_actions(None)
    assert set(avail) == set(wrapped.agents)


def test_ours_through_jaxmarl_names_missing_agents():
    env, params = envs.make("cooperative_navigation", num_agents=3)
    wrapped = ToJaxMARL(env, params)
    _, state = wrapped.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="agents_2"):
        wrapped.step(jax.random.key(1), state, {"agents_0": 0, "agents_1": 0})


def test_jaxmarl_through_ours_matches_jaxmarl_step_for_step():
    env, params = envs.make("jaxmarl", env_id="MPE_simple_spread_v3")
    inner = jaxmarl.make("MPE_simple_spread_v3")
    assert isinstance(env, FromJaxMARL) and params.max_steps == inner.max_steps
    assert env.num_agents("agents") == inner.num_agents
    obs, state = env.reset(jax.random.key(0), params)
    jm_obs, jm_state = inner.reset(jax.random.key(0))
    step, jm_step = jax.jit(env.step), jax.jit(inner.step)
    for t in range(4):
        actions = env.sample_actions(jax.random.key(10 + t))
        k = jax.random.key(100 + t)
        obs, state, rew, term, trunc, _ = step(k, state, actions, params)
        jm_obs, jm_state, jm_rew, jm_dones, _ = jm_step(
            k, jm_state, {a: actions["agents"][i] for i, a in enumerate(inner.agents)}
        )
        for i, a in enumerate(inner.agents):
            np.testing.assert_array_equal(np.asarray(obs["agents"][i]), np.asarray(jm_obs[a]))
            np.testing.assert_array_equal(np.asarray(rew["agents"][i]), np.asarray(jm_rew[a]))
        assert not bool(term) and not bool(trunc) and not bool(jm_dones["__all__"])
    assert int(state.step) == 4


def test_heterogeneous_jaxmarl_environments_are_rejected():
    with pytest.raises(ValueError, match="different observation spaces"):
        envs.make("jaxmarl", env_id="MPE_simple_tag_v3")
    env, _ = envs.make("jaxmarl")
    with pytest.raises(ValueError, match="only team is 'agents'"):
        env.num_agents("prey")


@pytest.mark.slow  # ~45 s on 2 loaded cores; the adapter's step-for-step parity stays in the default suite
def test_td3_trains_and_evaluates_on_a_jaxmarl_environment():
    # JaxMARL's continuous MPE actions are the original soft action vectors (u = a1 - a2, a3 - a4)
    from sarnet_jax.algos.td3 import TD3Config, TeamModel, make_trainer

    cfg = TD3Config(
        env="jaxmarl",
        env_kwargs={"env_id": "MPE_simple_spread_v3", "max_steps": 4, "action_type": "Continuous"},
        model=TeamModel("sarnet", {"encoder_units": 8, "lstm_units": 8}),
        num_envs=2,
        chunk_len=2,
        buffer_capacity=16,
        learning_starts=4,
        batch_size=2,
        update_every=1,
        critic_units=8,
        segment_chunks=2,
        total_env_steps=2 * 2 * (2 + 2),
        eval_envs=2,  # a segment ends an episode
    )
    trainer = make_trainer(cfg)
    runner = jax.jit(trainer.warmup)(jax.jit(trainer.init)(jax.random.key(0)))
    runner, metrics = jax.jit(trainer.train_segment)(runner)
    for k, v in metrics.items():
        assert np.all(np.isfinite(np.asarray(v))), k
    ev = jax.jit(trainer.evaluate)(runner.train.actor, jax.random.key(1))
    assert "return/agents" in ev and np.isfinite(float(ev["return/agents"]))
    assert int(jnp.sum(runner.env_steps)) == cfg.total_env_steps
