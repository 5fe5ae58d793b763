"""The TD3 trainer end to end on a tiny two-team probe environment.

Compiled functions are module-scoped so the file compiles each program once:
``init``, ``warmup``, ``train_segment`` (which contains the update round),
``collect_chunk`` and ``critic_targets``.
"""

from __future__ import annotations

import _td3_probe
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.td3 import TD3Config, TeamModel, make_trainer
from sarnet_jax.algos.td3 import rollout as td3_rollout
from sarnet_jax.algos.td3 import update as td3_update
from sarnet_jax.algos.td3.critic import critic_input, critic_unroll_one
from sarnet_jax.algos.td3.replay import replay_gather
from sarnet_jax.training import Checkpointer, ConfigError, NonFiniteMetricError, resume, run

_td3_probe.register()

TINY = _td3_probe.TINY


def tiny_config(**changes) -> TD3Config:
    return _td3_probe.probe_config(**changes)


@pytest.fixture(scope="module")
def setup():
    cfg = tiny_config()
    trainer = make_trainer(cfg)
    fns = {
        "init": jax.jit(trainer.init),
        "warmup": jax.jit(trainer.warmup),
        "segment": jax.jit(trainer.train_segment),
    }
    return cfg, trainer, fns


@pytest.fixture(scope="module")
def warm(setup):
    _, _, fns = setup
    return fns["warmup"](fns["init"](jax.random.key(0)))


# ------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"num_envs": 0}, "TD3Config.num_envs must be >= 1"),
        ({"batch_size": 16}, "TD3Config.batch_size=16 must not exceed TD3Config.learning_starts=8"),
        ({"chunk_len": 3, "update_every": 1}, "TD3Config.chunk_len=3 must divide the episode length max_steps=4"),
        ({"update_every": 3}, "TD3Config.update_every=3 must divide TD3Config.chunk_len=2"),
        ({"env": "nope"}, "TD3Config.env='nope' is not registered"),
        ({"model": TeamModel("transformer")}, "TD3Config.model.name='transformer' is not a registered model"),
        ({"team_models": {"green": TeamModel("sarnet")}}, "team(s) ['green'] that 'td3_probe' does not have"),
        ({"team_models": {"blue": TeamModel("commnet", {"lstm_units": -1})}}, "team_models['blue'].kwargs"),
        ({"action_mode": "hybrid"}, "TD3Config.action_mode must be one of"),
        ({"gamma": 1.5}, "TD3Config.gamma must be in [0.0, 1.0]"),
        ({"total_env_steps": 16}, "leaves no full training segment"),
        ({"frozen_teams": ("green",)}, "TD3Config.frozen_teams=['green'] must name distinct teams"),
        ({"frozen_teams": ("red", "blue")}, "freezes every team"),
        ({"frozen_teams": "blue"}, "TD3Config.frozen_teams must be a tuple of team names"),
    ],
)
def test_invalid_configs_are_rejected_naming_the_field(changes, needle):
    with pytest.raises(ConfigError) as err:
        tiny_config(**changes)
    assert needle in str(err.value)


def test_config_json_round_trip():
    cfg = tiny_config()
    assert TD3Config.from_json(cfg.to_json()) == cfg


def test_curve_keys_add_the_first_teams_benchmark():
    from sarnet_jax.algos.td3.spec import SPEC

    pp = TD3Config(env="predator_prey", env_kwargs={"num_predators": 6, "num_prey": 2, "distance_shaping": 0.1})
    assert SPEC.curve_keys(pp) == (
        "return/predators",
        "return/prey",
        "benchmark/predators/captures",
        "loss/critic",
        "loss/actor",
    )
    cn = SPEC.curve_keys(TD3Config(env_kwargs={"num_agents": 3}))
    assert cn[1:5] == tuple(f"benchmark/agents/{k}" for k in ("collisions", "min_dist", "occupied", "reward"))


def test_paper_defaults():
    cfg = TD3Config(env_kwargs={"num_agents": 6})
    assert (cfg.num_envs, cfg.chunk_len, cfg.buffer_capacity, cfg.learning_starts) == (200, 10, 100_000, 10_000)
    assert (cfg.update_every, cfg.batch_size, cfg.gamma, cfg.tau, cfg.policy_delay) == (5, 256, 0.96, 0.05, 2)
    assert cfg.updates_per_chunk == 2 and cfg.warmup_rounds == 50


# ------------------------------------------------------------------ init
def test_targets_start_as_copies(setup):
    _, _, fns = setup
    runner = fns["init"](jax.random.key(0))
    for a, b in zip(jax.tree.leaves(runner.train.actor), jax.tree.leaves(runner.train.actor_target)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(runner.train.critic), jax.tree.leaves(runner.train.critic_target)):
        np.testing.assert_array_equal(a, b)
    # critic input: every agent's [obs; action]: 2·(3+3) + 1·(2+3)
    assert runner.train.critic["w_in"].shape == (3, 2, 17, 8)


# ------------------------------------------------------ replay correctness
def test_replayed_chunk_reproduces_the_rollout_states(setup, warm):
    """Unrolling the actors and critics from a stored chunk's initial states
    over its stored inputs reproduces the states recorded while acting, and
    the chunk after an episode end starts from zero states."""
    cfg, trainer, _ = setup
    ctx = trainer.context
    collect = jax.jit(lambda r, k: td3_rollout.collect_chunk(ctx, r.train, r.hparams, r.rollout, k))
    runner = warm
    chunks = []
    for k in range(2):  # episode of 4 steps = 2 chunks: the second chunk ends the episode
        rollout, records, chunk = collect(runner, jax.random.key(10 + k))
        runner = runner.replace(rollout=rollout)
        chunks.append((records, chunk))
    for records, chunk in chunks:
        tm = lambda x: jnp.swapaxes(x, 0, 1)  # stored [E, T, ...] -> [T, E, ...]
        for team in ctx.teams:
            alive = tm(chunk.alive[team])
            _, carries = td3_rollout.unroll_actor(
                ctx.models[team],
                runner.train.actor[team],
                chunk.actor_carry[team],
                tm(chunk.obs[team]),
                alive,
                None,
                False,
            )
            for a, b in zip(jax.tree.leaves(carries), jax.tree.leaves(records.actor_carry_after[team])):
                np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
            for a, b in zip(
                jax.tree.leaves(chunk.actor_carry_next[team]), jax.tree.leaves(records.actor_carry_after[team])
            ):
                np.testing.assert_array_equal(a, b[0])
        x = critic_input(jax.tree.map(tm, chunk.obs), jax.tree.map(tm, chunk.actions), ctx.teams)  # [T, E, D]
        for p in range(ctx.num_agents):
            for k in range(2):
                params = jax.tree.map(lambda w: w[p, k], runner.train.critic)
                _, hs = critic_unroll_one(params, chunk.critic_carry[:, p, k], x)
                np.testing.assert_allclose(hs, records.critic_carry_after[:, :, p, k], rtol=1e-5, atol=1e-6)
    # the second chunk ended the episode, so the next rollout state is zeroed
    assert bool(jnp.all(chunks[1][0].truncated[-1]))
    assert float(jnp.abs(runner.rollout.policy_carry.critic).max()) == 0.0
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(runner.rollout.policy_carry.actor))
    # ... and the first chunk of an episode starts from zero states
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(chunks[0][1].actor_carry))


# ------------------------------------------------ targets by hand (indexing)
def test_critic_targets_match_a_per_agent_loop(setup, warm):
    cfg, trainer, _ = setup
    ctx = trainer.context
    runner = warm
    idx = jnp.array([[0, 1, 2, 3], [4, 5, 6, 7], [1, 3, 5, 7]])  # [N, B]
    items = replay_gather(runner.buffer, idx)
    batch = td3_update.make_batch(ctx, items, jnp.ones(idx.shape))
    key = jax.random.key(5)
    y = jax.jit(lambda b: td3_update.critic_targets(ctx, runner.train, runner.hparams, b, key))(batch)
    next_actions = td3_update.target_actions(ctx, runner.train, runner.hparams, batch, key)
    gamma = float(runner.hparams.gamma)
    teams = ctx.teams
    for p in range(ctx.num_agents):
        team = "red" if p < 2 else "blue"
        local = p if p < 2 else p - 2
        item = jax.tree.map(lambda x: x[p], items)
        x = critic_input(
            {t: _next_obs_by_hand(item.obs[t], item.final_obs[t]) for t in teams},
            {t: next_actions[t][:, p] for t in teams},
            teams,
        )
        qs = []
        for k in range(2):
            params = jax.tree.map(lambda w: w[p, k], runner.train.critic_target)
            q, _ = critic_unroll_one(params, item.critic_carry_next[:, p, k], x)
            qs.append(q)
        r = jnp.swapaxes(item.rewards[team][:, :, local], 0, 1)
        expected = r + gamma * jnp.minimum(*qs)  # time limit only: always bootstrap
        np.testing.assert_allclose(y[p], expected, rtol=1e-5, atol=1e-6)


def _next_obs_by_hand(obs, final):
    """[B, T, ...] -> [T, B, ...] next observations for chunks without early ends."""
    nxt = jnp.concatenate([obs[:, 1:], final[:, None]], axis=1)
    return jnp.swapaxes(nxt, 0, 1)


# ------------------------------------------------ updates, delay, resume
def test_segments_count_updates_and_delay_the_actor(setup, warm, tmp_path):
    cfg, trainer, fns = setup
    state, metrics = fns["segment"](jax.tree.map(jnp.copy, warm))
    per_segment = cfg.segment_chunks * cfg.updates_per_chunk
    assert int(state.train.updates) == per_segment
    assert int(state.train.actor_updates) == per_segment // cfg.policy_delay
    assert int(metrics["env_steps"]) == (cfg.warmup_rounds + cfg.segment_chunks) * cfg.steps_per_round
    assert np.isfinite(float(metrics["loss/critic"])) and np.isfinite(float(metrics["loss/actor"]))
    assert int(metrics["episodes"]) == cfg.num_envs  # 2 rounds × 2 steps = one 4-step episode per env
    # targets moved towards the online networks but not onto them
    diff = lambda a, b: max(float(jnp.abs(x - y).max()) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert diff(state.train.critic, state.train.critic_target) > 0
    assert diff(warm.train.critic_target, state.train.critic_target) > 0
    assert diff(warm.train.actor, state.train.actor) > 0


def test_a_frozen_team_keeps_its_actor_while_the_other_trains():
    trainer = make_trainer(tiny_config(frozen_teams=("blue",)))
    start = jax.jit(trainer.warmup)(jax.jit(trainer.init)(jax.random.key(0)))
    state, metrics = jax.jit(trainer.train_segment)(jax.tree.map(jnp.copy, start))
    same = lambda a, b: all(bool(jnp.array_equal(x, y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    for field in ("actor", "actor_target", "actor_opt"):
        assert same(getattr(start.train, field)["blue"], getattr(state.train, field)["blue"]), field
        assert not same(getattr(start.train, field)["red"], getattr(state.train, field)["red"]), field
    assert not same(start.train.critic, state.train.critic)  # every agent's critic still learns
    assert np.isfinite(float(metrics["loss/actor"]))


def test_killed_run_resumes_with_identical_metrics(setup, warm, tmp_path):
    cfg, trainer, fns = setup
    segments = 3
    full = run(fns["segment"], jax.tree.map(jnp.copy, warm), segments, progress=False)

    class Killed(Exception):
        pass

    def kill(segment, row, state):
        if segment == 2:
            raise Killed

    ck = Checkpointer(tmp_path / "ck")
    with pytest.raises(Killed):
        run(
            fns["segment"],
            jax.tree.map(jnp.copy, warm),
            segments,
            checkpointer=ck,
            config=cfg,
            progress=False,
            on_segment=kill,
        )
    start, state = resume(ck, fns["init"](jax.random.key(123)))
    assert start == 2
    rest = run(fns["segment"], state, segments, start_segment=start, checkpointer=ck, config=cfg, progress=False)
    assert rest.history == full.history[start:]
    _, _, saved_config = ck.restore_latest(warm)
    assert TD3Config.from_dict(saved_config) == cfg
    ck.close()


def test_nan_in_a_loss_stops_and_keeps_the_last_good_checkpoint(setup, warm, tmp_path):
    cfg, trainer, fns = setup
    ck = Checkpointer(tmp_path / "ck")
    good = run(fns["segment"], jax.tree.map(jnp.copy, warm), 1, checkpointer=ck, progress=False)
    # poison the traced critic learning rate: the next update overflows
    bad = good.runner_state.replace(hparams=good.runner_state.hparams.replace(critic_lr=jnp.float32(jnp.inf)))
    with pytest.raises(NonFiniteMetricError, match="loss"):
        run(fns["segment"], bad, 3, start_segment=1, checkpointer=ck, progress=False, finite_keys=("loss", "q/"))
    assert ck.latest_step() == 1
    step, restored, _ = ck.restore_latest(warm)
    assert step == 1 and np.isfinite(np.asarray(restored.train.critic["w_in"])).all()
    ck.close()


def test_evaluation_is_deterministic_and_reports_team_metrics(setup, warm):
    cfg, trainer, _ = setup
    ev = jax.jit(trainer.evaluate)
    a = ev(warm.train.actor, jax.random.key(1))
    b = ev(warm.train.actor, jax.random.key(1))
    assert set(a) == {"return/red", "return/blue", "benchmark/red/err", "benchmark/blue/err"}
    assert all(float(a[k]) == float(b[k]) for k in a)
    # team return sums the team's agents; the benchmark is the per-agent mean
    np.testing.assert_allclose(-float(a["return/red"]) / 2, float(a["benchmark/red/err"]), rtol=1e-5)


# ----------------------------------------------------------- slow checks
@pytest.mark.slow
def test_vmapped_train_equals_single_runs():
    cfg = tiny_config(total_env_steps=4 * 2 * (2 + 2))
    train = make_trainer(cfg).train
    keys = jax.random.split(jax.random.key(0), 2)
    _, batched = jax.jit(jax.vmap(train))(keys)
    single = jax.jit(train)
    for i in range(2):
        _, m = single(keys[i])
        for k in m:
            np.testing.assert_allclose(batched[k][i], m[k], rtol=1e-5, atol=1e-6, err_msg=k)


# the continuous probe (~30 s) is slow; the discrete one keeps a learning run in the default suite
TRUNK = {"critic_arch": "shared_trunk", "shared_batch": True}


@pytest.mark.parametrize(
    "mode,changes,before_max,after_min",
    [
        ("discrete", {}, -1.0, -0.3),
        # the shared trunk's run (~25 s) is slow too; its equations, gradients and update run by default
        pytest.param("discrete", TRUNK, -1.0, -0.3, marks=pytest.mark.slow),
        pytest.param("continuous", {}, -0.5, -0.1, marks=pytest.mark.slow),
    ],
)
def test_probe_learning_in_both_action_modes(mode, changes, before_max, after_min):
    """Both action modes learn the probe bandit (optimum: return 0) in 400
    updates, and so does the shared-trunk critic on a shared batch. Measured
    (seed 0): discrete −1.086 → −0.145 (−1.221 → −0.151 when this test was
    written), with the shared trunk −1.086 → −0.186 (per-agent batches:
    −0.169); continuous −0.637 → −0.017 (−0.852 → −0.011 when this test was
    written; the untrained policy's return has since moved, the learning has
    not). At the default learning rates (1e-3) and 8 critic units neither
    mode moves in this budget (the critic's readout must first travel to
    Q ≈ −2 at Adam's ~lr per step), which is why an earlier version of this
    test recorded the continuous mode as not learning."""
    cfg = tiny_config(
        action_mode=mode,
        num_envs=16,
        batch_size=32,
        learning_starts=32,
        buffer_capacity=256,
        critic_units=32,
        critic_lr=1e-2,
        actor_lr=3e-3,
        total_env_steps=16 * 2 * (2 + 200 * 2),
        **changes,
    )
    trainer = make_trainer(cfg)
    runner = jax.jit(trainer.init)(jax.random.key(0))
    ev = jax.jit(trainer.evaluate)
    before = float(ev(runner.train.actor, jax.random.key(9))["return/red"])
    runner, _ = jax.jit(trainer.train)(jax.random.key(0))
    after = float(ev(runner.train.actor, jax.random.key(9))["return/red"])
    assert before < before_max and after > after_min, (before, after)


@pytest.mark.slow
def test_run_entry_writes_logs_checkpoints_and_resumes(tmp_path):
    from sarnet_jax.rundir import load_config
    from sarnet_jax.runs import run as td3_run

    cfg = tiny_config()
    first = td3_run(cfg, tmp_path, checkpoint_every=2, eval_every=2, progress=False)
    assert first.segments_done == cfg.num_segments
    assert load_config(tmp_path) == cfg
    assert (tmp_path / "metrics.csv").read_text().count("\n") == cfg.num_segments + 1
    assert (tmp_path / "eval.csv").read_text().count("\n") == cfg.num_segments // 2 + 1
    # the probe has no benchmark: its curves are the returns and losses, all of them logged
    from sarnet_jax.algos.td3.spec import SPEC

    assert set(SPEC.curve_keys(cfg)) <= set(first.history[-1])
    again = td3_run(cfg, tmp_path, progress=False)  # everything done: resumes at the end
    assert again.history == [] and again.segments_done == cfg.num_segments
    with pytest.raises(ConfigError, match="different config"):
        td3_run(cfg.replace(gamma=0.9), tmp_path, progress=False)
    # a longer total_env_steps goes on from the last checkpoint (no second warm-up)
    longer = cfg.replace(total_env_steps=cfg.total_env_steps + 2 * cfg.segment_chunks * cfg.steps_per_round)
    assert longer.num_segments == cfg.num_segments + 2
    more = td3_run(longer, tmp_path, progress=False)
    assert [r["segment"] for r in more.history] == [cfg.num_segments + 1, cfg.num_segments + 2]
    assert more.history[0]["env_steps"] == first.history[-1]["env_steps"] + cfg.segment_chunks * cfg.steps_per_round
    assert load_config(tmp_path) == longer


def test_the_segment_program_does_not_read_the_run_length():
    """``runs.train`` extends a run by its length field alone, which is exact
    only while nothing but ``num_segments`` reads ``total_env_steps``: the
    traced init, warm-up and segment are the same program at two lengths."""
    from sarnet_jax.algos.td3.spec import SPEC

    short, long = tiny_config(), tiny_config(total_env_steps=tiny_config().total_env_steps * 3)
    assert SPEC.length_field == "total_env_steps" and long.num_segments > short.num_segments
    key = jax.random.key(0)

    def programs(cfg):
        t = make_trainer(cfg)
        state = jax.eval_shape(t.init, key)
        return [str(jax.make_jaxpr(t.init)(key)), str(jax.make_jaxpr(t.train_segment)(state))]

    assert programs(short) == programs(long)
