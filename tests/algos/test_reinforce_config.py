"""REINFORCE config: presets against the originals' settings, validation
errors naming the field, the update's loss from hand-built records (deaths,
exits, re-entries, two episodes), and RMSprop's PyTorch semantics. No
trainer is compiled here."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import optax
import pytest

from sarnet_jax.algos.reinforce import HParams, ReinforceConfig, StepRecord, ic3net_preset, sarnet_preset
from sarnet_jax.algos.reinforce.train import records_loss
from sarnet_jax.algos.td3.config import TeamModel
from sarnet_jax.training import ConfigError, make_rmsprop, optimizer_step


def test_ic3net_preset_is_the_original_trainer():
    easy = ic3net_preset()
    assert easy.env_kwargs["add_rate_min"] == 0.1 and easy.env_kwargs["curr_end"] == 1250
    # 16 processes x 25 episodes of 20 steps = 400 environments x 1 episode
    assert easy.num_envs == 400 and easy.episodes_per_update == 1
    assert (easy.gamma, easy.value_coeff, easy.entropy_coeff) == (1.0, 0.01, 0.0)
    assert (easy.loss_mask, easy.normalizer, easy.detach_gap) == ("post", "steps", 10)
    assert (easy.optimizer, easy.rms_decay, easy.optimizer_eps, easy.max_grad_norm) == ("rmsprop", 0.97, 1e-6, None)
    assert (easy.updates_per_epoch, easy.num_epochs) == (10, 2000)
    assert easy.mean_ratio == 0.0 and easy.model.kwargs["gate_mode"] == "sample"
    assert ic3net_preset(model="commnet").mean_ratio == 1.0
    # 16 x 13 episodes of 40 steps (medium), 16 x 7 of 80 (hard)
    assert ic3net_preset(env="tj10").num_envs == 208
    assert ic3net_preset(env="tj20").num_envs == 112


def test_sarnet_preset_is_the_paper_setting():
    cfg = sarnet_preset()
    assert (cfg.env, cfg.model.name, cfg.num_envs, cfg.gamma) == ("tj6", "sarnet", 50, 0.96)
    assert (cfg.optimizer, cfg.learning_rate, cfg.loss_mask, cfg.normalizer) == ("adam", 1e-3, "pre", "alive")
    assert cfg.num_updates == 10_000  # 500k episodes of 50 environments


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(num_envs=0), r"ReinforceConfig\.num_envs must be >= 1"),
        (dict(detach_gap=2.5), r"ReinforceConfig\.detach_gap must be an int"),
        (dict(num_epochs=5, epochs_per_segment=2), r"epochs_per_segment=2 must divide .*num_epochs=5"),
        (dict(loss_mask="dead"), r"ReinforceConfig\.loss_mask must be one of \['post', 'pre'\]"),
        (dict(gamma=1.5), r"ReinforceConfig\.gamma must be in \[0\.0, 1\.0\]"),
        (dict(optimizer="sgd"), r"ReinforceConfig\.optimizer must be one of"),
        (dict(env="cooperative_navigation"), r"action space .* is not Discrete"),
        (dict(env="nope"), r"ReinforceConfig\.env='nope' is not registered"),
        (dict(env_kwargs={"num_cars": 0}), r"ReinforceConfig\.env_kwargs=.*num_cars must be an integer >= 1"),
        (dict(model=TeamModel("ic3net", {"gate_mode": "gumbel"})), r"gate must use gate_mode='sample'"),
        (dict(model=TeamModel("commnet", {"lstm": 3})), r"ReinforceConfig\.model\.kwargs=.* rejected"),
    ],
)
def test_invalid_configs_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        sarnet_preset().replace(**changes)


def test_config_json_round_trip():
    cfg = ic3net_preset(model="commnet", num_epochs=4)
    assert ReinforceConfig.from_json(cfg.to_json()) == cfg


# ------------------------------------------------------------ hand example
# One environment, 2 slots, two 3-step episodes back to back (K=2, T=3).
#  ep 1  t0: slot 0 enters.            t1: slot 0's car exits and a new car takes
#            slot 0 in the same step; slot 1 enters.  t2: the two new cars crash.
#  ep 2  t3: both slots enter, slot 1 is hit (-10).  t4: slot 0 exits, no re-entry.
#        t5: slot 0 stays dead.
R = np.array([[0, 0], [0, 0], [-10, -10], [0, -10], [-1, -1], [0, -2]], np.float32)
PRE = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], bool)
POST = np.array([[1, 0], [1, 1], [1, 1], [1, 1], [0, 1], [0, 1]], bool)
DONE = np.array([[0, 0], [1, 0], [0, 0], [0, 0], [1, 0], [0, 0]], bool)
# γ = 0.5, by hand. Individual returns: slot 0's return at its exit step t1 is
# cut from the new car's crash; nothing crosses the episode end at t2.
HAND_INDIVIDUAL = np.array([[0, -2.5], [0, -5], [-10, -10], [-0.5, -11], [-1, -2], [0, -2]], np.float32)
# Team-mean returns (λ = 1): slot 0's cooperative return ignores its exit.
_coop0 = np.array([-2.5, -5, -10, -0.5, -1, 0])
_coop1 = HAND_INDIVIDUAL[:, 1]
HAND_MEAN = np.repeat(((_coop0 + _coop1) / 2)[:, None], 2, axis=1).astype(np.float32)


def _records(value: float, log_prob: float) -> StepRecord:
    shape = (6, 1, 2)
    full = lambda v: jnp.full(shape, v, jnp.float32)
    return StepRecord(
        log_prob=full(log_prob),
        value=full(value),
        entropy=full(0.0),
        action=jnp.zeros(shape, jnp.int32),
        gate=None,
        reward=jnp.asarray(R)[:, None],
        alive=jnp.asarray(PRE)[:, None],
        next_alive=jnp.asarray(POST)[:, None],
        completed=jnp.asarray(DONE)[:, None],
        success=jnp.ones((6, 1), bool),
        crashes=jnp.zeros((6, 1), jnp.int32),
    )


@pytest.mark.parametrize("mean_ratio, want_returns", [(0.0, HAND_INDIVIDUAL), (1.0, HAND_MEAN)])
@pytest.mark.parametrize("loss_mask, normalizer", [("post", "steps"), ("pre", "alive")])
def test_update_loss_from_hand_records(mean_ratio, want_returns, loss_mask, normalizer):
    cfg = sarnet_preset(loss_mask=loss_mask, normalizer=normalizer)
    hp = HParams.from_config(cfg).replace(
        gamma=jnp.float32(0.5),
        mean_ratio=jnp.float32(mean_ratio),
        value_coeff=jnp.float32(0.01),
        entropy_coeff=jnp.float32(0.0),
    )
    terms, returns, mask = records_loss(cfg, _records(value=-1.0, log_prob=-0.5), hp, episode_len=3)
    np.testing.assert_allclose(np.asarray(returns)[:, 0], want_returns, atol=1e-6)
    want_mask = POST if loss_mask == "post" else PRE
    np.testing.assert_array_equal(np.asarray(mask)[:, 0], want_mask)
    # advantage A = R - V = R + 1; loss per trained entry: -A·logπ + 0.01·A²
    adv = want_returns + 1.0
    total = np.sum(want_mask * (0.5 * adv + 0.01 * adv**2))
    # post-step mask: the dead-slot action at t0/t3 (entries) is trained, the exit action at t4 is not
    norm = 6.0 if normalizer == "steps" else want_mask.sum()
    assert float(terms.loss) == pytest.approx(total / norm, rel=1e-5)
    assert float(terms.mask_count) == want_mask.sum()
    assert float(terms.mean_advantage) == pytest.approx(np.sum(want_mask * adv) / want_mask.sum(), rel=1e-5)


def _q_lambda_reference(v, lam, gamma, mask):
    """Individual λ-returns (μ = 0) by a plain backward loop over the hand
    example: G_t = r_t + γ·em_t·mm_t·[(1 − λ'_{t+1})·V_{t+1} + λ'_{t+1}·G_{t+1}],
    λ' = λ where the loss trains the entry, else 1."""
    g = np.zeros_like(R)
    for t in reversed(range(6)):
        last = t % 3 == 2
        for n in range(2):
            nxt = 0.0
            if not last and not DONE[t, n]:
                lam_next = lam if mask[t + 1, n] else 1.0
                nxt = (1.0 - lam_next) * v[t + 1, n] + lam_next * g[t + 1, n]
            g[t, n] = R[t, n] + gamma * nxt
    return g


@pytest.mark.parametrize("lam", [1.0, 0.5, 0.0])
def test_mc_control_bootstrapped_targets_from_hand_records(lam):
    # Q(λ): the regression targets are λ-returns of the recorded state values;
    # λ = 1 gives the Monte-Carlo returns back, λ = 0 one-step targets
    cfg = sarnet_preset(update="mc_control", q_bootstrap="max", loss_mask="pre")
    hp = HParams.from_config(cfg).replace(
        gamma=jnp.float32(0.5), mean_ratio=jnp.float32(0.0), gae_lambda=jnp.float32(lam)
    )
    v = RNG_V.normal(-3.0, 2.0, (6, 2)).astype(np.float32)
    records = _records(value=-1.0, log_prob=-0.5).replace(bootstrap=jnp.asarray(v)[:, None])
    _, targets, mask = records_loss(cfg, records, hp, episode_len=3)
    want = HAND_INDIVIDUAL if lam == 1.0 else _q_lambda_reference(v, lam, 0.5, PRE)
    np.testing.assert_allclose(np.asarray(targets)[:, 0], want, atol=1e-5)
    if lam == 0.0:
        # slot 1 at t1 is dead: its target runs on to the λ-return of t2 (an entry), and slot 0 at t0
        # bootstraps from V at t1 where the loss trains it
        assert np.asarray(targets)[0, 0, 0] == pytest.approx(0.5 * v[1, 0], abs=1e-6)


RNG_V = np.random.default_rng(11)


def test_mc_control_bootstrap_options():
    from sarnet_jax.algos.reinforce.rollout import behaviour_logits, state_value

    q = jnp.asarray(np.random.default_rng(3).normal(size=(5, 3, 2)), jnp.float32)
    b = behaviour_logits(q, jnp.float32(0.3), jnp.float32(0.1))
    np.testing.assert_allclose(state_value(q, b, "max"), np.max(np.asarray(q), -1))
    np.testing.assert_allclose(
        state_value(q, b, "expected"), np.sum(np.exp(np.asarray(b)) * np.asarray(q), -1), rtol=1e-6
    )
    assert state_value(q, b, "none") is None
    with pytest.raises(ConfigError, match=r"ReinforceConfig\.q_bootstrap='max' needs update='mc_control'"):
        sarnet_preset(q_bootstrap="max")
    with pytest.raises(ConfigError, match=r"ReinforceConfig\.q_bootstrap must be one of"):
        sarnet_preset(update="mc_control", q_bootstrap="greedy")


def test_rmsprop_is_pytorch_rmsprop():
    # v ← 0.97 v + 0.03 g², θ ← θ − lr g / (√v + 1e-6), v₀ = 0
    opt = make_rmsprop()
    params = {"w": jnp.array([1.0, -2.0])}
    state = opt.init(params)
    v = np.zeros(2)
    theta = np.array([1.0, -2.0])
    for g in (np.array([0.5, -1e-7]), np.array([-0.25, 3e-7])):
        params, state = optimizer_step(opt, params, {"w": jnp.asarray(g, jnp.float32)}, state, 1e-3)
        v = 0.97 * v + 0.03 * g**2
        theta = theta - 1e-3 * g / (np.sqrt(v) + 1e-6)
    np.testing.assert_allclose(np.asarray(params["w"]), theta, rtol=1e-6)
    # with eps inside the root the tiny second coordinate would move ~10x less
    inside = optax.scale_by_rms(decay=0.97, eps=1e-6, eps_in_sqrt=True)
    d, _ = inside.update({"w": jnp.array([0.0, -1e-7])}, inside.init(params))
    assert abs(float(d["w"][1])) < 0.1 * abs(1e-7 / (np.sqrt(0.03) * 1e-7 + 1e-6))
