"""TD3 with a team that reads the other teams' hidden states (CommNet's
``foreign_senders``, the original SARNet code's cross-team message) on the
two-team probe: acting feeds the other team's previous states, the replayed
unrolls hold the stored chunk-start states fixed (as the original's training
graph does), and configs that cannot work are refused naming the field."""

from __future__ import annotations

import _td3_probe
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax import models
from sarnet_jax.algos.td3 import TeamModel, make_trainer
from sarnet_jax.algos.td3 import rollout as td3_rollout
from sarnet_jax.algos.td3 import update as td3_update
from sarnet_jax.algos.td3.replay import replay_gather
from sarnet_jax.training import ConfigError

_td3_probe.register()
TINY = _td3_probe.TINY
LEAK = TeamModel("commnet", {**TINY, "foreign_senders": True})


def leak_config(**changes):
    return _td3_probe.probe_config(**{"team_models": {"blue": LEAK}, **changes})


@pytest.fixture(scope="module")
def setup():
    trainer = make_trainer(leak_config())
    runner = jax.jit(trainer.warmup)(jax.jit(trainer.init)(jax.random.key(0)))
    return trainer, runner


def test_invalid_cross_team_configs_are_refused_naming_the_field():
    with pytest.raises(ConfigError, match=r"team_models\['blue'\].kwargs\['foreign_senders'\]=True .* \{'red': 6\}"):
        leak_config(model=TeamModel("rmaddpg", {**TINY, "lstm_units": 6}))
    with pytest.raises(ConfigError, match=r"TD3Config.model.kwargs\['foreign_senders'\]=True .* the one team"):
        _td3_probe.probe_config(env="cooperative_navigation", team_models={}, model=LEAK, chunk_len=5)
    from sarnet_jax.algos.reinforce import ReinforceConfig

    with pytest.raises(ConfigError, match=r"model.kwargs\['foreign_senders'\]=True .* single team"):
        ReinforceConfig(model=LEAK)


def test_acting_reads_the_other_teams_previous_states(setup):
    """Each acting step of the blue CommNet equals its model step with the red
    team's hidden states from before that step as the foreign input."""
    trainer, runner = setup
    ctx = trainer.context
    collect = jax.jit(lambda r, k: td3_rollout.collect_chunk(ctx, r.train, r.hparams, r.rollout, k))
    rollout, records, chunk = collect(runner, jax.random.key(3))  # the episode's first chunk
    rollout, records, chunk = collect(runner.replace(rollout=rollout), jax.random.key(4))  # its second
    tm = lambda x: jnp.swapaxes(x, 0, 1)
    before = {t: chunk.actor_carry[t] for t in ctx.teams}
    assert float(jnp.abs(before["red"].h).max()) > 0  # a mid-episode chunk: the red states are not zero
    for t in range(ctx.config.chunk_len):
        after, _ = ctx.models["blue"].apply(
            runner.train.actor["blue"],
            before["blue"],
            tm(chunk.obs["blue"])[t],
            tm(chunk.alive["blue"])[t],
            None,
            False,
            foreign=before["red"].h,
        )
        np.testing.assert_allclose(after.h, records.actor_carry_after["blue"].h[t], rtol=1e-5, atol=1e-6)
        before = jax.tree.map(lambda x: x[t], records.actor_carry_after)


def test_replayed_unrolls_hold_the_stored_states_fixed(setup):
    """The actor loss's batches carry the red states stored at each sampled
    chunk's start (p's own batch), and the target actor reads the states
    stored after the chunk's first step; a red state of zero would change the
    blue logits, so both are read."""
    trainer, runner = setup
    ctx = trainer.context
    idx = jnp.array([[0, 1, 2, 3], [4, 5, 6, 7], [1, 3, 5, 7]])  # [N, B]
    items = replay_gather(runner.buffer, idx)
    items = items.replace(
        actor_carry={**items.actor_carry, "red": items.actor_carry["red"].replace(h=jnp.full((3, 4, 2, 8), 0.5))}
    )
    batch = td3_update.make_batch(ctx, items, jnp.ones(idx.shape))
    ab = td3_update._team_actor_batches(ctx, "blue", runner.train.critic, batch, jax.random.key(1))
    np.testing.assert_array_equal(ab.foreign, batch.actor_carry["red"].h[2:3])  # blue is agent 2 of 3
    logits = td3_update.team_actor_logits(ctx, "blue", runner.train.actor["blue"], jax.tree.map(lambda x: x[0], ab))
    zero = jax.tree.map(lambda x: x[0], ab).replace(foreign=jnp.zeros_like(ab.foreign[0]))
    assert (
        float(jnp.abs(logits - td3_update.team_actor_logits(ctx, "blue", runner.train.actor["blue"], zero)).max())
        > 1e-4
    )
    # the target pass: the red states stored after each chunk's first step, held over the unroll
    key = jax.random.key(2)
    out = td3_update.target_actions(ctx, runner.train, runner.hparams, batch, key)
    key_blue = jax.random.split(key, 2)[1]
    key_model, key_action = jax.random.split(key_blue)
    logits, _ = td3_rollout.unroll_actor(
        ctx.models["blue"],
        runner.train.actor_target["blue"],
        batch.actor_carry_next["blue"],
        batch.next_obs["blue"],
        batch.next_alive["blue"],
        key_model,
        False,
        explore=True,
        foreign=models.foreign_states(ctx.models, batch.actor_carry_next, "blue"),
    )
    from sarnet_jax.training.actions import policy_action

    cfg, hp = ctx.config, runner.hparams
    expected = policy_action(
        key_action,
        logits,
        cfg.action_mode,
        temperature=hp.gumbel_temperature,
        noise=hp.target_noise,
        noise_clip=hp.target_noise_clip,
    )
    np.testing.assert_allclose(out["blue"], expected, rtol=1e-6, atol=1e-6)


def test_a_cross_team_run_trains_and_evaluates(setup):
    trainer, runner = setup
    state, metrics = jax.jit(trainer.train_segment)(runner)
    assert all(bool(jnp.isfinite(v).all()) for v in jax.tree.leaves(metrics))
    moved = jax.tree.map(
        lambda a, b: float(jnp.abs(a - b).max()), state.train.actor["blue"], runner.train.actor["blue"]
    )
    assert max(jax.tree.leaves(moved)) > 0
    report = jax.jit(trainer.evaluate)(state.train.actor, jax.random.key(9))
    assert all(bool(jnp.isfinite(v)) for v in jax.tree.leaves(report))
