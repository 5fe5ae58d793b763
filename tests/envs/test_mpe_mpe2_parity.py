"""Parity of the mpe2-compatible scenarios with Farama's mpe2 (the reference).

For spread, tag and adversary, with discrete and continuous actions, and two
episodes each (mpe2 resets, its random actions drive both implementations):

- one step from the injected state (teacher forcing: our state is re-synced
  to mpe2's world before every step): observations, rewards and the next
  positions/velocities at ``atol 1e-5``;
- open loop: our environment rolls the whole 25-step action sequence from the
  shared initial state without re-syncing; positions, velocities and
  observations must stay within ``OPEN_LOOP_ATOL`` of mpe2;
- episode length: mpe2 truncates after ``max_cycles`` steps and so do we.

(JaxMARL's version of this test compares the post-step state behind a
condition that is never true; here every comparison runs.)
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mpe_fixture_utils import mpe_state

import envs

pytest.importorskip("mpe2")
from mpe2 import simple_adversary_v3, simple_spread_v3, simple_tag_v3  # noqa: E402

ATOL = 1e-5
OPEN_LOOP_ATOL = 5e-5
STEPS = 25

MODULES = {"simple_spread": simple_spread_v3, "simple_tag": simple_tag_v3, "simple_adversary": simple_adversary_v3}
CASES = [
    ("simple_spread", {}, False),
    ("simple_spread", {}, True),
    ("simple_tag", {}, False),
    ("simple_tag", {}, True),
    ("simple_adversary", {}, False),
    ("simple_adversary", {}, True),
    # non-default sizes (several prey, other local_ratio): slow, run with -m slow
    pytest.param("simple_tag", dict(num_good=2, num_adversaries=4, num_obstacles=3), False, marks=pytest.mark.slow),
    pytest.param("simple_spread", dict(N=5, local_ratio=0.25), True, marks=pytest.mark.slow),
]


@lru_cache(maxsize=None)
def _compiled(name: str, kwargs_items: tuple, continuous: bool):
    """Our env and one jitted function computing the teacher-forced steps and the open-loop rollout."""
    env, params = envs.make(name, continuous_actions=continuous, **dict(kwargs_items))
    key = jax.random.key(0)

    @jax.jit
    def run(states, actions, init):
        forced = jax.vmap(env.step_env, in_axes=(None, 0, 0, None))(key, states, actions, params)

        def body(s, a):
            obs, s, r, term, trunc, _ = env.step_env(key, s, a, params)
            return s, (obs, r, s.p_pos, s.p_vel, trunc)

        _, open_loop = jax.lax.scan(body, init, actions)
        return forced, open_loop

    return env, params, run


def _world_state(world) -> tuple[np.ndarray, np.ndarray, int]:
    pos = np.array([e.state.p_pos for e in world.entities], np.float64)
    vel = np.array([e.state.p_vel if e.movable else np.zeros(2) for e in world.entities], np.float64)
    goal = 0
    agent0 = world.agents[-1]
    if hasattr(agent0, "_goal_a") and agent0._goal_a is not None:
        goal = [i for i, lm in enumerate(world.landmarks) if lm is agent0.goal_a][0]
    return pos, vel, goal


def _record_episode(name, kwargs, continuous, seed):
    """Run one mpe2 episode with its own random actions; return the per-step
    pre-states, actions, and mpe2's outputs."""
    penv = MODULES[name].parallel_env(max_cycles=STEPS, continuous_actions=continuous, **kwargs)
    obs, _ = penv.reset(seed=seed)
    world = penv.unwrapped.world
    names = list(penv.agents)
    assert names == [a.name for a in world.agents]
    for i, a in enumerate(names):
        penv.action_space(a).seed(seed * 100 + i)
    rec = dict(pos=[], vel=[], goal=None, actions=[], obs=[], rewards=[], truncated=[])
    init_obs = obs
    for _ in range(STEPS):
        pos, vel, goal = _world_state(world)
        rec["pos"].append(pos)
        rec["vel"].append(vel)
        rec["goal"] = goal
        act = {a: penv.action_space(a).sample() for a in names}
        obs, rew, term, trunc, _ = penv.step(act)
        assert not any(term.values())
        rec["actions"].append([act[a] for a in names])
        rec["obs"].append([obs[a] for a in names])
        rec["rewards"].append([rew[a] for a in names])
        rec["truncated"].append(all(trunc.values()))
    pos, vel, _ = _world_state(world)
    rec["pos"].append(pos)
    rec["vel"].append(vel)
    rec["names"] = names
    rec["init_obs"] = init_obs
    assert penv.agents == []  # mpe2 ends the episode after max_cycles steps
    penv.close()
    return rec


@pytest.mark.parametrize("name,kwargs,continuous", CASES, ids=lambda x: str(x))
def test_parity_with_mpe2(name, kwargs, continuous):
    env, params, run = _compiled(name, tuple(sorted(kwargs.items())), continuous)
    for seed in (0, 1):
        rec = _record_episode(name, kwargs, continuous, seed)
        pos, vel = np.stack(rec["pos"]), np.stack(rec["vel"])
        acts = rec["actions"]
        actions = {}
        for team, sl in env.team_slices.items():
            a = np.array([row[sl] for row in acts])
            actions[team] = jnp.asarray(a, jnp.float32 if continuous else jnp.int32)
        states = mpe_state(pos[:-1], vel[:-1], np.arange(STEPS), np.full(STEPS, rec["goal"]))
        init = mpe_state(pos[0], vel[0], 0, rec["goal"])
        (obs, nxt, rew, _, trunc, _), (ol_obs, ol_rew, ol_pos, ol_vel, ol_trunc) = run(states, actions, init)

        # initial observation from the injected reset state
        obs0 = env.observe(init, params)
        for team, sl in env.team_slices.items():
            want0 = np.stack([rec["init_obs"][a] for a in rec["names"][sl]])
            np.testing.assert_allclose(np.asarray(obs0[team]), want0, atol=ATOL)

        # one step from the injected state
        np.testing.assert_allclose(np.asarray(nxt.p_pos), pos[1:], atol=ATOL, err_msg="next p_pos")
        np.testing.assert_allclose(np.asarray(nxt.p_vel), vel[1:], atol=ATOL, err_msg="next p_vel")
        for team, sl in env.team_slices.items():
            want_obs = np.array([row[sl] for row in rec["obs"]], np.float64)
            want_rew = np.array([row[sl] for row in rec["rewards"]], np.float64)
            np.testing.assert_allclose(np.asarray(obs[team]), want_obs, atol=ATOL, err_msg=f"obs {team}")
            np.testing.assert_allclose(np.asarray(rew[team]), want_rew, atol=ATOL, err_msg=f"rewards {team}")
            # open loop, no re-sync
            np.testing.assert_allclose(
                np.asarray(ol_obs[team]), want_obs, atol=OPEN_LOOP_ATOL, err_msg=f"open-loop obs {team}"
            )
            np.testing.assert_allclose(
                np.asarray(ol_rew[team]), want_rew, atol=OPEN_LOOP_ATOL, err_msg=f"open-loop rewards {team}"
            )
        np.testing.assert_allclose(np.asarray(ol_pos), pos[1:], atol=OPEN_LOOP_ATOL, err_msg="open-loop p_pos")
        np.testing.assert_allclose(np.asarray(ol_vel), vel[1:], atol=OPEN_LOOP_ATOL, err_msg="open-loop p_vel")
        # same episode length: truncation exactly on the last of max_cycles steps
        assert np.asarray(ol_trunc).tolist() == rec["truncated"] == [False] * (STEPS - 1) + [True]
        assert int(params.max_steps) == STEPS


def test_mpe2_kwargs_and_unsupported_options():
    env, params = envs.make("simple_spread", N=4, local_ratio=0.3, max_cycles=10, continuous_actions=True)
    assert env.num_agents("agents") == 4 and params.max_steps == 10 and params.local_ratio == pytest.approx(0.3)
    assert env.action_space("agents").shape == (5,)
    envs.make("simple_tag", render_mode=None, dynamic_rescaling=True, curriculum=False)
    with pytest.raises(ValueError, match="curriculum"):
        envs.make("simple_tag", curriculum=True)
    with pytest.raises(ValueError, match="num_agent_neighbors"):
        envs.make("simple_spread", num_agent_neighbors=2)
    with pytest.raises(TypeError, match="unexpected keyword argument 'num_agents'"):
        envs.make("simple_spread", num_agents=3)
    with pytest.raises(ValueError, match="local_ratio"):
        envs.make("simple_spread", local_ratio=1.5)
