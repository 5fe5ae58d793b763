"""Data-parallel PPO (``ReinforceConfig.env_shards``): the environments split
into shards, each rolled out and cut into minibatches on its own, the
gradients summed over the shards.

- the sharded minibatch gradient is exactly the unsharded gradient of the same
  minibatch (both normalisers, normalised advantages), and so are the loss
  terms;
- every shard ends an update with the same runner state and metrics (the
  vmapped shards, where nothing would hide a shard-dependent output; the
  ``shard_map`` path does not check it);
- ``shard_map`` over two devices gives the numbers of the shards vmapped on
  one device, its state replicated on both, and a resumed state does not
  compile a second program; a sweep of a sharded config equals the single
  runs (both need two devices: skipped on one, run by ``.ci/run`` under 4
  forced host devices);
- config errors name the field; ``env_shards=1`` is the unsharded update.

Sizes: the 4×4 junction and the 8-step spread of ``test_ppo.py``."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_ppo import CN_PPO, TJ_PPO, _rollout_batch  # tests/algos is on sys.path (pytest's rootdir import)

from sarnet_jax import runs
from sarnet_jax.algos.reinforce import make_trainer, ppo, sarnet_preset
from sarnet_jax.algos.reinforce.schedules import coefficients
from sarnet_jax.sharding import ENV_SHARD_AXIS, env_shards_vmapped
from sarnet_jax.training import ConfigError

# 4 environments in 2 shards of 2, one environment per shard in each of the 2 minibatches
TJ_SHARDED = TJ_PPO.replace(env_shards=2)


def _split_envs(tree, num_shards):
    """``[..., E, ...] → [S, ..., E / S, ...]`` on the batch's environment axes
    (axis 2 of the step fields, axis 1 of the chunk-start carries)."""

    def split(x, axis):
        parts = jnp.split(x, num_shards, axis=axis)
        return jnp.stack(parts)

    steps = jax.tree.map(lambda x: split(x, 2), tree.replace(start_carry=None))
    return steps.replace(start_carry=jax.tree.map(lambda x: split(x, 1), tree.start_carry))


@pytest.mark.parametrize("normalizer", ["alive", pytest.param("steps", marks=pytest.mark.slow)])
def test_sharded_minibatch_gradient_is_the_whole_minibatch_gradient(normalizer):
    cfg = TJ_PPO.replace(normalizer=normalizer, num_minibatches=1)
    _, ctx, runner, _, batch = _rollout_batch(cfg)
    hparams, coeffs = runner.hparams, coefficients(cfg, runner.hparams, 0)
    params = runner.train.params
    assert float(jnp.sum(batch.mask)) > 0
    # perturb the parameters so that the ratios are not 1 (clipping and the kl are exercised)
    params = jax.tree.map(lambda p: p + 0.05 * jnp.sin(jnp.arange(p.size).reshape(p.shape)), params)

    loss = lambda c, p, b: ppo.minibatch_loss(c, p, hparams, coeffs, b)
    (_, want_terms), want = jax.jit(jax.value_and_grad(functools.partial(loss, ctx), has_aux=True))(params, batch)

    sharded_ctx = make_trainer(cfg.replace(env_shards=2)).context

    def shard(b):
        (_, terms), grads = jax.value_and_grad(functools.partial(loss, sharded_ctx), has_aux=True)(params, b)
        terms = terms.replace(loss=jax.lax.psum(terms.loss, ENV_SHARD_AXIS))
        return terms, jax.lax.psum(grads, ENV_SHARD_AXIS)

    terms, grads = jax.jit(jax.vmap(shard, axis_name=ENV_SHARD_AXIS))(_split_envs(batch, 2))
    assert sum(float(jnp.sum(jnp.abs(g))) for g in jax.tree.leaves(want)) > 1e-3
    for g, h in zip(jax.tree.leaves(grads), jax.tree.leaves(want)):
        np.testing.assert_allclose(g[0], h, rtol=2e-4, atol=1e-6)
        np.testing.assert_allclose(g[1], h, rtol=2e-4, atol=1e-6)
    for name in ("loss", "entropy", "mean_advantage", "mask_count", "approx_kl", "clip_fraction"):
        np.testing.assert_allclose(
            getattr(terms, name), [getattr(want_terms, name)] * 2, rtol=2e-4, atol=1e-6, err_msg=name
        )
    assert float(want_terms.approx_kl) > 0.0


@pytest.mark.parametrize(
    "cfg", [TJ_SHARDED, pytest.param(CN_PPO.replace(env_shards=2), marks=pytest.mark.slow)], ids=["tj", "cn"]
)
def test_every_shard_ends_an_update_with_the_same_state_and_metrics(cfg):
    trainer = make_trainer(cfg)
    ctx = trainer.context
    runner = trainer.init(jax.random.key(1))
    update = functools.partial(ppo.ppo_update_shard, ctx)
    stacked = jax.jit(jax.vmap(update, in_axes=None, axis_name=ENV_SHARD_AXIS, axis_size=2))(runner)
    new_runner, metrics = stacked
    for path, leaf in jax.tree_util.tree_flatten_with_path(stacked)[0]:
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        np.testing.assert_array_equal(leaf[0], leaf[1], err_msg=jax.tree_util.keystr(path))
    # the update moved the parameters, and the two shards rolled out different episodes
    moved = [
        float(jnp.max(jnp.abs(a[0] - b)))
        for a, b in zip(jax.tree.leaves(new_runner.train.params), jax.tree.leaves(runner.train.params))
    ]
    assert max(moved) > 0.0
    _, key_roll, _ = jax.random.split(runner.key, 3)
    per_shard = [
        ppo.collect_rollout(ctx, runner.train.params, ctx.env_params, jax.random.fold_in(key_roll, i)) for i in range(2)
    ]
    assert not np.array_equal(per_shard[0].reward, per_shard[1].reward)
    assert per_shard[0].reward.shape[1] == cfg.num_envs // 2
    assert int(new_runner.env_steps[0]) == ctx.steps_per_update


def test_one_shard_is_the_unsharded_update():
    assert TJ_PPO.env_shards == 1
    ctx = make_trainer(TJ_PPO).context
    assert ppo.shard_axis(ctx) is None and ppo.shard_envs(ctx) == TJ_PPO.num_envs
    key = jax.random.key(3)
    assert np.array_equal(jax.random.key_data(ppo.shard_key(ctx, key)), jax.random.key_data(key))


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(env_shards=3), r"ReinforceConfig\.env_shards=3 must divide ReinforceConfig\.num_envs=4"),
        (dict(env_shards=0), r"ReinforceConfig\.env_shards must be >= 1"),
        (dict(env_shards=2.0), r"ReinforceConfig\.env_shards must be an int"),
        (
            dict(env_shards=4),
            r"num_minibatches=2 must divide the environments of one shard, "
            r"num_envs / env_shards = 4 / 4 = 1",
        ),
        (dict(env_shards=2, update="reinforce"), r"ReinforceConfig\.env_shards=2 needs update='ppo'"),
    ],
)
def test_invalid_shard_configs_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        TJ_PPO.replace(**changes)


def test_a_sharded_config_splits_its_environments_not_its_seeds():
    with pytest.raises(ValueError, match="env_shards=2 splits its environments, not its seeds"):
        runs.compiled(TJ_SHARDED, 2, devices=2)


# shard_map needs two devices: the default suite runs on one (skipped there), and
# .ci/run runs this file again under 4 forced host devices
needs_two_devices = pytest.mark.skipif(
    jax.device_count() < 2, reason="shard_map needs 2 devices (.ci/run runs this file under 4 forced host devices)"
)


@needs_two_devices
def test_shard_map_over_two_devices_matches_the_vmapped_shards():
    comp = runs.compiled(TJ_SHARDED, 1)
    state = comp.init(jax.random.key(5))
    state, metrics = comp.train_segment(state)
    leaf = jax.tree.leaves(state.train.params)[0]
    assert len(leaf.sharding.device_set) == 2  # the state replicated on both devices of the env mesh
    with env_shards_vmapped():  # traced here: the same shards vmapped on one device
        trainer = make_trainer(TJ_SHARDED)
        ref, ref_metrics = jax.jit(trainer.train_segment)(jax.jit(trainer.init)(jax.random.key(5)))
    for got, want in zip(jax.tree.leaves(state.train.params), jax.tree.leaves(ref.train.params)):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    for name in ("loss/total", "train/reward", "grad_norm"):
        np.testing.assert_allclose(metrics[name], ref_metrics[name], rtol=1e-4, atol=1e-6, err_msg=name)
    # a resumed (host) state is placed back on the mesh: no second program
    comp.train_segment(comp.place(jax.device_get(state)))
    assert comp.train_segment._cache_size() == 1


@needs_two_devices
def test_a_sweep_of_a_sharded_config_runs_each_point_on_its_own_device():
    """The sweep's points take the devices and each run's shards are vmapped on
    its device; point ``p`` is the single sharded run (the first segment's
    training reward: the rollout before any update, whatever the learning rate)."""
    import sarnet_jax

    config = TJ_SHARDED.replace(num_epochs=1)
    swept = sarnet_jax.sweep.sweep(config, {"learning_rate": [1e-3, 3e-3]}, [5], metric="train/reward", verbose=False)
    reward = np.asarray(swept.metrics["train/reward"]).reshape(2, -1)
    comp = runs.compiled(config, 1)
    _, metrics = comp.train_segment(comp.init(jax.random.key(5)))
    np.testing.assert_allclose(reward[:, 0], float(metrics["train/reward"]), rtol=1e-5)


def test_a_sharded_config_round_trips_through_json():
    """A run directory's ``config.json`` keeps the shard count."""
    cfg = sarnet_preset(update="ppo", num_envs=8, num_minibatches=2, env_shards=2)
    again = type(cfg).from_json(cfg.to_json())
    assert again == cfg and again.env_shards == 2
