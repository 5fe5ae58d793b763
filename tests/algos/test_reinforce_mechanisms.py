"""The switchable pieces that keep REINFORCE from collapsing on the traffic
junction, each against a plain numpy computation: batch-normalised advantages,
the entropy bonus over its own mask, the value warm-up, the entropy anneal, the
learning-rate warm-up and bias-corrected RMSprop."""

import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.reinforce import sarnet_preset
from sarnet_jax.algos.reinforce.losses import normalized_advantages, reinforce_loss
from sarnet_jax.algos.reinforce.train import HParams, coefficients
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
    np.testing.assert_allclose(np.asarray(normalized_advantages(jnp.asarray(spiked), jnp.asarray(mask)))[mask > 0],
                               out[mask > 0], rtol=1e-5)


def test_loss_with_policy_weight_entropy_mask_and_normalisation_against_numpy():
    logp, value, returns, entropy, mask, pre = _batch()
    terms = reinforce_loss(
        jnp.asarray(logp), jnp.asarray(value), jnp.asarray(returns), jnp.asarray(mask), jnp.asarray(entropy),
        0.5, 0.1, 7.0, policy_coeff=0.25, entropy_mask=jnp.asarray(pre), normalize_advantages=True,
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
    cfg = sarnet_preset(value_warmup_updates=3, entropy_coeff=0.2, entropy_final=0.02, entropy_anneal_updates=4,
                        lr_warmup_updates=2, learning_rate=1e-3)
    hp = HParams.from_config(cfg)
    got = [coefficients(cfg, hp, u) for u in range(10)]
    policy = [float(c.policy) for c in got]
    entropy = [float(c.entropy) for c in got]
    lr = [float(c.learning_rate) for c in got]
    assert policy == [0, 0, 0, 1, 1, 1, 1, 1, 1, 1]
    np.testing.assert_allclose(entropy, [0, 0, 0, 0.2, 0.155, 0.11, 0.065, 0.02, 0.02, 0.02], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(lr, [1e-3, 1e-3, 1e-3, 5e-4, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3], rtol=1e-6)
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


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(entropy_mask="post"), r"ReinforceConfig\.entropy_mask must be one of \['loss', 'pre'\]"),
        (dict(normalize_advantages=1), r"ReinforceConfig\.normalize_advantages must be a bool"),
        (dict(value_warmup_updates=-1), r"ReinforceConfig\.value_warmup_updates must be >= 0"),
        (dict(entropy_anneal_updates=2.0), r"ReinforceConfig\.entropy_anneal_updates must be an int"),
        (dict(entropy_final=-0.1), r"ReinforceConfig\.entropy_final must be in"),
        (dict(rms_bias_correction="yes"), r"ReinforceConfig\.rms_bias_correction must be a bool"),
    ],
)
def test_invalid_mechanism_settings_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        sarnet_preset().replace(**changes)
