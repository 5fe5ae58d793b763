"""The TD3 actor schedules and the critics' per-twin clip, against plain
references on the two-team probe (team ``red``: 2 agents, ``blue``: 1)."""

from __future__ import annotations

import _td3_probe
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from sarnet_jax.algos.td3 import TD3Config, TeamModel, make_trainer
from sarnet_jax.algos.td3 import rollout as td3_rollout
from sarnet_jax.algos.td3 import update as td3_update
from sarnet_jax.algos.td3.replay import replay_gather
from sarnet_jax.training.optim import clip_by_norm_per_variable

_td3_probe.register()

TINY = _td3_probe.TINY


def _config(**changes) -> TD3Config:
    base = dict(
        total_env_steps=4 * 2 * 6,
        eval_envs=4,
        actor_lr=3e-2,  # large steps, so the order of the agents' steps matters measurably
    )
    return _td3_probe.probe_config("commnet", "rmaddpg", **{**base, **changes})


@pytest.fixture(scope="module")
def probe():
    """Contexts of both schedules, a warm runner (shared: the schedules only
    differ in the actor update) and one sampled batch."""
    per_agent = make_trainer(_config())
    mean = make_trainer(_config(actor_update="mean"))
    runner = jax.jit(lambda k: per_agent.warmup(per_agent.init(k)))(jax.random.key(0))
    idx = jnp.array([[0, 1, 2, 3], [4, 5, 6, 7], [1, 3, 5, 7]])  # [N, B]: each agent its own batch
    batch = td3_update.make_batch(per_agent.context, replay_gather(runner.buffer, idx), jnp.ones(idx.shape))
    return per_agent.context, mean.context, runner, batch


def _tree_close(a, b, **kw):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), **kw)


def test_per_agent_schedule_matches_a_sequential_loop(probe):
    ctx, _, runner, batch = probe
    team, key = "red", jax.random.key(3)
    train = runner.train
    assert jax.tree.leaves(train.actor_opt[team])[0].shape[0] == 2  # one Adam state per agent
    got = jax.jit(
        lambda: td3_update.team_actor_update(
            ctx,
            team,
            train.actor[team],
            train.actor_target[team],
            train.actor_opt[team],
            train.critic,
            runner.hparams,
            batch,
            key,
        )
    )()

    # reference: a Python loop, agent p's gradient at the parameters after p - 1's step
    per_agent = td3_update._team_actor_batches(ctx, team, train.critic, batch, key)
    params, target = train.actor[team], train.actor_target[team]
    lr, tau = float(runner.hparams.actor_lr), float(runner.hparams.tau)
    states, losses = [], []
    for p in range(2):
        ab = jax.tree.map(lambda x: x[p], per_agent)
        state = jax.tree.map(lambda x: x[p], train.actor_opt[team])
        loss, grads = jax.value_and_grad(lambda w: td3_update.agent_actor_loss(ctx, team, w, runner.hparams, ab))(
            params
        )
        direction, state = ctx.actor_optimizer.update(grads, state, params)
        params = jax.tree.map(lambda w, d: w - lr * d, params, direction)
        target = jax.tree.map(lambda t, w: (1 - tau / 2) * t + tau / 2 * w, target, params)
        states.append(state)
        losses.append(loss)
    _tree_close(got[0], params, rtol=2e-5, atol=1e-6)
    _tree_close(got[1], target, rtol=2e-5, atol=1e-6)
    _tree_close(got[2], jax.tree.map(lambda *x: jnp.stack(x), *states), rtol=2e-5, atol=1e-6)
    np.testing.assert_allclose(float(got[3]), float(np.mean(losses)), rtol=1e-5)
    # the second agent's step saw the first agent's: the schedule is not a mean step
    one_step = jax.tree.map(lambda w: w, train.actor[team])
    assert not np.allclose(np.asarray(jax.tree.leaves(got[0])[0]), np.asarray(jax.tree.leaves(one_step)[0]))


def test_mean_schedule_is_one_step_on_the_mean_loss(probe):
    _, ctx, runner, batch = probe
    team, key = "red", jax.random.key(3)
    train = runner.train
    params = train.actor[team]
    state = ctx.actor_optimizer.init(params)
    got = jax.jit(
        lambda: td3_update.team_actor_update(
            ctx, team, params, train.actor_target[team], state, train.critic, runner.hparams, batch, key
        )
    )()
    per_agent = td3_update._team_actor_batches(ctx, team, train.critic, batch, key)

    def mean_loss(w):
        return (
            sum(
                td3_update.agent_actor_loss(ctx, team, w, runner.hparams, jax.tree.map(lambda x: x[p], per_agent))
                for p in range(2)
            )
            / 2
        )

    loss, grads = jax.value_and_grad(mean_loss)(params)
    direction, _ = ctx.actor_optimizer.update(grads, state, params)
    lr, tau = float(runner.hparams.actor_lr), float(runner.hparams.tau)
    expected = jax.tree.map(lambda w, d: w - lr * d, params, direction)
    _tree_close(got[0], expected, rtol=2e-5, atol=1e-6)
    _tree_close(
        got[1],
        jax.tree.map(lambda t, w: (1 - tau) * t + tau * w, train.actor_target[team], expected),
        rtol=2e-5,
        atol=1e-6,
    )
    np.testing.assert_allclose(float(got[3]), float(loss), rtol=1e-5)


def test_schedules_agree_for_a_one_agent_team(probe):
    """With n = 1 the per-agent scan is exactly the mean step (τ/1 = τ)."""
    ctx_pa, ctx_mean, runner, batch = probe
    team, key = "blue", jax.random.key(4)
    train = runner.train
    pa = td3_update.team_actor_update(
        ctx_pa,
        team,
        train.actor[team],
        train.actor_target[team],
        train.actor_opt[team],
        train.critic,
        runner.hparams,
        batch,
        key,
    )
    mean = td3_update.team_actor_update(
        ctx_mean,
        team,
        train.actor[team],
        train.actor_target[team],
        ctx_mean.actor_optimizer.init(train.actor[team]),
        train.critic,
        runner.hparams,
        batch,
        key,
    )
    _tree_close(pa[0], mean[0], rtol=1e-5, atol=1e-7)
    _tree_close(pa[1], mean[1], rtol=1e-5, atol=1e-7)


def test_critic_clip_is_per_twin(probe):
    """A huge gradient on twin 0 does not shrink twin 1's step: each twin's
    variables are clipped at 0.5 on their own. Adam's moments are warmed up
    with small gradients first (Adam's first step is scale-free, so only a
    warmed-up state shows the clip)."""
    ctx, _, runner, _ = probe
    critic, opt = runner.train.critic, runner.train.critic_opt
    keys = jax.random.split(jax.random.key(9), 4)
    steps = [jax.tree.map(lambda w: jax.random.normal(k, w.shape) * 0.01, critic) for k in keys]
    steps[-1] = jax.tree.map(lambda g: g.at[:, 0].multiply(1e4), steps[-1])  # twin 0 far above the clip
    lr = jnp.float32(1e-3)
    new = critic
    for g in steps:
        new, opt = td3_update.critic_optimizer_step(ctx, new, g, opt, lr)

    clip, adam = clip_by_norm_per_variable(0.5), optax.scale_by_adam()

    def reference(leaf_of, clip_twins_together: bool):
        w = jax.tree.map(leaf_of, critic)
        state = adam.init(w)
        for g in steps:
            if clip_twins_together:  # the old behaviour: one norm over [2, ...]
                both = jax.tree.map(lambda x: x[agent], g)
                g = jax.tree.map(lambda x: x[twin], clip.update(both, clip.init(both))[0])
            else:
                g = clip.update(jax.tree.map(leaf_of, g), clip.init(w))[0]
            d, state = adam.update(g, state, w)
            w = jax.tree.map(lambda a, b: a - lr * b, w, d)
        return w

    for agent in range(ctx.num_agents):
        for twin in range(2):
            leaf_of = lambda x: x[agent, twin]  # noqa: E731
            _tree_close(jax.tree.map(leaf_of, new), reference(leaf_of, False), rtol=1e-4, atol=1e-7)
    # the joint clip would have moved twin 1 differently: the test can tell the two apart
    agent, twin = 0, 1
    joint = reference(lambda x: x[0, 1], True)
    assert not np.allclose(np.asarray(joint["w_in"]), np.asarray(new["w_in"][0, 1]), rtol=1e-3, atol=1e-6)


def test_acting_samples_the_ic3net_gate_and_evaluation_does_not():
    cfg = _config(model=TeamModel("ic3net", TINY))
    trainer = make_trainer(cfg)
    ctx = trainer.context
    runner = jax.jit(trainer.init)(jax.random.key(0))
    actor = runner.train.actor["red"]
    gate = {"kernel": jnp.zeros_like(actor["gate"]["kernel"]), "bias": jnp.array([1.0, -1.0])}  # P(talk) 0.12
    train = runner.train.replace(actor={**runner.train.actor, "red": {**actor, "gate": gate}})
    collect = jax.jit(lambda r, k: td3_rollout.collect_chunk(ctx, train, r.hparams, r.rollout, k))
    gates = []
    for k in jax.random.split(jax.random.key(1), 25):
        rollout, records, _ = collect(runner.replace(train=train), k)
        gates.append(np.asarray(records.actor_carry_after["red"].gate))
        runner = runner.replace(rollout=rollout)
    talk = np.mean(np.concatenate(gates))
    assert 0.05 < talk < 0.2, talk  # sampled: about P(talk)
    # the deterministic evaluation policy keeps the closed gate closed
    model = ctx.models["red"]
    carry = model.initial_carry((8,), 2)
    obs = jax.random.normal(jax.random.key(2), (8, 2, ctx.obs_dims["red"]))
    carry, out = model.apply(train.actor["red"], carry, obs, jnp.ones((8, 2), bool), None, False)
    np.testing.assert_array_equal(np.asarray(out.gate), 0.0)


@pytest.fixture(scope="module")
def trunk_runner():
    """A warm runner with the shared-trunk critic (its replay holds one trunk state per chunk)."""
    trainer = make_trainer(_config(critic_arch="shared_trunk"))
    return jax.jit(lambda k: trainer.warmup(trainer.init(k)))(jax.random.key(0))


@pytest.mark.parametrize(
    ("actor_update", "critic_arch"),
    [
        ("per_agent", "shared_trunk"),
        ("mean", "per_agent"),
        # the other two combinations add no code path the two above miss (~35 s each alone)
        pytest.param("per_agent", "per_agent", marks=pytest.mark.slow),
        pytest.param("mean", "shared_trunk", marks=pytest.mark.slow),
    ],
)
def test_shared_batch_equals_per_agent_batches_drawing_the_same_indices(probe, trunk_runner, actor_update, critic_arch):
    """A shared batch ([1, B]) gives the update that per-agent batches give
    when every agent draws the same indices ([N, B], equal rows); with the
    shared trunk, the trunk then runs once instead of once per batch.
    Continuous actions without target smoothing and models without dropout
    make the update deterministic (the noise of a shared batch is drawn once
    for all agents, not per agent: the one intended difference)."""
    runner = probe[2] if critic_arch == "per_agent" else trunk_runner
    det = dict(action_mode="continuous", target_noise=0.0, actor_update=actor_update, critic_arch=critic_arch)
    shared_ctx = make_trainer(_config(**det, shared_batch=True)).context
    own_ctx = make_trainer(_config(**det)).context
    rows = jnp.array([[0, 3, 5, 7]])
    train = runner.train
    hparams = runner.hparams.replace(target_noise=jnp.float32(0.0))
    if actor_update == "mean":
        train = train.replace(actor_opt={t: own_ctx.actor_optimizer.init(train.actor[t]) for t in own_ctx.teams})

    def update(ctx, idx):
        batch = td3_update.make_batch(ctx, replay_gather(runner.buffer, idx), jnp.ones(idx.shape))
        y = td3_update.critic_targets(ctx, train, hparams, batch, jax.random.key(1))
        new, metrics, _ = td3_update.critic_update(ctx, train, hparams, batch, y)
        new, loss = td3_update.actor_update(ctx, new, hparams, batch, jax.random.key(2))
        return y, new, loss

    shared = jax.jit(lambda: update(shared_ctx, rows))()
    own = jax.jit(lambda: update(own_ctx, jnp.repeat(rows, 3, axis=0)))()
    np.testing.assert_allclose(np.asarray(shared[0]), np.asarray(own[0]), rtol=1e-5, atol=1e-6)
    _tree_close(shared[1].critic, own[1].critic, rtol=1e-5, atol=1e-6)
    _tree_close(shared[1].actor, own[1].actor, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(shared[2]), float(own[2]), rtol=1e-5)


def test_shared_batch_rejects_prioritized_replay():
    from sarnet_jax.training import ConfigError

    with pytest.raises(ConfigError, match="shared_batch=True needs prioritized=False"):
        _config(shared_batch=True, prioritized=True).validate()


def test_static_delay_schedule_equals_the_counter_schedule(probe):
    """With policy_delay dividing the rounds per chunk, the static schedule
    (no lax.cond, so vmapped seeds do not run the actor every round) gives
    exactly the counter-driven one."""
    ctx, _, runner, _ = probe
    ctx = make_trainer(_config(update_every=1, chunk_len=4, total_env_steps=4 * 4 * 6)).context  # 4 rounds, delay 2
    assert ctx.config.updates_per_chunk % ctx.config.policy_delay == 0
    state = (runner.train, runner.buffer)
    key = jax.random.key(11)
    static = jax.jit(lambda s: td3_update.update_rounds(ctx, runner.hparams, s, key))(state)
    keys = jax.random.split(key, ctx.config.updates_per_chunk)
    counter = jax.jit(lambda s: jax.lax.scan(lambda c, k: td3_update.update_round(ctx, runner.hparams, c, k), s, keys))(
        state
    )
    _tree_close(static[0][0].actor, counter[0][0].actor, rtol=1e-6, atol=1e-7)
    _tree_close(static[0][0].critic, counter[0][0].critic, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(static[1]["actor_step"]), [0, 1, 0, 1])
    np.testing.assert_array_equal(np.asarray(static[1]["actor_step"]), np.asarray(counter[1]["actor_step"]))
    jaxpr = str(jax.make_jaxpr(lambda s: td3_update.update_rounds(ctx, runner.hparams, s, key))(state))
    assert " cond[" not in jaxpr
    counter_jaxpr = str(
        jax.make_jaxpr(
            lambda s: jax.lax.scan(lambda c, k: td3_update.update_round(ctx, runner.hparams, c, k), s, keys)
        )(state)
    )
    assert " cond[" in counter_jaxpr  # the check above can see a cond
