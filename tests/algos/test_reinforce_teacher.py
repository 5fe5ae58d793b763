"""The on-policy trainer's privileged teacher (``ReinforceConfig.teacher``):
the imitation weight's schedule, the config checks, the teacher's labels in a
rollout against the rule evaluated on the recorded states, the loss term
against numpy, and a tiny Monte-Carlo control run in which imitation moves the
acting policy toward the rule."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.traffic_junction.teacher import yield_rule
from sarnet_jax.algos.reinforce import sarnet_preset
from sarnet_jax.algos.reinforce.losses import imitation_loss, teacher_label_weights
from sarnet_jax.algos.reinforce.schedules import coefficients
from sarnet_jax.algos.reinforce.state import HParams
from sarnet_jax.algos.td3 import TeamModel
from sarnet_jax.training.config import ConfigError

TINY = TeamModel("commnet", {"encoder_units": 8, "lstm_units": 8})


def test_imitation_weight_anneals_to_zero_and_is_off_without_a_teacher():
    cfg = sarnet_preset(update="mc_control", teacher="yield_rule", imitation_coeff=2.0, imitation_anneal_updates=10)
    hp = HParams.from_config(cfg)
    got = [float(coefficients(cfg, hp, u).imitation) for u in (0, 5, 10, 40)]
    np.testing.assert_allclose(got, [2.0, 1.0, 0.0, 0.0], atol=1e-6)
    mixed = cfg.replace(teacher_mix=0.8, teacher_mix_anneal_updates=4)
    got = [float(coefficients(mixed, HParams.from_config(mixed), u).teacher_mix) for u in (0, 1, 4, 9)]
    np.testing.assert_allclose(got, [0.8, 0.6, 0.0, 0.0], atol=1e-6)
    reinforce = sarnet_preset(teacher="yield_rule", imitation_coeff=1.0)  # no β outside Monte-Carlo control
    assert float(coefficients(reinforce, HParams.from_config(reinforce).replace(teacher_mix=1.0), 0).teacher_mix) == 0
    constant = cfg.replace(imitation_anneal_updates=0)
    assert float(coefficients(constant, hp, 1000).imitation) == pytest.approx(2.0)
    assert float(coefficients(sarnet_preset(), HParams.from_config(sarnet_preset()), 0).imitation) == 0.0


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(teacher="oracle"), r"ReinforceConfig\.teacher must be one of \['none', 'yield_rule'\]"),
        (dict(imitation_coeff=1.0), r"ReinforceConfig\.imitation_coeff=1\.0 needs a teacher"),
        (dict(teacher="yield_rule", imitation_coeff=-1.0), r"ReinforceConfig\.imitation_coeff must be"),
        (dict(teacher="yield_rule", update="ppo"), r"ReinforceConfig\.teacher='yield_rule' needs update="),
        (dict(teacher="yield_rule", imitation_anneal_updates=-1), r"ReinforceConfig\.imitation_anneal_updates"),
        (dict(imitation_target="greedy"), r"ReinforceConfig\.imitation_target must be one of"),
        (dict(teacher="yield_rule", imitation_brake_weight=0.0), r"ReinforceConfig\.imitation_brake_weight"),
        (dict(teacher_mix=0.5), r"ReinforceConfig\.teacher_mix=0\.5 needs a teacher and update='mc_control'"),
        (dict(teacher="yield_rule", teacher_mix=0.5), r"ReinforceConfig\.teacher_mix=0\.5 needs a teacher"),
        (dict(teacher="yield_rule", update="mc_control", teacher_mix=1.5), r"ReinforceConfig\.teacher_mix must be"),
        (dict(teacher_mix_anneal_updates=-2), r"ReinforceConfig\.teacher_mix_anneal_updates"),
        (
            dict(teacher="yield_rule", env="simple_spread"),
            r"ReinforceConfig\.teacher='yield_rule' is a traffic-junction rule",
        ),
    ],
)
def test_invalid_teacher_settings_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        sarnet_preset().replace(**changes)


def test_imitation_loss_against_numpy():
    rng = np.random.default_rng(3)
    logp = -rng.uniform(0.0, 3.0, (5, 2, 3)).astype(np.float32)
    mask = (rng.uniform(size=logp.shape) < 0.5).astype(np.float32)
    want = -(logp * mask).sum() / mask.sum()
    assert float(imitation_loss(jnp.asarray(logp), jnp.asarray(mask))) == pytest.approx(want, rel=1e-6)
    assert float(imitation_loss(jnp.asarray(logp), jnp.zeros_like(jnp.asarray(mask)))) == 0.0


def test_brake_weighted_imitation_against_numpy():
    rng = np.random.default_rng(4)
    shape = (6, 3, 4)
    logp = -rng.uniform(0.0, 3.0, shape).astype(np.float32)
    alive = rng.uniform(size=shape) < 0.7
    teacher = (rng.uniform(size=shape) < 0.1).astype(np.int32)  # rare brakes, as on the junction
    for w in (1.0, 8.0, 0.5):
        weights = np.where(teacher != 0, w, 1.0) * alive
        want = -(logp * weights).sum() / weights.sum()
        got_w = teacher_label_weights(jnp.asarray(teacher), jnp.asarray(alive), w)
        np.testing.assert_allclose(np.asarray(got_w), weights, rtol=1e-6)
        assert float(imitation_loss(jnp.asarray(logp), got_w)) == pytest.approx(want, rel=1e-6)
    # weight 1 is the plain mean over the cars that acted
    plain = imitation_loss(jnp.asarray(logp), jnp.asarray(alive, jnp.float32))
    assert float(
        imitation_loss(jnp.asarray(logp), teacher_label_weights(jnp.asarray(teacher), jnp.asarray(alive), 1.0))
    ) == pytest.approx(float(plain), rel=1e-6)


@pytest.mark.parametrize("loss_mask", ["pre", "post"])
def test_records_loss_adds_the_weighted_term_over_the_cars_that_acted(loss_mask):
    from sarnet_jax.algos.reinforce import StepRecord
    from sarnet_jax.algos.reinforce.train import records_loss

    rng = np.random.default_rng(5)
    shape = (4, 2, 3)  # one 4-step episode, 2 environments, 3 slots
    alive = rng.uniform(size=shape) < 0.6
    next_alive = alive ^ (rng.uniform(size=shape) < 0.3)  # differs from the pre-step mask
    teacher_lp = -rng.uniform(0.0, 2.0, shape).astype(np.float32)
    teacher_action = (rng.uniform(size=shape) < 0.3).astype(np.int32)
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    records = StepRecord(
        log_prob=f(np.full(shape, -0.7)),
        value=f(rng.normal(size=shape)),
        entropy=f(np.zeros(shape)),
        action=jnp.zeros(shape, jnp.int32),
        gate=None,
        reward=f(rng.normal(size=shape)),
        alive=jnp.asarray(alive),
        next_alive=jnp.asarray(next_alive),
        completed=jnp.zeros(shape, bool),
        success=jnp.ones(shape[:2], bool),
        crashes=jnp.zeros(shape[:2], jnp.int32),
        teacher_action=jnp.asarray(teacher_action),
        teacher_log_prob=f(teacher_lp),
    )
    cfg = sarnet_preset(loss_mask=loss_mask, teacher="yield_rule", imitation_coeff=0.5)
    hp = HParams.from_config(cfg)
    with_teacher, _, _ = records_loss(cfg, records, hp, episode_len=4)
    without, _, _ = records_loss(cfg, records.replace(teacher_action=None, teacher_log_prob=None), hp, episode_len=4)
    want = -(teacher_lp * alive).sum() / alive.sum()  # the pre-step mask, whatever loss_mask
    assert float(with_teacher.imitation_loss) == pytest.approx(want, rel=1e-5)
    assert float(with_teacher.loss) == pytest.approx(float(without.loss) + 0.5 * want, rel=1e-5)
    assert without.imitation_loss is None
    # the brakes' weight comes from the traced hyperparameters
    weighted, _, _ = records_loss(cfg, records, hp.replace(imitation_brake_weight=jnp.float32(4.0)), episode_len=4)
    w = alive * np.where(teacher_action != 0, 4.0, 1.0)
    assert float(weighted.imitation_loss) == pytest.approx(-(teacher_lp * w).sum() / w.sum(), rel=1e-5)


@pytest.fixture(scope="module")
def tiny_teacher_run():
    from sarnet_jax.algos.reinforce import make_trainer

    cfg = sarnet_preset(
        env="tj6",
        model=TINY,
        num_envs=16,
        updates_per_epoch=30,
        num_epochs=1,
        eval_envs=0,
        update="mc_control",
        learning_rate=1e-2,
        teacher="yield_rule",
        imitation_coeff=1.0,
        value_coeff=0.0,  # imitation alone: the acting policy can only move toward the rule
        q_temperature=0.3,
        explore_eps=0.02,
    )
    trainer = make_trainer(cfg)
    return cfg, trainer


def test_rollout_records_the_rule_at_the_states_acted_in(tiny_teacher_run):
    from sarnet_jax.algos.reinforce.rollout import act_mc_control, rollout_step
    from sarnet_jax.algos.reinforce.state import StepCarry
    from sarnet_jax.rollout import reset_envs

    cfg, trainer = tiny_teacher_run
    ctx = trainer.context
    hp = HParams.from_config(cfg)
    params = trainer.init(jax.random.key(0)).train.params
    act = functools.partial(act_mc_control, ctx, hp.q_temperature, hp.explore_eps)
    obs, state = reset_envs(ctx.env, ctx.env_params.replace(epoch=jnp.int32(10_000)), jax.random.key(1), 8)
    carry = StepCarry(
        env_state=state, obs=obs[ctx.team], model_carry=ctx.model.initial_carry((8,), ctx.num_agents), t=jnp.int32(0)
    )
    step = jax.jit(functools.partial(rollout_step, ctx, act, params, ctx.env_params))
    seen_brake = False
    for k in jax.random.split(jax.random.key(2), 12):
        before = carry.env_state
        carry, rec = step(carry, k)
        want = np.asarray(yield_rule(ctx.env, before))
        np.testing.assert_array_equal(np.asarray(rec.teacher_action), want)
        seen_brake |= bool((want[np.asarray(before.alive)] == 1).any())
        # a log-probability (the Boltzmann policy's on Q; the next test checks the values)
        assert np.all(np.asarray(rec.teacher_log_prob) <= 0.0)
    assert seen_brake, "no state in which the rule brakes: the check above tested only GAS labels"


def test_imitation_moves_the_acting_policy_toward_the_rule(tiny_teacher_run):
    from sarnet_jax.algos.reinforce.train import update_step

    cfg, trainer = tiny_teacher_run
    # the updates one by one (a segment's summary averages them); the weight is
    # traced, so the control run (weight 0: no loss at all) reuses the program
    updates = jax.jit(lambda r: jax.lax.scan(functools.partial(update_step, trainer.context), r, None, 30))
    hp = HParams.from_config(cfg)
    _, metrics = updates(trainer.init(jax.random.key(4), hp))
    _, control = updates(trainer.init(jax.random.key(4), hp.replace(imitation_coeff=jnp.float32(0.0))))
    imitation = np.asarray(metrics["loss/imitation"])
    assert imitation.shape == (30,) and np.all(np.isfinite(imitation))
    # value_coeff 0: the total loss is the imitation term alone
    np.testing.assert_allclose(np.asarray(metrics["loss/total"]), imitation, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(control["loss/total"]), 0.0)
    # the cross-entropy falls, and the behaviour policy takes the rule's action
    # far more often than the same policy left untrained
    assert imitation[-5:].mean() < 0.5 * imitation[:3].mean()
    trained, untrained = np.asarray(metrics["teacher/agreement"]), np.asarray(control["teacher/agreement"])
    assert trained[-5:].mean() > untrained[-5:].mean() + 0.2


def test_curves_show_the_imitation_only_with_a_teacher():
    from sarnet_jax.algos.reinforce.spec import SPEC

    taught = SPEC.curve_keys(sarnet_preset(update="mc_control", teacher="yield_rule", imitation_coeff=1.0))
    assert taught[-2:] == ("loss/imitation", "teacher/recall") and "eval/success" in taught
    assert not any(k.startswith("teacher/") for k in SPEC.curve_keys(sarnet_preset()))


def test_monte_carlo_control_imitates_the_boltzmann_policy_unless_told_the_behaviour_one(tiny_teacher_run):
    """``imitation_target``: ``log_softmax(Q/τ)`` by default, the ε-soft
    behaviour policy ``log((1 − ε)·softmax(Q/τ) + ε/A)`` on request, both
    against numpy on the same Q; the action drawn is the behaviour policy's
    either way."""
    import dataclasses

    from sarnet_jax.algos.reinforce.rollout import act_mc_control
    from sarnet_jax.rollout import reset_envs

    cfg, trainer = tiny_teacher_run
    hp = HParams.from_config(cfg)
    params = trainer.init(jax.random.key(0)).train.params
    outs = {}
    for target in ("boltzmann", "behaviour"):
        ctx = dataclasses.replace(trainer.context, config=cfg.replace(imitation_target=target))
        obs, _ = reset_envs(ctx.env, ctx.env_params, jax.random.key(1), 4)
        carry = ctx.model.initial_carry((4,), ctx.num_agents)
        alive = jnp.ones((4, ctx.num_agents), bool)
        _, out = act_mc_control(
            ctx, hp.q_temperature, hp.explore_eps, params, carry, obs[ctx.team], alive, jax.random.key(3)
        )
        _, model_out = ctx.model.apply(
            params, carry, obs[ctx.team], alive, jax.random.split(jax.random.key(3))[0], True
        )
        outs[target] = (out, np.asarray(model_out.logits, np.float64))
    q = outs["boltzmann"][1]
    tau, eps = float(hp.q_temperature), float(hp.explore_eps)
    z = q / tau - (q / tau).max(-1, keepdims=True)
    soft = np.exp(z) / np.exp(z).sum(-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(outs["boltzmann"][0].log_probs), np.log(soft), rtol=1e-4, atol=1e-5)
    behaviour = np.log((1 - eps) * soft + eps / q.shape[-1])
    np.testing.assert_allclose(np.asarray(outs["behaviour"][0].log_probs), behaviour, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(outs["boltzmann"][0].action), np.asarray(outs["behaviour"][0].action))


def test_teacher_driven_steps_execute_the_rule_and_regress_its_action_value(tiny_teacher_run):
    """DAgger's β (``teacher_mix``): β = 1 hands every car to the rule, with
    ``Q(s, a_rule)`` as the regressed value; β = 0 leaves the learner's step
    bit for bit; a training update reports the driven share near β."""
    from sarnet_jax.algos.reinforce.rollout import act_mc_control, rollout_step, teacher_driven
    from sarnet_jax.algos.reinforce.state import StepCarry
    from sarnet_jax.algos.reinforce.train import update_step
    from sarnet_jax.rollout import reset_envs

    cfg, trainer = tiny_teacher_run
    ctx = trainer.context
    hp = HParams.from_config(cfg)
    params = trainer.init(jax.random.key(0)).train.params
    obs, state = reset_envs(ctx.env, ctx.env_params.replace(epoch=jnp.int32(10_000)), jax.random.key(1), 8)
    model_carry = ctx.model.initial_carry((8,), ctx.num_agents)
    _, out = act_mc_control(
        ctx, hp.q_temperature, hp.explore_eps, params, model_carry, obs[ctx.team], state.alive, jax.random.key(3)
    )
    rule = jnp.asarray(1 - np.asarray(out.action), jnp.int32)  # disagrees everywhere
    q = np.asarray(out.q_values)
    full, driven = teacher_driven(out.replace(teacher_mix=jnp.float32(1.0)), rule, jax.random.key(5))
    assert np.asarray(driven).all()
    np.testing.assert_array_equal(np.asarray(full.action), np.asarray(rule))
    np.testing.assert_allclose(np.asarray(full.value), np.take_along_axis(q, np.asarray(rule)[..., None], -1)[..., 0])
    none, driven = teacher_driven(out.replace(teacher_mix=jnp.float32(0.0)), rule, jax.random.key(5))
    assert not np.asarray(driven).any()
    np.testing.assert_array_equal(np.asarray(none.action), np.asarray(out.action))
    np.testing.assert_array_equal(np.asarray(none.value), np.asarray(out.value))

    # in the rollout: β = 1 executes the rule's action; β = 0 records what the learner alone would
    carry = StepCarry(env_state=state, obs=obs[ctx.team], model_carry=model_carry, t=jnp.int32(0))

    def step(mix):
        act = functools.partial(act_mc_control, ctx, hp.q_temperature, hp.explore_eps, **mix)
        return jax.jit(functools.partial(rollout_step, ctx, act, params, ctx.env_params))(carry, jax.random.key(6))

    _, rec1 = step({"teacher_mix": jnp.float32(1.0)})
    np.testing.assert_array_equal(np.asarray(rec1.action), np.asarray(rec1.teacher_action))
    assert np.asarray(rec1.teacher_driven).all()
    (_, rec0), (_, alone) = step({"teacher_mix": jnp.float32(0.0)}), step({})
    assert alone.teacher_driven is None and not np.asarray(rec0.teacher_driven).any()
    for name in ("action", "value", "log_prob", "reward", "teacher_log_prob"):
        np.testing.assert_array_equal(np.asarray(getattr(rec0, name)), np.asarray(getattr(alone, name)), err_msg=name)

    one = jax.jit(functools.partial(update_step, ctx))
    _, metrics = one(trainer.init(jax.random.key(7), hp.replace(teacher_mix=jnp.float32(0.5))))
    assert float(metrics["coeff/teacher_mix"]) == pytest.approx(0.5)
    assert 0.4 < float(metrics["teacher/driven"]) < 0.6
