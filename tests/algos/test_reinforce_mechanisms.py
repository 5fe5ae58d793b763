"""The switchable pieces that keep REINFORCE from collapsing on the traffic
junction, each against a plain numpy computation: batch-normalised advantages,
the entropy bonus over its own mask, the value warm-up, the entropy anneal, the
learning-rate warm-up and bias-corrected RMSprop."""

import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.reinforce import sarnet_preset
from sarnet_jax.algos.reinforce.losses import normalized_advantages, reinforce_loss
from sarnet_jax.algos.reinforce.schedules import (
    ADAPTIVE_ENTROPY_RANGE,
    coefficients,
    initial_log_entropy_coeff,
    next_log_entropy_coeff,
)
from sarnet_jax.algos.reinforce.state import HParams
from sarnet_jax.training.config import ConfigError
from sarnet_jax.training.optim import make_rmsprop, optimizer_step

RNG = np.random.default_rng(7)


def _batch(shape=(4, 3, 2)):
    logp = -RNG.uniform(0.1, 2.0, shape).astype(np.float32)
    value = RNG.normal(0.0, 1.0, shape).astype(np.float32)
    returns = RNG.normal(-5.0, 10.0, shape).astype(np.float32)
    entropy = RNG.uniform(0.0, 0.7, shape).astype(np.float32)
    mask = (RNG.uniform(size=shape) < 0.6).astype(np.float32)
    pre = np.maximum(mask, (RNG.uniform(size=shape) < 0.5)).astype(np.float32)
    return logp, value, returns, entropy, mask, pre


def test_normalized_advantages_use_only_the_trained_entries():
    _, value, returns, _, mask, _ = _batch()
    adv = returns - value
    out = np.asarray(normalized_advantages(jnp.asarray(adv), jnp.asarray(mask)))
    sel = adv[mask > 0]
    np.testing.assert_allclose(out[mask > 0], (sel - sel.mean()) / (sel.std() + 1e-8), rtol=1e-4, atol=1e-5)
    assert out[mask > 0].mean() == pytest.approx(0.0, abs=1e-5)
    assert out[mask > 0].std() == pytest.approx(1.0, rel=1e-4)
    # a masked-out outlier does not move the statistics
    spiked = np.where(mask > 0, adv, 1e6).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(normalized_advantages(jnp.asarray(spiked), jnp.asarray(mask)))[mask > 0], out[mask > 0], rtol=1e-5
    )


def test_loss_with_policy_weight_entropy_mask_and_normalisation_against_numpy():
    logp, value, returns, entropy, mask, pre = _batch()
    terms = reinforce_loss(
        jnp.asarray(logp),
        jnp.asarray(value),
        jnp.asarray(returns),
        jnp.asarray(mask),
        jnp.asarray(entropy),
        0.5,
        0.1,
        7.0,
        policy_coeff=0.25,
        entropy_mask=jnp.asarray(pre),
        normalize_advantages=True,
    )
    adv = returns - value
    sel = adv[mask > 0]
    a = (adv - sel.mean()) / (sel.std() + 1e-8)
    policy = np.sum(mask * -a * logp)
    value_l = np.sum(mask * (value - returns) ** 2)
    ent = np.sum(pre * entropy)
    assert float(terms.loss) == pytest.approx((0.25 * policy + 0.5 * value_l - 0.1 * ent) / 7.0, rel=1e-4)
    assert float(terms.entropy) == pytest.approx(ent / pre.sum(), rel=1e-5)
    # the value loss is never normalised: it fits the raw returns
    assert float(terms.value_loss) == pytest.approx(value_l / 7.0, rel=1e-5)


def test_schedules_value_warmup_entropy_anneal_and_lr_warmup():
    cfg = sarnet_preset(
        value_warmup_updates=3,
        entropy_coeff=0.2,
        entropy_final=0.02,
        entropy_anneal_updates=4,
        lr_warmup_updates=2,
        learning_rate=1e-3,
    )
    hp = HParams.from_config(cfg)
    got = [coefficients(cfg, hp, u) for u in range(10)]
    policy = [float(c.policy) for c in got]
    entropy = [float(c.entropy) for c in got]
    lr = [float(c.learning_rate) for c in got]
    assert policy == [0, 0, 0, 1, 1, 1, 1, 1, 1, 1]
    np.testing.assert_allclose(entropy, [0, 0, 0, 0.2, 0.155, 0.11, 0.065, 0.02, 0.02, 0.02], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(lr, [1e-3, 1e-3, 1e-3, 5e-4, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3], rtol=1e-6)
    # the learning-rate anneal counts from the end of the warm-up and the ramp multiplies it
    cfg = sarnet_preset(
        value_warmup_updates=2, lr_warmup_updates=2, lr_anneal_updates=4, learning_rate=1e-3, learning_rate_final=2e-4
    )
    lr = [float(coefficients(cfg, HParams.from_config(cfg), u).learning_rate) for u in range(9)]
    np.testing.assert_allclose(lr, [1e-3, 1e-3, 5e-4, 8e-4, 6e-4, 4e-4, 2e-4, 2e-4, 2e-4], rtol=1e-5)
    with pytest.raises(ConfigError, match="learning_rate_final"):
        sarnet_preset(learning_rate_final=-1e-3).validate()
    with pytest.raises(ConfigError, match="lr_anneal_updates"):
        sarnet_preset(lr_anneal_updates=-1).validate()
    # nothing configured: the constant weights of the plain trainer
    plain = sarnet_preset(entropy_coeff=0.05)
    c = coefficients(plain, HParams.from_config(plain), 123)
    assert (float(c.policy), float(c.entropy), float(c.learning_rate)) == pytest.approx((1.0, 0.05, 1e-3))


def test_bias_corrected_rmsprop_first_step_is_lr_sized():
    g = np.array([0.5, -2.0, 1e-3], np.float32)
    params = {"w": jnp.zeros(3)}
    moves = {}
    for corrected in (False, True):
        opt = make_rmsprop(0.97, 1e-8, bias_correction=corrected)
        new, _ = optimizer_step(opt, params, {"w": jnp.asarray(g)}, opt.init(params), 1e-3)
        moves[corrected] = -np.asarray(new["w"])
    # PyTorch's RMSprop: g / sqrt(0.03 g²) = 5.77 × lr; corrected: 1 × lr
    np.testing.assert_allclose(moves[False], 1e-3 * np.sign(g) / np.sqrt(0.03), rtol=1e-4)
    np.testing.assert_allclose(moves[True], 1e-3 * np.sign(g), rtol=1e-4)


def test_adaptive_entropy_weight_moves_towards_the_target_and_is_bounded():
    cfg = sarnet_preset(adaptive_entropy=True, entropy_coeff=0.05, entropy_target=0.2, entropy_coeff_lr=0.1)
    hp = HParams.from_config(cfg)
    log_c = initial_log_entropy_coeff(hp)
    assert float(jnp.exp(log_c)) == pytest.approx(0.05, rel=1e-6)
    # the schedule reads the adapted weight (0 during a value warm-up, as the fixed weight)
    assert float(coefficients(cfg, hp, 5, log_c + 1.0).entropy) == pytest.approx(0.05 * np.e, rel=1e-5)
    # entropy below the target: log c grows by η·(H* − H)/H*; above: it shrinks
    up = next_log_entropy_coeff(cfg, hp, log_c, jnp.float32(0.05))
    down = next_log_entropy_coeff(cfg, hp, log_c, jnp.float32(0.6))
    assert float(up - log_c) == pytest.approx(0.1 * (0.2 - 0.05) / 0.2, rel=1e-5)
    assert float(down - log_c) == pytest.approx(0.1 * (0.2 - 0.6) / 0.2, rel=1e-5)
    # held inside its range however long the entropy stays away from the target
    low, high = ADAPTIVE_ENTROPY_RANGE
    c = log_c
    for _ in range(2000):
        c = next_log_entropy_coeff(cfg, hp, c, jnp.float32(0.0))
    assert float(jnp.exp(c)) == pytest.approx(high, rel=1e-5)
    for _ in range(4000):
        c = next_log_entropy_coeff(cfg, hp, c, jnp.float32(5.0))
    assert float(jnp.exp(c)) == pytest.approx(low, rel=1e-4)
    # switched off: the weight never moves
    off = sarnet_preset(entropy_coeff=0.05)
    assert float(next_log_entropy_coeff(off, HParams.from_config(off), log_c, jnp.float32(0.0))) == float(log_c)


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(entropy_mask="post"), r"ReinforceConfig\.entropy_mask must be one of \['loss', 'pre'\]"),
        (dict(normalize_advantages=1), r"ReinforceConfig\.normalize_advantages must be a bool"),
        (dict(value_warmup_updates=-1), r"ReinforceConfig\.value_warmup_updates must be >= 0"),
        (dict(entropy_anneal_updates=2.0), r"ReinforceConfig\.entropy_anneal_updates must be an int"),
        (dict(entropy_final=-0.1), r"ReinforceConfig\.entropy_final must be in"),
        (dict(rms_bias_correction="yes"), r"ReinforceConfig\.rms_bias_correction must be a bool"),
        (
            dict(adaptive_entropy=True, entropy_coeff=0.1, entropy_anneal_updates=5),
            r"adaptive_entropy and ReinforceConfig\.entropy_anneal_updates=5 both set",
        ),
        (dict(adaptive_entropy=True, entropy_coeff=0.0), r"adaptive_entropy needs entropy_coeff > 0"),
        (dict(entropy_target=0.0), r"ReinforceConfig\.entropy_target must be"),
    ],
)
def test_invalid_mechanism_settings_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        sarnet_preset().replace(**changes)


def test_adaptive_entropy_weight_is_carried_through_a_tiny_run():
    import jax

    from sarnet_jax.algos.reinforce import make_trainer
    from sarnet_jax.algos.td3 import TeamModel

    cfg = sarnet_preset(
        model=TeamModel("commnet", {"encoder_units": 8, "lstm_units": 8}),
        num_envs=4,
        updates_per_epoch=3,
        num_epochs=1,
        eval_envs=0,
        adaptive_entropy=True,
        entropy_coeff=0.01,
        entropy_target=2.0,
        entropy_coeff_lr=0.5,
        normalize_advantages=True,
    )
    trainer = make_trainer(cfg)
    runner, metrics = jax.jit(trainer.train_segment)(trainer.init(jax.random.key(0)))
    # the 2-action policy's entropy (≤ ln 2) is below the target: the weight grows every update
    assert int(runner.train.updates) == 3
    grown = float(runner.train.log_entropy_coeff) - np.log(0.01)
    assert 3 * 0.5 * (2.0 - np.log(2)) / 2.0 - 1e-4 <= grown <= 3 * 0.5 * 2.0 / 2.0 + 1e-4
    assert np.isfinite(float(metrics["loss/total"]))


def test_mc_control_behaviour_policy_is_eps_soft_boltzmann():
    from sarnet_jax.algos.reinforce.rollout import behaviour_logits

    q = np.array([[-2.0, -12.0], [0.0, 0.5], [3.0, 3.0]], np.float32)
    got = np.exp(np.asarray(behaviour_logits(jnp.asarray(q), jnp.float32(2.0), jnp.float32(0.1))))
    boltz = np.exp(q / 2.0) / np.exp(q / 2.0).sum(-1, keepdims=True)
    np.testing.assert_allclose(got, 0.9 * boltz + 0.05, rtol=1e-5)
    assert got.min() >= 0.05 - 1e-7
    np.testing.assert_allclose(got.sum(-1), 1.0, rtol=1e-6)


def test_mc_control_regresses_q_of_the_taken_action_only():
    import functools

    import jax

    from sarnet_jax.algos.reinforce import make_trainer
    from sarnet_jax.algos.reinforce.rollout import act_mc_control, rollout_episodes
    from sarnet_jax.algos.td3 import TeamModel

    cfg = sarnet_preset(
        model=TeamModel("commnet", {"encoder_units": 8, "lstm_units": 8}),
        num_envs=3,
        updates_per_epoch=2,
        num_epochs=1,
        eval_envs=0,
        update="mc_control",
        explore_eps=0.2,
    )
    hp = HParams.from_config(cfg)
    c = coefficients(cfg, hp, 7)
    assert (float(c.policy), float(c.entropy)) == (0.0, 0.0)  # no policy-gradient or entropy term
    trainer = make_trainer(cfg)
    ctx = trainer.context
    runner = trainer.init(jax.random.key(1))
    act = functools.partial(act_mc_control, ctx, hp.q_temperature, hp.explore_eps)
    records = rollout_episodes(ctx, act, runner.train.params, ctx.env_params, jax.random.key(2), 3, 1)
    # the recorded "value" is Q(s, a) of the action drawn, read from the model's logits
    key = jax.random.key(3)
    carry = ctx.model.initial_carry((3,), ctx.num_agents)
    obs = jnp.zeros((3, ctx.num_agents, ctx.obs_dim))
    alive = jnp.ones((3, ctx.num_agents), bool)
    _, out = act(runner.train.params, carry, obs, alive, key)
    action, q_taken = out.action, out.value
    assert out.bootstrap is None  # q_bootstrap="none": Monte-Carlo returns
    _, out = ctx.model.apply(runner.train.params, carry, obs, alive, jax.random.split(key)[0], True)
    np.testing.assert_allclose(
        np.asarray(q_taken), np.take_along_axis(np.asarray(out.logits), np.asarray(action)[..., None], -1)[..., 0]
    )
    assert records.value.shape == records.reward.shape
    runner, metrics = jax.jit(trainer.train_segment)(runner)
    # the loss is the regression alone (the policy term, still reported, has weight 0)
    assert np.isfinite(float(metrics["loss/value"]))
    assert float(metrics["loss/total"]) == pytest.approx(cfg.value_coeff * float(metrics["loss/value"]), rel=1e-5)


def test_mc_control_exploration_anneal():
    cfg = sarnet_preset(update="mc_control", explore_eps=0.2, explore_eps_final=0.02, explore_anneal_updates=10)
    hp = HParams.from_config(cfg)
    eps = [float(coefficients(cfg, hp, u).explore_eps) for u in (0, 5, 10, 50)]
    np.testing.assert_allclose(eps, [0.2, 0.11, 0.02, 0.02], rtol=1e-5)
    # the learning-rate warm-up follows the value warm-up, also when the policy weight is 0
    warm = sarnet_preset(update="mc_control", value_warmup_updates=2, lr_warmup_updates=4, learning_rate=1e-3)
    lr = [float(coefficients(warm, HParams.from_config(warm), u).learning_rate) for u in range(7)]
    np.testing.assert_allclose(lr, [1e-3, 1e-3, 2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3], rtol=1e-6)


def test_mc_control_temperature_anneal():
    cfg = sarnet_preset(update="mc_control", q_temperature=1.0, q_temperature_final=0.2, q_temperature_anneal_updates=8)
    hp = HParams.from_config(cfg)
    temps = [float(coefficients(cfg, hp, u).q_temperature) for u in (0, 2, 8, 40)]
    np.testing.assert_allclose(temps, [1.0, 0.8, 0.2, 0.2], rtol=1e-6)
    # no anneal: the constant temperature
    const = sarnet_preset(update="mc_control", q_temperature=0.3)
    assert float(coefficients(const, HParams.from_config(const), 100).q_temperature) == pytest.approx(0.3)


def test_mc_control_decides_and_regresses_a_learned_gate():
    import functools

    import jax

    from sarnet_jax.algos.reinforce import make_trainer
    from sarnet_jax.algos.reinforce.losses import value_regression
    from sarnet_jax.algos.reinforce.rollout import act_mc_control, behaviour_logits, episode_mask, rollout_episodes
    from sarnet_jax.algos.reinforce.train import records_loss, value_targets
    from sarnet_jax.algos.td3 import TeamModel

    gated = TeamModel("ic3net", {"gate": "learned", "gate_mode": "sample", "encoder_units": 8, "lstm_units": 8})
    cfg = sarnet_preset(
        model=gated, num_envs=3, updates_per_epoch=2, num_epochs=1, eval_envs=0, update="mc_control", explore_eps=0.2
    )
    trainer = make_trainer(cfg)
    ctx = trainer.context
    assert ctx.model.set_gate is not None
    runner = trainer.init(jax.random.key(1))
    params, hp = runner.train.params, HParams.from_config(cfg)
    act = functools.partial(act_mc_control, ctx, jnp.float32(0.5), jnp.float32(0.2))
    # one state in 4,000 environments: the gate follows the ε-soft Boltzmann policy on the gate values
    e = 4000
    carry = ctx.model.initial_carry((e,), ctx.num_agents)
    obs = jnp.zeros((e, ctx.num_agents, ctx.obs_dim)).at[..., 0].set(1.0)
    alive = jnp.ones((e, ctx.num_agents), bool)
    new_carry, out = jax.jit(act)(params, carry, obs, alive, jax.random.key(3))
    _, model_out = ctx.model.apply(params, carry, obs, alive, None, False)
    q_gate = np.asarray(model_out.gate_logits)
    want = np.exp(np.asarray(behaviour_logits(jnp.asarray(q_gate[0, 0]), jnp.float32(0.5), jnp.float32(0.2))))
    gate = np.asarray(out.gate)
    assert abs(gate.mean() - want[1]) < 4 * np.sqrt(want[1] * (1 - want[1]) / gate.size)
    # the carry holds the decided gate (as a replayed gate_action would), and gate_value is Q_g(s, g)
    np.testing.assert_array_equal(np.asarray(new_carry.gate), gate)
    replayed, _ = ctx.model.apply(params, carry, obs, alive, jax.random.key(9), True, gate_action=out.gate)
    np.testing.assert_array_equal(np.asarray(replayed.gate), gate)
    np.testing.assert_allclose(
        np.asarray(out.gate_value), np.take_along_axis(q_gate, gate.astype(int)[..., None], -1)[..., 0], rtol=1e-6
    )
    # the loss regresses the gate head on the team's targets (gate_target="team"), or on the action's
    records = rollout_episodes(ctx, act, params, ctx.env_params, jax.random.key(2), 3, 1)
    assert records.gate_value.shape == records.value.shape
    assert cfg.gate_target == "team" and float(hp.mean_ratio) == 0.0  # individual returns for the actions
    terms, returns, mask = records_loss(cfg, records, hp, ctx.episode_len)
    em = episode_mask(ctx.episode_len, 1, 3)
    team = value_targets(records, em, mask, hp.replace(mean_ratio=jnp.float32(1.0)))
    assert not np.allclose(np.asarray(team), np.asarray(returns))
    norm = float(np.maximum(np.asarray(mask).sum(), 1.0)) if cfg.normalizer == "alive" else float(mask.size)
    both = value_regression(records.value, returns, mask) + value_regression(records.gate_value, team, mask)
    assert float(terms.value_loss) == pytest.approx(float(both) / norm, rel=1e-5)
    own, _, _ = records_loss(cfg.replace(gate_target="own"), records, hp, ctx.episode_len)
    both = value_regression(records.value, returns, mask) + value_regression(records.gate_value, returns, mask)
    assert float(own.value_loss) == pytest.approx(float(both) / norm, rel=1e-5)
    runner, metrics = jax.jit(trainer.train_segment)(runner)
    assert np.isfinite(float(metrics["loss/value"])) and 0.0 <= float(metrics["comm_rate"]) <= 1.0
    # the gate head learns: its parameters move
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), runner.train.params["gate"], params["gate"])
    assert max(jax.tree.leaves(moved)) > 0.0


def test_mc_control_config_checks():
    with pytest.raises(ConfigError, match=r"ReinforceConfig\.gate_target"):
        sarnet_preset(update="mc_control", gate_target="mine")
    with pytest.raises(ConfigError, match=r"ReinforceConfig\.explore_eps must be in"):
        sarnet_preset(update="mc_control", explore_eps=1.5)
