"""Data-parallel PPO (``ReinforceConfig.env_shards``): the environments split
into shards, each rolled out and cut into minibatches on its own, the
gradients summed over the shards.

- the sharded minibatch gradient is exactly the unsharded gradient of the same
  minibatch (both normalisers, normalised advantages), and so are the loss
  terms;
- every shard ends an update with the same runner state and metrics (the
  vmapped shards, where nothing would hide a shard-dependent output; the
  ``shard_map`` path does not check it);
- ``shard_map`` over two devices (a subprocess with two CPU devices) gives the
  numbers of the shards vmapped on one device, its state replicated on both,
  and a resumed state does not compile a second program;
- config errors name the field; ``env_shards=1`` is the unsharded update.

Sizes: the 4×4 junction and the 8-step spread of ``test_ppo.py``."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax import runs
from sarnet_jax.algos.reinforce import make_trainer, ppo, sarnet_preset
from sarnet_jax.algos.reinforce.train import coefficients
from sarnet_jax.sharding import ENV_SHARD_AXIS
from sarnet_jax.training import ConfigError

from test_ppo import CN_PPO, TJ_PPO, _rollout_batch  # tests/algos is on sys.path (pytest's rootdir import)

REPO = Path(__file__).resolve().parents[2]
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
        np.testing.assert_allclose(getattr(terms, name), [getattr(want_terms, name)] * 2, rtol=2e-4, atol=1e-6,
                                   err_msg=name)
    assert float(want_terms.approx_kl) > 0.0


@pytest.mark.parametrize("cfg", [TJ_SHARDED, pytest.param(CN_PPO.replace(env_shards=2), marks=pytest.mark.slow)],
                         ids=["tj", "cn"])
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
    moved = [float(jnp.max(jnp.abs(a[0] - b))) for a, b in zip(jax.tree.leaves(new_runner.train.params),
                                                                 jax.tree.leaves(runner.train.params))]
    assert max(moved) > 0.0
    _, key_roll, _ = jax.random.split(runner.key, 3)
    per_shard = [ppo.collect_rollout(ctx, runner.train.params, ctx.env_params, jax.random.fold_in(key_roll, i))
                 for i in range(2)]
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
        (dict(env_shards=4), r"num_minibatches=2 must divide the environments of one shard, "
                             r"num_envs / env_shards = 4 / 4 = 1"),
        (dict(env_shards=2, update="reinforce"), r"ReinforceConfig\.env_shards=2 needs update='ppo'"),
    ],
)
def test_invalid_shard_configs_name_the_field(changes, match):
    with pytest.raises(ConfigError, match=match):
        TJ_PPO.replace(**changes)


def test_a_sharded_config_splits_its_environments_not_its_seeds():
    with pytest.raises(ValueError, match="env_shards=2 splits its environments, not its seeds"):
        runs.compiled(TJ_SHARDED, 2, devices=2)


# shard_map over two CPU devices against the vmapped shards of this process
_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    assert jax.device_count() == 2, jax.devices()
    from sarnet_jax import runs
    from test_ppo import TJ_PPO
    comp = runs.compiled(TJ_PPO.replace(env_shards=2), 1)
    state = comp.init(jax.random.key(5))
    state, metrics = comp.train_segment(state)
    devices = sorted(d.id for d in jax.tree.leaves(state.train.params)[0].sharding.device_set)
    resumed, _ = comp.train_segment(comp.place(jax.device_get(state)))
    # a sweep splits its runs over the devices: each run's shards are vmapped on its device
    import sarnet_jax
    swept = sarnet_jax.sweep(TJ_PPO.replace(env_shards=2, num_epochs=1), {"learning_rate": [1e-3, 3e-3]}, [5],
                             metric="train/reward", verbose=False)
    out = {"params": [np.asarray(x).ravel().tolist() for x in jax.tree.leaves(state.train.params)],
           "loss": float(metrics["loss/total"]), "reward": float(metrics["train/reward"]),
           "devices": devices, "compiles": comp.train_segment._cache_size(),
           "sweep_reward": np.asarray(swept.metrics["train/reward"]).tolist()}
    print("RESULT" + json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def two_devices():
    env = dict(os.environ, JAX_PLATFORMS="cpu", SARNET_CPU_DEVICES="2")
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if "xla_force_host_platform_device_count" not in f)
    env["XLA_FLAGS"] += " --xla_force_host_platform_device_count=2"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(Path(__file__).parent), env.get("PYTHONPATH", "")])
    result = subprocess.run([sys.executable, "-c", _SCRIPT], cwd=REPO, env=env, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    line = next(x for x in result.stdout.splitlines() if x.startswith("RESULT"))
    return json.loads(line[len("RESULT"):])


def test_shard_map_over_two_devices_matches_the_vmapped_shards(two_devices):
    comp = runs.compiled(TJ_SHARDED, 1)
    state = comp.init(jax.random.key(5))
    state, metrics = comp.train_segment(state)
    for got, want in zip(two_devices["params"], jax.tree.leaves(state.train.params)):
        np.testing.assert_allclose(got, np.asarray(want).ravel(), rtol=1e-4, atol=1e-6)
    assert two_devices["loss"] == pytest.approx(float(metrics["loss/total"]), rel=1e-4, abs=1e-6)
    assert two_devices["reward"] == pytest.approx(float(metrics["train/reward"]), rel=1e-5)
    assert two_devices["devices"] == [0, 1]  # the state replicated on both devices
    assert two_devices["compiles"] == 1  # the resumed (host) state was placed back, not recompiled


def test_a_sweep_of_a_sharded_config_runs_each_point_on_its_own_device(two_devices):
    """The sweep's points take the devices; point ``p`` is the single sharded run
    with its learning rate (the first segment's training reward: same rollout)."""
    reward = np.asarray(two_devices["sweep_reward"])  # [points, seeds, segments] or [points, seeds]
    assert reward.shape[:2] == (2, 1)
    comp = runs.compiled(TJ_SHARDED.replace(num_epochs=1), 1)
    _, metrics = comp.train_segment(comp.init(jax.random.key(5)))
    np.testing.assert_allclose(reward.reshape(2, -1)[:, 0], float(metrics["train/reward"]), rtol=1e-5)


def test_a_sharded_config_round_trips_through_json():
    """A run directory's ``config.json`` keeps the shard count."""
    cfg = sarnet_preset(update="ppo", num_envs=8, num_minibatches=2, env_shards=2)
    again = type(cfg).from_json(cfg.to_json())
    assert again == cfg and again.env_shards == 2
