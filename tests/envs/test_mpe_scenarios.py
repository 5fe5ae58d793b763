"""Particle-environment specifics: reset distributions, hand-computed rewards and
benchmark info, the observation-quirk switch, physics orders, bad sizes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.mpe import MPEState, core

N_RESETS = 2000


def _state(pos, vel=None, goal=0, step=0) -> MPEState:
    pos = jnp.asarray(pos, jnp.float32)
    vel = jnp.zeros_like(pos) if vel is None else jnp.asarray(vel, jnp.float32)
    return MPEState(step=jnp.int32(step), p_pos=pos, p_vel=vel, goal=jnp.int32(goal))


@pytest.mark.parametrize(
    "name,kwargs,landmark_bound",
    [
        ("cooperative_navigation", dict(num_agents=6), 1.0),
        ("predator_prey", dict(num_predators=6, num_prey=2), 0.9),
        ("physical_deception", dict(num_agents=4, num_adversaries=2), 1.0),
        ("simple_adversary", dict(N=3), 1.0),
    ],
)
def test_reset_distribution(name, kwargs, landmark_bound):
    env, params = envs.make(name, **kwargs)
    keys = jax.random.split(jax.random.key(0), N_RESETS)
    _, s = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    pos, vel = np.asarray(s.p_pos), np.asarray(s.p_vel)
    assert np.all(vel == 0) and np.all(np.asarray(s.step) == 0)
    n = env.total_agents
    for block, bound in ((pos[:, :n], 1.0), (pos[:, n:], landmark_bound)):
        assert np.all(np.abs(block) <= bound)
        assert np.abs(block).max() > 0.99 * bound  # the whole range is used
        assert np.all(np.abs(block.mean(axis=0)) < 0.06)  # per entity and axis ~U(-b, b)
        np.testing.assert_allclose(block.reshape(-1, 2).std(axis=0), bound / np.sqrt(3), rtol=0.03)
    # different entities are drawn independently
    assert abs(np.corrcoef(pos[:, 0, 0], pos[:, 1, 0])[0, 1]) < 0.1
    goal = np.asarray(s.goal)
    if env.has_goal:
        counts = np.bincount(goal, minlength=env.n_landmarks)
        assert len(counts) == env.n_landmarks
        expected = N_RESETS / env.n_landmarks
        chi2 = np.sum((counts - expected) ** 2 / expected)
        assert chi2 < 20.0, counts  # ~p=0.0002 for 3 dof
    else:
        assert np.all(goal == 0)


def test_cooperative_navigation_rewards_and_benchmark_by_hand():
    env, params = envs.make("cooperative_navigation", num_agents=3, occupancy="paper")
    r = 0.15  # agent radius; landmark radius 0.05 -> paper threshold 0.2, head 0.1
    pos = [
        [0.0, 0.0],
        [0.25, 0.0],
        [-0.9, -0.9],  # agents 0 and 1 overlap (0.25 < 0.3)
        [0.0, 0.15],
        [0.9, 0.9],
        [-0.9, -0.75],
    ]  # landmarks
    rew, bench = jax.jit(env.rewards_and_benchmark)(_state(pos), params)
    d0, d1, d2 = 0.15, np.hypot(0.25, 0.15), 0.15
    m = np.array([d0, d1, d2])
    c = np.array([1.0, 1.0, 0.0])
    not_on = (m >= r + 0.05).astype(float)
    np.testing.assert_allclose(rew["agents"], -m - not_on - c, atol=1e-6)
    b = bench["agents"]
    np.testing.assert_allclose(b["reward"], -m - c, atol=1e-6)
    np.testing.assert_array_equal(b["collisions"], c)
    np.testing.assert_allclose(b["min_dist"], m, atol=1e-6)
    np.testing.assert_array_equal(b["occupied"], (m < 0.1).astype(float))
    head = env.make_params(occupancy="head")
    rew_h, _ = jax.jit(env.rewards_and_benchmark)(_state(pos), head)
    np.testing.assert_allclose(rew_h["agents"], -m - 1.0 - c, atol=1e-6)  # all >= 0.1


@pytest.mark.parametrize("n,paper,head", [(3, 0.2, 0.1), (6, 0.2, 0.1), (10, 0.12, 0.06), (20, 0.06, 0.03)])
def test_occupancy_thresholds(n, paper, head):
    env, p = envs.make("cooperative_navigation", num_agents=n)
    assert p.occupancy_dist == pytest.approx(paper)
    assert env.make_params(occupancy="head").occupancy_dist == pytest.approx(head)
    assert env.observation_space("agents").shape == ({3: 12, 6: 18, 10: 18, 20: 20}[n],)


def test_predator_prey_rewards_shared_and_individual():
    # two predators touch the prey; the prey sits in the boundary band
    pos_31 = [
        [0.9, 0.0],
        [1.0, 0.1],
        [-0.5, -0.5],
        [0.95, 0.05],  # 3 predators, 1 prey
        [0.0, 0.5],
        [0.5, -0.5],
    ]  # 2 obstacles
    env, params = envs.make("predator_prey", num_predators=3, num_prey=1)
    rew, bench = jax.jit(env.rewards_and_benchmark)(_state(pos_31), params)
    np.testing.assert_array_equal(bench["predators"]["captures"], [1.0, 1.0, 0.0])
    np.testing.assert_allclose(rew["predators"], [20.0, 20.0, 20.0])  # shared in the 3-vs-1 task
    pen = (0.95 - 0.9) * 10.0
    np.testing.assert_allclose(rew["prey"], [-20.0 - pen], atol=1e-5)
    np.testing.assert_array_equal(bench["prey"]["captures"], [0.0])
    # individual capture reward in the larger tasks
    env6, p6 = envs.make("predator_prey", num_predators=6, num_prey=2)
    pos = np.zeros((10, 2))
    pos[:6, 0] = np.arange(6) * 0.5 - 1.2
    pos[6] = pos[0] + [0.05, 0.0]  # prey 0 touches predator 0
    pos[7] = [1.2, 1.2]  # prey 1 outside the arena: exp penalty capped at 10 per axis
    pos[8:] = [[0.0, -0.8], [0.4, 0.8]]
    rew6, b6 = jax.jit(env6.rewards_and_benchmark)(_state(pos), p6)
    np.testing.assert_array_equal(b6["predators"]["captures"], [1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(rew6["predators"], [10, 0, 0, 0, 0, 0])
    pen0 = (1.2 - 0.9) * 0 + min(np.exp(2 * 1.15 - 2), 10)  # prey 0 at x = -1.15
    np.testing.assert_allclose(rew6["prey"], [-10 - pen0, -2 * min(np.exp(2 * 1.2 - 2), 10)], rtol=1e-5)


def test_predator_prey_distance_shaping_adds_the_nearest_prey_distance_to_the_predators_only():
    rng = np.random.default_rng(0)
    for (p, q), shared in (((6, 2), False), ((3, 1), True)):
        env, p0 = envs.make("predator_prey", num_predators=p, num_prey=q)
        _, pw = envs.make("predator_prey", num_predators=p, num_prey=q, distance_shaping=np.float32(0.25))
        assert p0.distance_shaping == 0.0 and pw.distance_shaping == 0.25
        pos = rng.uniform(-1.0, 1.0, size=(p + q + env.n_landmarks, 2))
        pos[p] = pos[0] + [0.05, 0.0]  # a capture, so the capture reward is in the sum too
        d = np.linalg.norm(pos[:p, None] - pos[None, p : p + q], axis=-1).min(axis=1)  # [predator]
        shaping = np.full(p, d.sum()) if shared else d  # the team sum under the shared reward
        rew0, bench0 = jax.jit(env.rewards_and_benchmark)(_state(pos.tolist()), p0)
        rew, bench = jax.jit(env.rewards_and_benchmark)(_state(pos.tolist()), pw)
        assert float(np.sum(bench0["predators"]["captures"])) >= 1.0
        np.testing.assert_allclose(rew["predators"], rew0["predators"] - 0.25 * shaping, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(rew["prey"], rew0["prey"])  # the prey's reward is the original
        jax.tree.map(np.testing.assert_array_equal, bench, bench0)  # the benchmark never changes
    for bad in (-0.1, float("nan"), float("inf"), True, "0.1"):
        with pytest.raises(ValueError, match="distance_shaping must be a finite number >= 0"):
            envs.make("predator_prey", num_predators=6, num_prey=2, distance_shaping=bad)


def test_predator_prey_observation_quirk_switch():
    """A predator observer with 3 "adv" slots and 1 "good" slot: the original
    if/elif puts the 4th-nearest predator into the "good" slot, the corrected
    reading puts the nearest prey there."""
    pos = np.zeros((10, 2))
    pos[:6, 0] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]  # predators in a row
    pos[6:8] = [[0.0, 0.9], [0.0, -0.95]]  # prey, farther than every predator
    pos[8:] = [[-0.8, 0.0], [0.8, 0.8]]
    vel = np.zeros_like(pos)
    vel[4] = [0.3, -0.2]
    vel[6] = [0.7, 0.1]
    st = _state(pos, vel)
    env, params = envs.make("predator_prey", num_predators=6, num_prey=2)
    obs = np.asarray(jax.jit(env.observe)(st, params)["predators"][0])
    # layout: v(2) p(2) landmark(2) adv(3x2) good(2) good_vel(2)
    np.testing.assert_allclose(obs[6:12], [0.1, 0, 0.2, 0, 0.3, 0], atol=1e-6)  # distance order
    np.testing.assert_allclose(obs[12:16], [0.4, 0.0, 0.3, -0.2], atol=1e-6)  # predator 4 in "good"
    env_c, _ = envs.make("predator_prey", num_predators=6, num_prey=2, original_obs=False)
    obs_c = np.asarray(jax.jit(env_c.observe)(st, params)["predators"][0])
    np.testing.assert_allclose(obs_c[:12], obs[:12], atol=1e-6)
    np.testing.assert_allclose(obs_c[12:16], [0.0, 0.9, 0.7, 0.1], atol=1e-6)  # nearest prey
    # the prey observer with the corrected reading: one other prey for one "good" slot
    obs_prey = np.asarray(jax.jit(env_c.observe)(st, params)["prey"][0])
    np.testing.assert_allclose(obs_prey[12:14], [0.0, -1.85], atol=1e-6)


def test_physical_deception_rewards_and_benchmark_by_hand():
    env, params = envs.make("physical_deception", num_agents=4, num_adversaries=1)
    lm = [[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]]
    agents = [[0.5, 0.4], [0.0, 0.0], [-0.5, 0.5], [0.9, 0.9], [0.5, 0.0]]
    st = _state(agents + lm, goal=0)
    rew, bench = jax.jit(env.rewards_and_benchmark)(st, params)
    d = np.linalg.norm(np.array(agents) - np.array(lm[0]), axis=-1)
    np.testing.assert_allclose(rew["agents"], np.full(4, -d[:4].min() + d[4]), atol=1e-6)
    np.testing.assert_allclose(rew["adversaries"], [-(d[4] ** 2)], atol=1e-6)
    np.testing.assert_allclose(bench["agents"]["goal_dist"], d[:4], atol=1e-6)
    np.testing.assert_array_equal(bench["agents"]["success"], (d[:4] ** 2 <= 0.6).astype(float))
    np.testing.assert_array_equal(bench["adversaries"]["success"], [1.0])
    obs = jax.jit(env.observe)(st, params)
    np.testing.assert_allclose(obs["agents"][0, :2], np.array(lm[0]) - agents[0], atol=1e-6)
    np.testing.assert_array_equal(obs["agents"][:, -2:], 0.0)  # the constant [0, 0]


def test_benchmark_info_structure():
    expected = {
        "cooperative_navigation": {"agents": {"reward", "collisions", "min_dist", "occupied"}},
        "predator_prey": {"predators": {"captures"}, "prey": {"captures"}},
        "physical_deception": {"agents": {"goal_dist", "success"}, "adversaries": {"goal_dist", "success"}},
    }
    for name, teams in expected.items():
        env, params = envs.make(name)
        _, s = jax.eval_shape(env.reset, jax.random.key(0), params)
        a = env.sample_actions(jax.random.key(1))
        info = jax.eval_shape(env.step, jax.random.key(0), s, a, params)[5]
        assert {t: set(v) for t, v in info["benchmark"].items()} == teams
        for team, quantities in info["benchmark"].items():
            for q in quantities.values():
                assert q.shape == (env.num_agents(team),) and q.dtype == jnp.float32


def test_integration_orders_and_speed_clamp():
    _, params = envs.make("predator_prey")  # predators: max speed 1.0
    p = jnp.zeros((1, 2))
    v = jnp.array([[0.4, 0.0]])
    f = jnp.array([[20.0, 0.0]])
    one = params.replace(mass=params.mass[:1], max_speed=jnp.array([jnp.inf]))
    po, vo = core.integrate(p, v, f, one, "openai")
    pz, vz = core.integrate(p, v, f, one, "pettingzoo")
    v_new = 0.4 * 0.75 + 20.0 * 0.1
    np.testing.assert_allclose(vo, [[v_new, 0.0]], rtol=1e-6)
    np.testing.assert_allclose(vz, vo)
    np.testing.assert_allclose(po, [[v_new * 0.1, 0.0]], rtol=1e-6)  # new velocity
    np.testing.assert_allclose(pz, [[0.4 * 0.1, 0.0]], rtol=1e-6)  # old velocity
    clamped = params.replace(mass=params.mass[:1], max_speed=jnp.array([1.0]))
    _, vc = core.integrate(p, v, jnp.array([[20.0, 20.0]]), clamped, "openai")
    np.testing.assert_allclose(np.linalg.norm(vc), 1.0, rtol=1e-6)
    with pytest.raises(ValueError, match="integration"):
        core.integrate(p, v, f, one, "euler")


def test_action_decoding_signs():
    a = jnp.array([[0.1, 0.7, 0.2, 0.0, 0.4]])
    accel = jnp.array([5.0])
    np.testing.assert_allclose(core.decode_actions(a, accel, "openai", False), [[2.5, -2.0]], rtol=1e-6)
    np.testing.assert_allclose(core.decode_actions(a, accel, "pettingzoo", False), [[-2.5, 2.0]], rtol=1e-6)
    idx = jnp.array([0, 1, 2, 3, 4])
    np.testing.assert_allclose(
        core.decode_actions(idx, jnp.full(5, 5.0), "openai", True),
        [[0, 0], [-5, 0], [5, 0], [0, -5], [0, 5]],
    )


def test_unsupported_sizes_and_options_are_rejected_clearly():
    with pytest.raises(ValueError, match=r"num_agents=7 is not one of the original sizes"):
        envs.make("cooperative_navigation", num_agents=7)
    env, _ = envs.make("cooperative_navigation", num_agents=7, num_landmarks_observed=3, num_agents_observed=2)
    assert env.observation_space("agents").shape == (4 + 6 + 4,)
    with pytest.raises(ValueError, match="num_agents_observed"):
        envs.make("cooperative_navigation", num_agents=3, num_agents_observed=3)
    with pytest.raises(ValueError, match="occupancy='final'"):
        envs.make("cooperative_navigation", occupancy="final")
    with pytest.raises(ValueError, match=r"\(num_predators, num_prey\)=\(4, 1\) is not supported"):
        envs.make("predator_prey", num_predators=4, num_prey=1)
    with pytest.raises(ValueError, match=r"\(num_agents, num_adversaries\)=\(5, 1\)"):
        envs.make("physical_deception", num_agents=5, num_adversaries=1)
    env, _ = envs.make("physical_deception", num_agents=12, num_adversaries=4)
    assert env.observation_space("agents").shape == (26,) and env.observation_space("adversaries").shape == (42,)
    with pytest.raises(ValueError, match="unknown team 'prey'"):
        env.num_agents("prey")


def test_cooperative_navigation_discrete_actions_are_the_original_discrete_input():
    """``discrete_actions=True``: the same world, index k moves as the original
    MPE's discrete input (1 −x, 2 +x, 3 −y, 4 +y), i.e. as the soft one-hot with
    the openai sign and the direction pairs swapped; obs/rewards/benchmark equal."""
    env_c, p = envs.make("cooperative_navigation", num_agents=3)
    env_d, p_d = envs.make("cooperative_navigation", num_agents=3, discrete_actions=True)
    assert env_d.action_space("agents").n == 5 and env_d.observation_space("agents") == env_c.observation_space(
        "agents"
    )
    obs_c, s_c = env_c.reset(jax.random.key(3), p)
    obs_d, s_d = env_d.reset(jax.random.key(3), p_d)
    np.testing.assert_array_equal(obs_c["agents"], obs_d["agents"])
    swap = jnp.array([0, 2, 1, 4, 3])  # index k -> the soft vector that pushes the same way
    step_c, step_d = jax.jit(env_c.step), jax.jit(env_d.step)
    for t, k in enumerate(jax.random.split(jax.random.key(4), 12)):
        idx = jax.random.randint(k, (3,), 0, 5)
        out_c = step_c(k, s_c, {"agents": jax.nn.one_hot(swap[idx], 5)}, p)
        out_d = step_d(k, s_d, {"agents": idx}, p_d)
        jax.tree.map(np.testing.assert_array_equal, out_c[:3], out_d[:3])
        jax.tree.map(np.testing.assert_array_equal, out_c[5]["benchmark"], out_d[5]["benchmark"])
        s_c, s_d = out_c[1], out_d[1]
    with pytest.raises(ValueError, match="discrete_actions must be a bool"):
        envs.make("cooperative_navigation", num_agents=3, discrete_actions=1)


def test_cooperative_navigation_occupancy_penalty_weights_only_the_training_reward():
    env, p1 = envs.make("cooperative_navigation", num_agents=3)
    _, p0 = envs.make("cooperative_navigation", num_agents=3, occupancy_penalty=0.0)
    _, ph = envs.make("cooperative_navigation", num_agents=3, occupancy_penalty=np.float32(0.5))
    assert p1.occupancy_penalty == 1.0 and ph.occupancy_penalty == 0.5
    # agent 0 on a landmark and touching agent 1 (off its landmark); agent 2 alone, off
    pos = [[0.0, 0.0], [0.25, 0.0], [-0.9, -0.9], [0.0, 0.15], [0.9, 0.9], [-0.9, -0.6]]
    m = np.array([0.15, np.hypot(0.25, 0.15), 0.3])
    c = np.array([1.0, 1.0, 0.0])
    off = (m >= 0.2).astype(float)
    for params, w in ((p1, 1.0), (p0, 0.0), (ph, 0.5)):
        rew, bench = jax.jit(env.rewards_and_benchmark)(_state(pos), params)
        np.testing.assert_allclose(rew["agents"], -m - w * off - c, atol=1e-6)
        np.testing.assert_allclose(bench["agents"]["reward"], -m - c, atol=1e-6)  # the benchmark never changes
    for bad in (-1.0, float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match="occupancy_penalty must be a finite number >= 0"):
            envs.make("cooperative_navigation", num_agents=3, occupancy_penalty=bad)


def test_cooperative_navigation_coverage_weight_adds_the_shared_coverage_term():
    env, p0 = envs.make("cooperative_navigation", num_agents=3, occupancy_penalty=0.0)
    _, pc = envs.make("cooperative_navigation", num_agents=3, occupancy_penalty=0.0, coverage_weight=np.float64(2.0))
    assert p0.coverage_weight == 0.0 and pc.coverage_weight == 2.0
    # agents 0 and 1 around landmark 0, landmark 1 far from everyone, agent 2 near landmark 2
    pos = np.array([[0.0, 0.0], [0.25, 0.0], [-0.9, -0.9], [0.0, 0.15], [0.9, 0.9], [-0.9, -0.6]])
    d = np.linalg.norm(pos[:3, None] - pos[None, 3:], axis=-1)  # [agent, landmark]
    coverage = d.min(axis=0).mean()  # (0.15 + |(0.65, 0.9)| + 0.3) / 3
    assert np.isclose(coverage, (0.15 + np.hypot(0.65, 0.9) + 0.3) / 3)
    rew0, bench0 = jax.jit(env.rewards_and_benchmark)(_state(pos.tolist()), p0)
    rewc, benchc = jax.jit(env.rewards_and_benchmark)(_state(pos.tolist()), pc)
    np.testing.assert_allclose(rewc["agents"], rew0["agents"] - 2.0 * coverage, atol=1e-6)  # the same for every agent
    jax.tree.map(np.testing.assert_array_equal, benchc, bench0)  # the benchmark never changes
    for bad in (-0.5, float("nan"), float("inf"), False, None):
        with pytest.raises(ValueError, match="coverage_weight must be a finite number >= 0"):
            envs.make("cooperative_navigation", num_agents=3, coverage_weight=bad)
