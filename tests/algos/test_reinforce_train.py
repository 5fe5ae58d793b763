"""The REINFORCE trainer end to end on a small traffic junction: curriculum,
counters and a short run that improves on its start, exact resume from a
checkpoint, the gradient through the rollout against a re-run over stored
observations (with the detach), IC3Net's gate in the log-probability; slow:
vmap over seeds, and learning to beat always-GAS.

Compiled programs are shared through module-scope fixtures (the host
``run`` caches its jitted segment by config)."""

from __future__ import annotations

import csv
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax import rundir, runs
from sarnet_jax.algos.reinforce import make_trainer, sarnet_preset
from sarnet_jax.algos.reinforce.rollout import act_policy, rollout_episodes
from sarnet_jax.algos.reinforce.state import curriculum_params
from sarnet_jax.algos.reinforce.train import records_loss
from sarnet_jax.algos.td3.config import TeamModel
from sarnet_jax.runs import run
from sarnet_jax.training import ConfigError

# 5x5 easy junction, 2 slots, 10-step episodes; add rate 0.3 -> 0.5 over epochs 1 -> 3
# (0.3, 0.4, then 0.49 from the original's flooring). Always-GAS crashes when the
# two entries fill in the same step (success ≈ 0.64 at 0.49); avoiding that takes
# a car that knows where the other one is, i.e. communication (vision 0).
LEARN_ENV = dict(
    difficulty="easy", num_cars=2, dim=4, max_steps=10, add_rate_min=0.3, add_rate_max=0.5, curr_start=1, curr_end=3
)
LEARN = sarnet_preset(
    env="traffic_junction",
    env_kwargs=LEARN_ENV,
    model=TeamModel("commnet", {"encoder_units": 32, "lstm_units": 32}),
    num_envs=128,
    updates_per_epoch=10,
    num_epochs=100,
    detach_gap=10,
    eval_envs=256,
    learning_rate=3e-3,
    entropy_coeff=0.05,
    mean_ratio=1.0,
    value_coeff=0.5,
)
# the smaller program of the gradient test: 2 slots, 4-step episodes, 2 per update
TINY_ENV = dict(LEARN_ENV, max_steps=4)
TINY = LEARN.replace(
    env_kwargs=TINY_ENV,
    model=TeamModel("commnet", {"encoder_units": 8, "lstm_units": 8}),
    num_envs=2,
    episodes_per_update=2,
    updates_per_epoch=1,
    num_epochs=4,
    detach_gap=2,
    eval_envs=0,
)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    return out, run(LEARN, out, seed=3, num_segments=4, progress=False)


def test_curriculum_counters_and_improvement(full_run):
    out, result = full_run
    hist = result.history
    assert [r["segment"] for r in hist] == [1, 2, 3, 4]
    # epoch e uses the rate latched at reset: 0.3, +0.1 per epoch, floored to 0.01 (0.49)
    np.testing.assert_allclose([r["add_rate"] for r in hist], [0.3, 0.4, 0.49, 0.49], atol=1e-6)
    steps = LEARN.num_envs * 10 * LEARN.updates_per_epoch
    assert [r["env_steps"] for r in hist] == [steps * k for k in (1, 2, 3, 4)]
    assert [r["updates"] for r in hist] == [10, 20, 30, 40] and [r["epoch"] for r in hist] == [1, 2, 3, 4]
    for r in hist:
        for split in ("train", "eval"):
            assert 0.0 <= r[f"{split}/success"] <= r[f"{split}/steps_before_first_crash"] <= 1.0
        assert np.isfinite(r["loss/total"]) and r["grad_norm"] > 0.0
    # smoke test of learning: at a higher add rate (more cars) the policy already
    # crashes less and earns more than the random initial policy (measured:
    # reward -18.1 -> -13.8, crashes 1.76 -> 1.35 per episode), and the baseline fits better
    assert hist[-1]["train/reward"] > hist[0]["train/reward"] + 2.0
    assert hist[-1]["train/crashes"] < hist[0]["train/crashes"]
    assert hist[-1]["loss/value"] < hist[0]["loss/value"]
    with (out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and float(rows[-1]["loss/total"]) == hist[-1]["loss/total"]


def test_resume_reproduces_the_uninterrupted_run(full_run, tmp_path):
    _, full = full_run
    first = run(LEARN, tmp_path, seed=3, num_segments=2, progress=False)
    assert first.segments_done == 2
    rest = run(LEARN, tmp_path, seed=3, num_segments=4, progress=False)  # a new call: restores checkpoint 2
    assert [r["segment"] for r in rest.history] == [3, 4]
    for a, b in zip(full.history[2:], rest.history):
        assert a == b  # bitwise identical metrics
    for a, b in zip(jax.tree.leaves(full.runner_state.train.params), jax.tree.leaves(rest.runner_state.train.params)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ConfigError, match=r"holds a different config \(fields learning_rate\)"):
        run(LEARN.replace(learning_rate=1e-2), tmp_path, progress=False)


def test_a_longer_config_extends_the_finished_run_exactly(full_run, tmp_path):
    """A finished 2-epoch run given the 4-epoch config trains epochs 3-4 from
    its checkpoint, bit for bit the segments the uninterrupted run trained (no
    schedule reads ``num_epochs``), and records the change; a length below the
    checkpoints, or a change of any other field with it, is refused."""
    _, full = full_run
    short, long = LEARN.replace(num_epochs=2), LEARN.replace(num_epochs=4)
    assert run(short, tmp_path, seed=3, progress=False).segments_done == 2
    rest = run(long, tmp_path, seed=3, progress=False)
    assert [r["segment"] for r in rest.history] == [3, 4]
    for a, b in zip(full.history[2:], rest.history):
        assert a == b
    for a, b in zip(jax.tree.leaves(full.runner_state.train.params), jax.tree.leaves(rest.runner_state.train.params)):
        np.testing.assert_array_equal(a, b)
    assert rundir.read_config(tmp_path / "config.json", type(long)) == long
    meta = rundir.read_run_json(tmp_path / "run.json")
    assert meta["length_changes"] == [{"field": "num_epochs", "from": 2, "to": 4, "at_segment": 2}]
    assert meta["segments_done"] == 4 and meta["wall_time_s"] > 0
    with pytest.raises(ConfigError, match=r"num_epochs=2 makes 2 segments, below the 4 segments"):
        run(short, tmp_path, seed=3, progress=False)
    with pytest.raises(ConfigError, match=r"fields num_epochs, learning_rate"):
        run(LEARN.replace(num_epochs=6, learning_rate=1e-2), tmp_path, seed=3, progress=False)
    assert rundir.read_config(tmp_path / "config.json", type(long)) == long  # a refused call writes nothing


def test_the_segment_program_does_not_read_the_run_length():
    """The extension above is exact only while nothing but ``num_segments``
    reads ``num_epochs``: the traced init and segment are the same program at
    two lengths (a schedule that read it would change them)."""
    from sarnet_jax.algos.reinforce.spec import SPEC

    assert SPEC.length_field == "num_epochs"
    key = jax.random.key(0)

    def programs(cfg):
        t = make_trainer(cfg)
        state = jax.eval_shape(t.init, key)
        return [str(jax.make_jaxpr(t.init)(key)), str(jax.make_jaxpr(t.train_segment)(state))]

    assert programs(TINY) == programs(TINY.replace(num_epochs=3 * TINY.num_epochs))


@pytest.mark.slow
def test_vmap_over_seeds_matches_single_runs():
    cfg = TINY.replace(num_envs=4, eval_envs=4, num_epochs=3)
    comp = runs.compiled(cfg)
    trainer, init, segment = comp.trainer, comp.init, comp.train_segment
    keys = jax.random.split(jax.random.key(7), 2)
    _, stacked = jax.jit(jax.vmap(trainer.train))(keys)
    for i in range(2):
        state = init(keys[i])
        for s in range(cfg.num_segments):
            state, metrics = segment(state)
            for name in ("loss/total", "train/reward", "eval/success", "grad_norm"):
                np.testing.assert_allclose(stacked[name][i, s], metrics[name], rtol=2e-4, atol=1e-5)
    assert not np.allclose(stacked["loss/total"][0], stacked["loss/total"][1])


def test_compact_observations_train_the_onehot_run():
    """``compact_obs=True`` reaches the model with its layout: the same
    parameters, the same sampled trajectory and losses as the one-hot run."""
    cfg = TINY.replace(num_envs=4, eval_envs=4, num_epochs=3)  # the vmap test's program (compiled once)
    compact = cfg.replace(env_kwargs={**cfg.env_kwargs, "compact_obs": True})
    one_hot, packed = runs.compiled(cfg), runs.compiled(compact)
    assert packed.trainer.context.model.config.obs_layout is not None
    a, b = one_hot.init(jax.random.key(7)), packed.init(jax.random.key(7))
    jax.tree.map(np.testing.assert_array_equal, a.train.params, b.train.params)
    for _ in range(cfg.num_segments):
        a, want = one_hot.train_segment(a)
        b, got = packed.train_segment(b)
        for name in ("loss/total", "train/reward", "eval/success", "grad_norm"):
            np.testing.assert_allclose(got[name], want[name], rtol=2e-4, atol=1e-5)
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-5), a.train.params, b.train.params)


@pytest.mark.slow
def test_commnet_beats_always_gas():
    """Learning: ~1000 updates of 1280 env steps; greedy evaluation on 4000
    fresh episodes at the final add rate against always-GAS on the same count."""
    import time

    comp = runs.compiled(LEARN)
    trainer, init, segment = comp.trainer, comp.init, comp.train_segment
    start = time.perf_counter()
    state = init(jax.random.key(0))
    for _ in range(LEARN.num_segments):
        state, metrics = segment(state)
    final = LEARN.num_epochs  # both evaluated at the final add rate, 0.49
    learned = jax.jit(lambda p, k: trainer.evaluate(p, k, 4000, True, final))(state.train.params, jax.random.key(9))
    gas = trainer.evaluate_fixed(0, jax.random.key(9), 4000, final)
    elapsed = time.perf_counter() - start
    print(f"learned {float(learned['success']):.3f} vs always-GAS {float(gas['success']):.3f} in {elapsed:.0f} s")
    assert float(learned["success"]) > float(gas["success"]) + 0.2


def test_gradient_through_the_rollout_equals_a_rerun_over_stored_observations():
    # The trainer differentiates the rollout's own forward pass. The textbook
    # alternative re-runs the model over the stored observations with the
    # carry zeroed at each episode start and detached every detach_gap steps;
    # both must give the same gradient (the environment adds no gradient path).
    cfg = TINY  # T = 4, K = 2, detach_gap = 2: one detach inside each episode
    trainer = make_trainer(cfg)
    ctx = trainer.context
    runner = trainer.init(jax.random.key(0))
    # every term of the loss is live: policy, value (0.3) and entropy (0.05)
    hparams = runner.hparams.replace(value_coeff=jnp.float32(0.3))
    assert float(hparams.entropy_coeff) == pytest.approx(0.05)
    env_params = curriculum_params(ctx, jnp.int32(2))

    def stash_obs(params, carry, obs, alive, key):
        # the trainer's policy step, with the observation returned in the (unused) gate slot
        carry, out = act_policy(ctx, True, False, params, carry, obs, alive, key)
        return carry, out.replace(gate=obs)

    def rollout_loss(params, key):
        records = rollout_episodes(ctx, stash_obs, params, env_params, key, cfg.num_envs, cfg.episodes_per_update)
        obs = records.gate
        terms, _, _ = records_loss(cfg, records.replace(gate=None), hparams, ctx.episode_len)
        return terms.loss, (records.replace(gate=None), obs)

    def rerun_loss(params, records, obs, gap):
        log_probs, values, entropies = [], [], []
        for t in range(obs.shape[0]):
            step = t % ctx.episode_len
            if step == 0:
                carry = ctx.model.initial_carry((cfg.num_envs,), ctx.num_agents)
            elif step % gap == 0:
                carry = jax.lax.stop_gradient(carry)
            carry, out = ctx.model.apply(params, carry, obs[t], records.alive[t], None, True)
            log_pi = jax.nn.log_softmax(out.logits)
            log_probs.append(jnp.take_along_axis(log_pi, records.action[t][..., None], -1)[..., 0])
            values.append(out.value)
            entropies.append(-jnp.sum(jnp.exp(log_pi) * log_pi, -1))
        rerun = records.replace(log_prob=jnp.stack(log_probs), value=jnp.stack(values), entropy=jnp.stack(entropies))
        return records_loss(cfg, rerun, hparams, ctx.episode_len)[0].loss

    (loss, (records, obs)), grad = jax.jit(jax.value_and_grad(rollout_loss, has_aux=True))(
        runner.train.params, jax.random.key(11)
    )
    assert float(jnp.sum(records.alive)) >= 4  # cars were on the grid
    rerun = lambda gap: jax.jit(jax.value_and_grad(functools.partial(rerun_loss, gap=gap)))
    loss_rerun, grad_rerun = rerun(cfg.detach_gap)(runner.train.params, records, obs)
    assert float(loss) == pytest.approx(float(loss_rerun), rel=1e-5)
    flat, flat_rerun = jax.tree.leaves(grad), jax.tree.leaves(grad_rerun)
    assert sum(float(jnp.sum(jnp.abs(g))) for g in flat) > 1e-3
    for g, h in zip(flat, flat_rerun):
        np.testing.assert_allclose(g, h, rtol=1e-4, atol=1e-6)
    # without the detach the gradient differs: the truncation is really applied
    _, grad_untruncated = rerun(ctx.episode_len)(runner.train.params, records, obs)
    assert any(not np.allclose(g, h, rtol=1e-3, atol=1e-5) for g, h in zip(flat, jax.tree.leaves(grad_untruncated)))


def test_ic3net_gate_log_prob_joins_the_action_log_prob():
    cfg = TINY.replace(model=TeamModel("ic3net", {"encoder_units": 8, "lstm_units": 8, "gate_mode": "sample"}))
    ctx = make_trainer(cfg).context
    n, batch = ctx.num_agents, 5
    k_params, k_h, k_obs, key = jax.random.split(jax.random.key(0), 4)
    params = ctx.model.init(k_params, ctx.obs_dim, ctx.num_actions, n)
    carry = ctx.model.initial_carry((batch,), n)
    carry = carry.replace(h=jax.random.normal(k_h, carry.h.shape), gate=jnp.ones(carry.gate.shape))
    obs = jax.random.uniform(k_obs, (batch, n, ctx.obs_dim))
    alive = jnp.ones((batch, n), bool)
    _, out = act_policy(ctx, True, False, params, carry, obs, alive, key)
    action, log_prob, entropy, gate = out.action, out.log_prob, out.entropy, out.gate
    # act_policy draws the model's noise (the gate sample) from the first half of its key
    _, out = ctx.model.apply(params, carry, obs, alive, jax.random.split(key)[0], True)
    head = jnp.take_along_axis(jax.nn.log_softmax(out.logits), action[..., None], -1)[..., 0]
    assert np.all(np.asarray(out.gate_log_prob) < 0.0)
    np.testing.assert_allclose(log_prob, head + out.gate_log_prob, rtol=1e-6)
    np.testing.assert_array_equal(gate, out.gate)
    entropy_of = lambda logits: -jnp.sum(jax.nn.softmax(logits) * jax.nn.log_softmax(logits), -1)
    np.testing.assert_allclose(entropy, entropy_of(out.logits) + entropy_of(out.gate_logits), rtol=1e-5)
