"""Replay of the original SARNet MPE traces (tests/fixtures/mpe_*.json.gz).

For every SARNet scenario and every recorded episode: inject the recorded
initial state, check the initial observation, then

- teacher forcing: inject the recorded state before *every* step, feed the
  recorded actions and compare positions, velocities, observations, rewards and
  benchmark info at ``ATOL = 1e-5`` (float32 against the float64 original; the
  measured error is ~1e-6, contact stiffness amplifies position rounding about
  10x into velocity);
- free running: roll out all recorded actions from the initial state without
  re-injection and compare positions at a looser, per-scenario tolerance
  (float32 trajectories drift, fastest in the dense contact-heavy worlds).

Discrete outputs (collision counts, occupancy, captures, success flags,
neighbour choice/order) must match exactly, except at steps whose float64
decision margin is below ``NEAR_TIE`` (FORMAT.md §4): there a float32 flip is
tolerated, and such steps must stay rare.
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mpe_fixture_utils import NEAR_TIE, decision_margins, episode_arrays, load, mpe_state

import envs

ATOL = 1e-5

# fixture -> (registered name, kwargs, thresholds for the near-tie analysis, free-run atol)
CASES = {
    "mpe_simple_spread_3": ("cooperative_navigation", dict(num_agents=3), 1e-4),
    "mpe_simple_spread_6": ("cooperative_navigation", dict(num_agents=6), 1e-4),
    "mpe_simple_spread_6_paper": ("cooperative_navigation", dict(num_agents=6), 1e-4),
    "mpe_simple_spread_6_state_injection": ("cooperative_navigation", dict(num_agents=6), 1e-4),
    "mpe_simple_spread_10": ("cooperative_navigation", dict(num_agents=10), 1e-4),
    "mpe_simple_spread_10_paper": ("cooperative_navigation", dict(num_agents=10), 1e-4),
    "mpe_simple_spread_20": ("cooperative_navigation", dict(num_agents=20), 1e-3),
    "mpe_simple_tag_3": ("predator_prey", dict(num_predators=3, num_prey=1), 1e-4),
    "mpe_simple_tag_6": ("predator_prey", dict(num_predators=6, num_prey=2), 1e-4),
    "mpe_simple_tag_12": ("predator_prey", dict(num_predators=12, num_prey=4), 1e-3),
    "mpe_simple_tag_15": ("predator_prey", dict(num_predators=15, num_prey=5), 1e-3),
    "mpe_simple_adversary_4": ("physical_deception", dict(num_agents=4, num_adversaries=1), 1e-4),
    "mpe_simple_adversary_6": ("physical_deception", dict(num_agents=4, num_adversaries=2), 1e-4),
    "mpe_simple_adversary_12": ("physical_deception", dict(num_agents=12, num_adversaries=4), 1e-4),
}


@lru_cache(maxsize=None)
def _compiled(fixture: str):
    """The env of ``fixture`` and one jitted replay function, shared by its episodes.

    ``replay(params, states, actions, init)`` returns the teacher-forced outputs
    of ``vmap(step_env)`` over the recorded pre-step ``states`` and the
    free-running positions ``[T, E, 2]`` from ``init``, plus ``observe(init)``."""
    name, kwargs, _ = CASES[fixture]
    env, _ = envs.make(name, **kwargs)
    key = jax.random.key(0)

    def free_step(params, s, a):
        s = env.step_env(key, s, a, params)[1]
        return s, s.p_pos

    @jax.jit
    def replay(params, states, actions, init):
        forced = jax.vmap(env.step_env, in_axes=(None, 0, 0, None))(key, states, actions, params)
        _, traj = jax.lax.scan(lambda s, a: free_step(params, s, a), init, actions)
        return forced, traj, env.observe(init, params)

    return env, replay


def _params(fixture: str, env, ep: dict):
    if CASES[fixture][0] == "cooperative_navigation":
        # each episode says which scenario version (reward threshold) recorded it
        return env.make_params(occupancy="paper" if ep["scenario_version"] == "paper" else "head")
    return env.default_params


def _thresholds(name: str, params) -> list[float]:
    if name == "cooperative_navigation":
        return [float(params.occupancy_dist), float(params.benchmark_occupied_dist)]
    if name == "physical_deception":
        return [float(np.sqrt(params.success_sq_dist))]
    return []


def _expected_benchmark(name: str, team: str, bench_i: list[dict], ep_arr, i: int, ep: dict):
    """The original's benchmark record of agent ``i`` as our keys -> ``[T]`` arrays."""
    col = np.array([b["collisions"][0] for b in bench_i], np.float64)
    if name == "cooperative_navigation":
        rew = np.array([b["rew"][0] for b in bench_i], np.float64)
        # the original CN3 benchmark writes min_dists = 0 (bug); r_b = -m - c holds everywhere
        return {
            "reward": rew,
            "collisions": col,
            "min_dist": -rew - col,
            "occupied": np.array([b["occ_land"][0] for b in bench_i], np.float64),
        }
    if name == "predator_prey":
        return {"captures": col}
    n = ep["num_agents"]
    g = ep_arr["pos"][1:, n + ep["goal_index"]]
    dist = np.sqrt(np.sum(np.square(ep_arr["pos"][1:, i] - g), axis=-1))
    return {"success": col, "goal_dist": dist}


def _mismatch(got, want) -> np.ndarray:
    """``bool[T]``: step ``t`` differs by more than ``ATOL`` anywhere."""
    err = np.abs(np.asarray(got, np.float64) - want) > ATOL
    return err.reshape(err.shape[0], -1).any(axis=-1)


@pytest.mark.parametrize("fixture", sorted(CASES))
def test_replay_original_trace(fixture):
    data = load(fixture)
    for ep in data["episodes"]:
        env, replay = _compiled(fixture)
        params = _params(fixture, env, ep)
        name = CASES[fixture][0]
        arr = episode_arrays(ep)
        n_steps = len(ep["steps"])
        goal = ep["goal_index"] or 0
        assert ep["num_agents"] == env.total_agents and ep["num_landmarks"] == env.n_landmarks
        np.testing.assert_allclose(
            np.asarray(params.size),
            [a["size"] for a in ep["agents"]] + [lm["size"] for lm in ep["landmarks"]],
            rtol=1e-6,
        )
        if name == "cooperative_navigation":
            assert params.occupancy_dist == pytest.approx(ep["scenario_params"]["occ_land_dist"], abs=1e-12)
        states = mpe_state(arr["pos"][:-1], arr["vel"][:-1], np.arange(n_steps), np.full(n_steps, goal))
        actions = {t: jnp.asarray(arr["actions"][:, sl], jnp.float32) for t, sl in env.team_slices.items()}
        init = mpe_state(arr["pos"][0], arr["vel"][0], 0, goal)
        (obs, nxt, rew, term, trunc, info), traj, obs0 = replay(params, states, actions, init)

        # ------------------------------------------------ initial observation
        for team, sl in env.team_slices.items():
            assert env.observation_space(team).shape == (ep["agents"][sl.start]["obs_dim"],)
            want = np.stack(arr["initial_obs"][sl])
            np.testing.assert_allclose(np.asarray(obs0[team]), want, atol=ATOL, err_msg=f"{fixture} initial obs {team}")

        # ------------------------------------------------ teacher forcing
        np.testing.assert_allclose(np.asarray(nxt.p_pos), arr["pos"][1:], atol=ATOL, err_msg=f"{fixture} p_pos")
        np.testing.assert_allclose(np.asarray(nxt.p_vel), arr["vel"][1:], atol=ATOL, err_msg=f"{fixture} p_vel")
        assert not np.any(np.asarray(term)) and not np.any(np.asarray(trunc))

        # discrete outputs may flip only at near-tie steps: collect per-step mismatches
        tie = decision_margins(ep, _thresholds(name, params))[1:] < NEAR_TIE  # post-step states
        bad = np.zeros(n_steps, bool)
        for team, sl in env.team_slices.items():
            want_obs = np.stack(arr["obs"][sl], axis=1)  # [T, n_team, d]
            bad |= _mismatch(obs[team], want_obs)
            bad |= _mismatch(rew[team], arr["rewards"][:, sl])
            for j, i in enumerate(range(sl.start, sl.stop)):
                for key, want in _expected_benchmark(name, team, arr["bench"][i], arr, i, ep).items():
                    bad |= _mismatch(np.asarray(info["benchmark"][team][key])[:, j], want)
        assert not np.any(bad & ~tie), f"{fixture}: mismatches at steps {np.flatnonzero(bad & ~tie)} without a near-tie"
        assert bad.sum() <= max(1, n_steps // 10), f"{fixture}: {bad.sum()} near-tie flips in {n_steps} steps"

        # ------------------------------------------------ free running
        np.testing.assert_allclose(
            np.asarray(traj), arr["pos"][1:], atol=CASES[fixture][2], err_msg=f"{fixture} free-running p_pos"
        )


def test_paper_and_head_thresholds_differ_exactly_where_recorded():
    """The state-injection file runs the same trajectory under both reward
    versions: rewards differ exactly where the nearest landmark is in
    [r_a - r_l, r_a + r_l) = [0.1, 0.2), and ours reproduce that split."""
    data = load("mpe_simple_spread_6_state_injection")
    got = {}
    for ep in data["episodes"]:
        env, replay = _compiled("mpe_simple_spread_6_state_injection")
        params = _params("mpe_simple_spread_6_state_injection", env, ep)
        arr = episode_arrays(ep)
        n = len(ep["steps"])
        states = mpe_state(arr["pos"][:-1], arr["vel"][:-1], np.arange(n), np.zeros(n))
        init = mpe_state(arr["pos"][0], arr["vel"][0], 0, 0)
        forced, _, _ = replay(params, states, {"agents": jnp.asarray(arr["actions"], jnp.float32)}, init)
        got[ep["scenario_version"]] = (np.asarray(forced[2]["agents"]), arr["rewards"])
    (ours_h, rec_h), (ours_p, rec_p) = got["head"], got["paper"]
    differ = ~np.isclose(rec_h, rec_p)
    assert differ.sum() == 15
    np.testing.assert_array_equal(~np.isclose(ours_h, ours_p, atol=1e-5), differ)
