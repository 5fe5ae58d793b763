"""PPO in the on-policy trainer (``ReinforceConfig.update="ppo"``): GAE against
a plain loop with deaths, exits and episode ends, and against the REINFORCE
returns at λ = 1; the clipped surrogate and value clipping against numpy; the
re-evaluation from stored carries and keys reproducing the rollout exactly
(SARNet's dropout, IC3Net's learned and forced gates); the one-epoch,
one-minibatch gradient against the unclipped surrogate; config errors naming
the field; tiny runs on the traffic junction and discrete cooperative
navigation (and REINFORCE there), deterministic per seed; vmap over seeds.

Everything runs on a 4×4 junction with 2 slots or a 3-agent spread with
8-step episodes, so each program compiles in seconds."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.reinforce import (
    HParams,
    discounted_returns,
    gae_advantages,
    make_trainer,
    ppo,
    ppo_loss,
    sarnet_preset,
)
from sarnet_jax.algos.reinforce.schedules import coefficients
from sarnet_jax.algos.reinforce.state import curriculum_params
from sarnet_jax.algos.td3.config import TeamModel
from sarnet_jax.training import ConfigError, optimizer_step

RNG = np.random.default_rng(11)

# 4x4 easy junction, 2 slots, 5-step episodes: with detach_gap 2 the last chunk
# of each episode is padded (chunks of 2, 2, 1 steps)
TJ_ENV = dict(
    difficulty="easy", num_cars=2, dim=4, max_steps=5, add_rate_min=0.3, add_rate_max=0.5, curr_start=1, curr_end=3
)
SMALL = {"encoder_units": 8, "lstm_units": 8}
TJ_PPO = sarnet_preset(
    env="traffic_junction",
    env_kwargs=TJ_ENV,
    model=TeamModel("commnet", SMALL),
    num_envs=4,
    episodes_per_update=2,
    updates_per_epoch=1,
    num_epochs=3,
    detach_gap=2,
    eval_envs=2,
    update="ppo",
    ppo_epochs=2,
    num_minibatches=2,
    normalize_advantages=True,
    entropy_coeff=0.05,
    value_coeff=0.5,
    mean_ratio=0.5,
)
# discrete cooperative navigation: mpe2's simple_spread (cooperative_navigation
# itself has continuous actions only), shortened to 8 steps
CN_ENV = dict(N=3, max_cycles=8)
CN_PPO = TJ_PPO.replace(env="simple_spread", env_kwargs=CN_ENV, episodes_per_update=1, detach_gap=3)


# ----------------------------------------------------------------- GAE
def _masks(T=8, B=2, N=3):
    r = RNG.normal(-1.0, 2.0, (T, B, N)).astype(np.float32)
    v = RNG.normal(0.0, 3.0, (T, B, N)).astype(np.float32)
    em = np.ones((T, B), np.float32)
    em[3] = 0.0  # an episode ends after step 3 ...
    em[-1] = 0.0  # ... and at the last step
    done = np.zeros((T, B, N), np.float32)
    done[1, 0, 0] = done[5, 1, 2] = done[6, 0, 1] = 1.0  # exits
    valid = (RNG.uniform(size=(T, B, N)) < 0.7).astype(np.float32)  # deaths: values not trained
    valid[2, 0, 0] = 0.0  # the slot is empty after its exit at step 1
    return r, v, em, done, valid


def _numpy_gae(r, v, em, done, valid, gamma, lam, mu):
    """Textbook δ-form GAE per stream, one (env, slot) at a time; λ' = 1 where
    the next value is not a trained estimate."""
    T, B, N = r.shape
    adv = np.zeros((T, B, N))
    for b in range(B):
        for i in range(N):
            coop = indiv = 0.0
            for t in reversed(range(T)):
                nxt = v[t + 1, b, i] if t + 1 < T else 0.0
                lam_next = (lam if valid[t + 1, b, i] else 1.0) if t + 1 < T else 1.0
                keep_c = em[t, b]
                keep_i = em[t, b] * (1.0 - done[t, b, i])
                delta_c = r[t, b].mean() + gamma * keep_c * nxt - v[t, b, i]
                delta_i = r[t, b, i] + gamma * keep_i * nxt - v[t, b, i]
                coop = delta_c + gamma * keep_c * lam_next * coop
                indiv = delta_i + gamma * keep_i * lam_next * indiv
                adv[t, b, i] = mu * coop + (1.0 - mu) * indiv
    return adv


@pytest.mark.parametrize("mu", [0.0, 0.3, 1.0])
def test_gae_against_a_numpy_loop_with_deaths_exits_and_episode_ends(mu):
    r, v, em, done, valid = _masks()
    adv, targets = gae_advantages(r, v, em, done, valid, 0.9, 0.8, mu)
    want = _numpy_gae(r, v, em, done, valid, 0.9, 0.8, mu)
    np.testing.assert_allclose(adv, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(targets, want + v, rtol=1e-5, atol=1e-5)
    # λ = 0: one-step TD errors on the individual stream (nothing valid to skip)
    adv0, _ = gae_advantages(r, v, em, done, np.ones_like(valid), 0.9, 0.0, 0.0)
    nxt = np.concatenate([v[1:], np.zeros_like(v[:1])])
    np.testing.assert_allclose(adv0, r + 0.9 * em[..., None] * (1 - done) * nxt - v, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("gamma, mu", [(0.5, 0.0), (0.96, 1.0), (1.0, 0.4)])
def test_gae_at_lambda_one_is_the_discounted_return(gamma, mu):
    r, v, em, done, valid = _masks()
    adv, targets = gae_advantages(r, v, em, done, valid, gamma, 1.0, mu)
    returns = np.asarray(discounted_returns(r, em, done, gamma, mu))
    np.testing.assert_allclose(np.asarray(adv) + v, returns, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(targets, returns, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------- loss
def test_clipped_surrogate_and_value_clipping_against_numpy():
    shape = (5, 3, 2)
    old_lp = -RNG.uniform(0.2, 2.0, shape).astype(np.float32)
    lp = (old_lp + RNG.normal(0.0, 0.4, shape)).astype(np.float32)  # ratios well outside 1 ± 0.2
    old_v = RNG.normal(0.0, 1.0, shape).astype(np.float32)
    v = (old_v + RNG.normal(0.0, 0.5, shape)).astype(np.float32)
    adv = RNG.normal(0.0, 2.0, shape).astype(np.float32)
    target = (old_v + adv).astype(np.float32)
    ent = RNG.uniform(0.0, 1.5, shape).astype(np.float32)
    mask = (RNG.uniform(size=shape) < 0.7).astype(np.float32)
    emask = np.maximum(mask, RNG.uniform(size=shape) < 0.5).astype(np.float32)
    eps, veps, cv, ce, cp, norm = 0.2, 0.3, 0.5, 0.01, 0.7, 9.0
    for normalize in (False, True):
        terms = ppo_loss(
            lp,
            old_lp,
            v,
            old_v,
            adv,
            target,
            mask,
            ent,
            eps,
            veps,
            cv,
            ce,
            norm,
            policy_coeff=cp,
            entropy_mask=emask,
            normalize_advantages=normalize,
        )
        a = adv
        if normalize:
            sel = adv[mask > 0]
            a = (adv - sel.mean()) / (sel.std() + 1e-8)
        ratio = np.exp(lp - old_lp)
        surrogate = np.minimum(ratio * a, np.clip(ratio, 1 - eps, 1 + eps) * a)
        policy = np.sum(mask * -surrogate)
        v_clip = old_v + np.clip(v - old_v, -veps, veps)
        value = np.sum(mask * np.maximum((v - target) ** 2, (v_clip - target) ** 2))
        entropy = np.sum(emask * ent)
        assert float(terms.loss) == pytest.approx((cp * policy + cv * value - ce * entropy) / norm, rel=1e-5)
        assert float(terms.policy_loss) == pytest.approx(policy / norm, rel=1e-5)
        assert float(terms.value_loss) == pytest.approx(value / norm, rel=1e-5)
        assert float(terms.entropy) == pytest.approx(entropy / emask.sum(), rel=1e-5)
        clipped = (np.abs(ratio - 1) > eps).astype(np.float32)
        assert float(terms.clip_fraction) == pytest.approx(np.sum(mask * clipped) / mask.sum(), rel=1e-5)
        assert 0.0 < float(terms.clip_fraction) < 1.0 and 0.0 < float(terms.value_clip_fraction) < 1.0
    # both clips bite: the clipped value error is larger somewhere, the clipped ratio too
    assert np.any((v_clip - target) ** 2 > (v - target) ** 2 + 1e-3)


# --------------------------------------------------------- re-evaluation
MODELS = {
    "commnet": TeamModel("commnet", SMALL),
    "sarnet_dropout": TeamModel(
        "sarnet", {**SMALL, "query_units": 4, "value_units": 4, "action_units": 8, "memory_keep": 0.5, "read_keep": 0.5}
    ),
    "ic3net_learned": TeamModel("ic3net", {**SMALL, "gate": "learned", "gate_mode": "sample"}),
    "ic3net_always": TeamModel("ic3net", {**SMALL, "gate": "always"}),
}


def _rollout_batch(cfg, key=3):
    trainer = make_trainer(cfg)
    ctx = trainer.context
    runner = trainer.init(jax.random.key(0))
    env_params = curriculum_params(ctx, jnp.int32(2))  # add rate 0.49: cars on the grid
    records = jax.jit(lambda p, k: ppo.collect_rollout(ctx, p, env_params, k))(runner.train.params, jax.random.key(key))
    return trainer, ctx, runner, records, ppo.prepare_batch(ctx, records, runner.hparams)


@pytest.mark.parametrize("name", list(MODELS))
def test_reevaluation_from_stored_carries_and_keys_reproduces_the_rollout(name):
    cfg = TJ_PPO.replace(model=MODELS[name])
    _, ctx, runner, records, batch = _rollout_batch(cfg)
    assert float(jnp.sum(records.alive)) >= 4  # cars were on the grid
    # G = 2, K·C = 2·3 chunks, E = 4; the 6th step of each episode is padding
    assert batch.action.shape == (2, 6, 4, 2)
    assert float(jnp.sum(batch.mask[1, 2::3])) == 0.0
    # any minibatch of environments, in any order (the first one of the first epoch included)
    envs = jnp.array([3, 1])
    minibatch = ppo.select_envs(batch, envs)
    new = jax.jit(functools.partial(ppo.reevaluate, ctx))(runner.train.params, minibatch)
    real = (
        np.broadcast_to(
            np.asarray(ppo._real_steps(ctx.episode_len, cfg.detach_gap, 2))[:, :, None, None], minibatch.mask.shape
        )
        > 0
    )
    for field in ("log_prob", "value"):
        np.testing.assert_array_equal(
            np.asarray(getattr(new, field))[real], np.asarray(getattr(minibatch, field))[real]
        )
    if name == "sarnet_dropout":
        # the keys matter: other keys draw other dropout masks, other log-probabilities
        other = minibatch.replace(
            act_key=jax.random.split(jax.random.key(99), minibatch.act_key.size).reshape(minibatch.act_key.shape)
        )
        redrawn = jax.jit(functools.partial(ppo.reevaluate, ctx))(runner.train.params, other)
        assert not np.allclose(np.asarray(redrawn.log_prob)[real], np.asarray(minibatch.log_prob)[real])
    if name == "ic3net_learned":
        # the gate was sampled (both choices occur) and its log-probability is in log π
        gates = np.asarray(records.gate)[np.asarray(records.alive)]
        assert 0.0 < gates.mean() < 1.0


def test_one_epoch_one_minibatch_gradient_is_the_unclipped_surrogate_gradient():
    cfg = TJ_PPO.replace(ppo_epochs=1, num_minibatches=1)
    trainer, ctx, runner, records, batch = _rollout_batch(cfg)
    hparams = runner.hparams
    coeffs = coefficients(cfg, hparams, 0)

    def surrogate(params):
        # ratio = π_new / π_old, no clipping; unclipped value error; the entropy bonus
        new = ppo.reevaluate(ctx, params, batch)
        mask = batch.mask
        adv = batch.advantage
        mean = jnp.sum(mask * adv) / jnp.sum(mask)
        std = jnp.sqrt(jnp.sum(mask * (adv - mean) ** 2) / jnp.sum(mask))
        adv = (adv - mean) / (std + 1e-8)
        ratio = jnp.exp(new.log_prob - jax.lax.stop_gradient(new.log_prob))
        loss = (
            jnp.sum(mask * -ratio * adv)
            + hparams.value_coeff * jnp.sum(mask * (new.value - batch.target) ** 2)
            - coeffs.entropy * jnp.sum(batch.entropy_mask * new.entropy)
        )
        return loss / jnp.sum(mask)

    params = runner.train.params
    ppo_grad = jax.jit(jax.grad(lambda p: ppo.minibatch_loss(ctx, p, hparams, coeffs, batch)[0]))(params)
    ref_grad = jax.jit(jax.grad(surrogate))(params)
    flat, ref = jax.tree.leaves(ppo_grad), jax.tree.leaves(ref_grad)
    assert sum(float(jnp.sum(jnp.abs(g))) for g in flat) > 1e-3
    for g, h in zip(flat, ref):
        np.testing.assert_allclose(g, h, rtol=1e-4, atol=1e-6)
    # the trainer's update is one optimiser step along that gradient (same rollout key)
    new_runner, metrics = jax.jit(functools.partial(ppo.ppo_update_step, ctx))(runner)

    @jax.jit
    def one_step(runner):
        _, key_roll, _ = jax.random.split(runner.key, 3)  # the update's rollout key
        records = ppo.collect_rollout(ctx, params, curriculum_params(ctx, runner.train.updates), key_roll)
        batch = ppo.prepare_batch(ctx, records, hparams)
        grad = jax.grad(lambda p: ppo.minibatch_loss(ctx, p, hparams, coeffs, batch)[0])(params)
        return optimizer_step(ctx.optimizer, params, grad, runner.train.opt_state, coeffs.learning_rate)[0]

    want = one_step(runner)
    for a, b in zip(jax.tree.leaves(new_runner.train.params), jax.tree.leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    assert float(metrics["ppo/approx_kl"]) == pytest.approx(0.0, abs=1e-6)
    assert float(metrics["ppo/clip_fraction"]) == 0.0


# ----------------------------------------------------------------- config
@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(update="a2c"), r"ReinforceConfig\.update must be one of \['reinforce', 'ppo', 'mc_control'\]"),
        (
            dict(update="ppo", num_minibatches=3),
            r"ReinforceConfig\.num_minibatches=3 must divide ReinforceConfig\.num_envs=50",
        ),
        (dict(update="ppo", ppo_epochs=0), r"ReinforceConfig\.ppo_epochs must be >= 1"),
        (dict(update="ppo", num_minibatches=2.0), r"ReinforceConfig\.num_minibatches must be an int"),
        (dict(update="ppo", gae_lambda=1.5), r"ReinforceConfig\.gae_lambda must be in \[0\.0, 1\.0\]"),
        (dict(update="ppo", clip_eps=0.0), r"ReinforceConfig\.clip_eps must be in \(0\.0, inf\]"),
        (dict(update="ppo", value_clip_eps=-1.0), r"ReinforceConfig\.value_clip_eps must be in \(0\.0, inf\]"),
    ],
)
def test_invalid_ppo_configs_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        sarnet_preset().replace(**changes)


def test_ppo_hyperparameters_are_traced_and_sweepable():
    from sarnet_jax.sweep import resolve_target

    cfg = sarnet_preset(update="ppo", gae_lambda=0.9, clip_eps=0.1, value_clip_eps=0.5)
    hp = HParams.from_config(cfg)
    assert (float(hp.gae_lambda), float(hp.clip_eps), float(hp.value_clip_eps)) == pytest.approx((0.9, 0.1, 0.5))
    assert {"gae_lambda", "clip_eps", "value_clip_eps"} <= set(resolve_target(cfg).traced_fields)
    # REINFORCE ignores the PPO-only sizes
    assert sarnet_preset(num_minibatches=3).num_minibatches == 3


# ------------------------------------------------------------------- runs
RUNS = {
    "tj_ppo": TJ_PPO,
    "tj_ppo_ic3net_gate": TJ_PPO.replace(model=MODELS["ic3net_learned"], num_epochs=2),
    "cn_ppo": CN_PPO,
    "cn_reinforce": CN_PPO.replace(update="reinforce"),
    "jaxmarl_ppo": CN_PPO.replace(
        env="jaxmarl", env_kwargs={"env_id": "MPE_simple_spread_v3", "action_type": "Discrete"}
    ),
}


@pytest.fixture(scope="module")
def compiled_train():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = jax.jit(make_trainer(RUNS[name]).train)
        return cache[name]

    return get


#: the runs kept out of the default suite for its time budget (``pytest -m slow`` runs them)
SLOW_RUNS = ("tj_ppo_ic3net_gate", "cn_reinforce", "jaxmarl_ppo")


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_RUNS else n for n in RUNS])
def test_tiny_runs_are_finite_and_deterministic(name, compiled_train):
    if name.startswith("jaxmarl"):
        pytest.importorskip("jaxmarl")
    cfg = RUNS[name]
    train = compiled_train(name)
    _, metrics = train(jax.random.key(4))
    _, again = train(jax.random.key(4))
    _, other = train(jax.random.key(5))
    assert metrics["loss/total"].shape == (cfg.num_segments,)
    for key, value in metrics.items():
        if key != "add_rate":
            assert np.all(np.isfinite(value)), key
        np.testing.assert_array_equal(value, again[key])
    assert not np.array_equal(metrics["train/reward"], other["train/reward"])
    if cfg.env == "traffic_junction":
        assert {"train/success", "eval/success", "train/crashes"} <= set(metrics)
    else:  # no success without the junction's info: episode returns instead
        assert "train/success" not in metrics and {"train/return", "eval/return"} <= set(metrics)
        np.testing.assert_allclose(metrics["train/reward"], 3 * metrics["train/return"], rtol=1e-5)
    if cfg.update == "ppo":
        assert np.all(metrics["ppo/approx_kl"] >= 0.0) and "ppo/clip_fraction" in metrics
    if "ic3net" in name:
        assert 0.0 < float(metrics["comm_rate"][0]) < 1.0


def test_vmap_over_two_seeds_matches_single_runs(compiled_train):
    trainer = make_trainer(TJ_PPO)
    keys = jax.random.split(jax.random.key(7), 2)
    _, stacked = jax.jit(jax.vmap(trainer.train))(keys)
    for i in range(2):
        _, single = compiled_train("tj_ppo")(keys[i])
        for name in ("loss/total", "train/reward", "eval/success", "grad_norm", "ppo/approx_kl"):
            np.testing.assert_allclose(stacked[name][i], single[name], rtol=2e-4, atol=1e-5)
    assert not np.allclose(stacked["loss/total"][0], stacked["loss/total"][1])


def test_reward_scale_scales_the_gae_targets_and_the_reinforce_returns():
    """``reward_scale`` multiplies the rewards before GAE / the returns: with the
    value at 0 everywhere both scale exactly; the logged episode return does not."""
    from sarnet_jax.algos.reinforce.train import records_loss

    trainer, ctx, runner, records, batch = _rollout_batch(CN_PPO)
    records = records.replace(value=jnp.zeros_like(records.value))
    h1 = runner.hparams
    h3 = h1.replace(reward_scale=jnp.float32(3.0))
    b1, b3 = ppo.prepare_batch(ctx, records, h1), ppo.prepare_batch(ctx, records, h3)
    np.testing.assert_allclose(b3.target, 3.0 * np.asarray(b1.target), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(b3.advantage, 3.0 * np.asarray(b1.advantage), rtol=1e-5, atol=1e-5)
    # REINFORCE: the value term of the loss is Σ mask·(0 − R)², so it scales by 9
    cfg = ctx.config.replace(update="reinforce")
    t1 = records_loss(cfg, records, h1, ctx.episode_len)[0]
    t3 = records_loss(cfg, records, h3, ctx.episode_len)[0]
    assert float(t1.value_loss) > 0
    np.testing.assert_allclose(float(t3.value_loss), 9.0 * float(t1.value_loss), rtol=1e-4)
    with pytest.raises(ConfigError, match="reward_scale"):
        CN_PPO.replace(reward_scale=0.0).validate()


@pytest.mark.slow  # ~5 min on an idle 2-core CPU: the quickstart preset's whole budget (its 2 shards vmapped)
def test_quickstart_ppo_preset_solves_most_of_cn3_within_its_budget():
    """The main job (``sarnet-jax train``'s preset: PPO, SARNet, discrete CN
    N = 3, its 64 environments in 2 shards; seed 0, its own 3.2M-step
    budget), the paper's protocol over 200 episodes with greedy actions,
    against thresholds from ``experiments/results/quickstart`` (800 episodes
    per seed): seeds 0/1/2 trained vmapped reach benchmark reward −15.0 /
    −15.5 / −14.6, 1.1–1.6 collisions per agent and episode, and seed 0 alone
    (``cli_run/``) −13.0; random actions give −107 and distance 106, the TD3
    quickstart −42 in about the same time."""
    import envs
    from experiments.configs import quickstart_config
    from sarnet_jax import runs
    from sarnet_jax.evaluate import EvalConfig, make_evaluate

    config = quickstart_config()
    algo = runs.algo_of(config)
    runner, _ = jax.jit(make_trainer(config).train)(jax.random.key(0))
    env, env_params = envs.make(config.env, **dict(config.env_kwargs))
    evaluate = make_evaluate(env, env_params, algo.policy(config), EvalConfig(num_envs=200, num_rounds=1))
    metrics = evaluate(algo.actor_params(config, runner), jax.random.key(11))
    assert float(metrics["agents/reward"]) > -24.0, metrics
    assert float(metrics["agents/collisions"]) < 3.0, metrics
    assert float(metrics["agents/min_dist"]) < 22.0, metrics
