"""Traffic junction: fixture replay (exact to IC3Net's environment), structure,
arrival sampling, curriculum and argument validation.

The fixtures (``tests/fixtures/tj_*.json.gz``) are traces recorded from the
original numpy environment; each episode is replayed from its initial state with
the recorded actions and arrivals, and every state field, observation, reward
and info entry must match (integers exactly, floats to 1e-5 / 1e-7).
"""

from __future__ import annotations

import functools
import gzip
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.traffic_junction import (
    Arrivals,
    TrafficJunction,
    TrafficJunctionParams,
    TrafficJunctionState,
    add_rate_schedule,
    make_traffic_junction,
)

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
TJ_FILES = sorted(p.name for p in FIXTURES.glob("tj_*.json.gz"))


def load_fixture(name: str) -> dict:
    with gzip.open(FIXTURES / name, "rt") as f:
        return json.load(f)


@functools.lru_cache(maxsize=None)
def env_for(difficulty: str, ncar: int, dim: int, vision: int) -> TrafficJunction:
    env, _ = make_traffic_junction(difficulty, num_cars=ncar, dim=dim, vision=vision)
    return env


@functools.lru_cache(maxsize=None)
def replay_fn(env: TrafficJunction):
    """Jitted scan of ``step_with_arrivals`` over a recorded episode."""

    def body(state, xs):
        actions, arrivals = xs
        obs, state, rew, term, trunc, info = env.step_with_arrivals(state, {"agents": actions}, arrivals)
        out = dict(state=state, obs=obs["agents"], rew=rew["agents"], term=term, trunc=trunc, **info)
        return state, out

    return jax.jit(lambda state, actions, arrivals: jax.lax.scan(body, state, (actions, arrivals)))


def state_from_fixture(s: dict, step: int, add_rate: float) -> TrafficJunctionState:
    """The fixture's integer state dict as a ``TrafficJunctionState``."""
    return TrafficJunctionState(
        step=jnp.asarray(step, jnp.int32),
        car_loc=jnp.asarray(s["car_loc"], jnp.int32),
        alive=jnp.asarray(s["alive_mask"], bool),
        wait=jnp.asarray(s["wait"], jnp.int32),
        route_id=jnp.asarray(s["route_id"], jnp.int32),
        route_pos=jnp.asarray(s["route_pos"], jnp.int32),
        last_act=jnp.asarray(s["last_act"], jnp.int32),
        has_failed=jnp.asarray(bool(s["has_failed"])),
        add_rate=jnp.asarray(add_rate, jnp.float32),
    )


def arrivals_from_fixture(steps: list[dict], n_entries: int) -> Arrivals:
    """Per-step recorded arrival lists as stacked ``Arrivals`` ``[T, n_entries]``."""
    added = np.zeros((len(steps), n_entries), bool)
    slot = np.full((len(steps), n_entries), -1, np.int32)
    route = np.full((len(steps), n_entries), -1, np.int32)
    for t, st in enumerate(steps):
        for a in st["arrivals"]:
            e = a["entry_index"]
            assert not added[t, e], "at most one arrival per entry per step"
            added[t, e], slot[t, e], route[t, e] = True, a["slot"], a["route_id"]
    return Arrivals(added=jnp.asarray(added), slot=jnp.asarray(slot), route=jnp.asarray(route))


def _env_of(static: dict) -> TrafficJunction:
    return env_for(static["difficulty"], static["ncar"], static["dim_arg"], static["vision"])


# --------------------------------------------------------------------------- #
# Static structure against the fixtures
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("name", [n for n in TJ_FILES if n.endswith("_ep0.json.gz")])
def test_static_structure_matches_fixture(name):
    static = load_fixture(name)["static"]
    env = _env_of(static)
    assert [env.size, env.size] == static["grid_shape"]
    assert env.npath == static["npath"]
    assert env.n_entries == static["n_entries"]
    assert env.routes_per_entry == static["routes_per_entry"]
    assert env.base == static["BASE"] and env.outside_class == static["OUTSIDE_CLASS"]
    assert env.car_class == static["CAR_CLASS"] and env.vocab_size == static["vocab_size"]
    assert env.obs_dim == static["obs_dim"]
    assert env.observation_space("agents").shape == (static["obs_dim"],)
    np.testing.assert_array_equal(env.label_grid, np.asarray(static["grid_labels"]))
    np.testing.assert_array_equal(env.route_lengths, static["route_lengths"])
    for rid, cells in enumerate(static["routes"]):
        np.testing.assert_array_equal(env.route_cells[rid, : len(cells)], cells)
    p = static["pad_width"]
    assert p == env.vision
    np.testing.assert_array_equal(env.padded_labels[:p, :], static["pad_value"])
    np.testing.assert_array_equal(env.padded_labels[p : p + env.size, p : p + env.size], env.label_grid)


def test_obs_dims_at_vision_0_and_easy_label_quirk():
    dims = {d: make_traffic_junction(d)[0].obs_dim for d in ("easy", "medium", "hard")}
    assert dims == {"easy": 17, "medium": 61, "hard": 149}
    env, _ = make_traffic_junction("easy")
    # (5,3) carries the OUTSIDE label, (6,3) label BASE+1, the junction the column's 10
    assert env.label_grid[5, 3] == env.outside_class == 12
    assert env.label_grid[6, 3] == 13 and env.label_grid[3, 3] == 10
    assert 3 not in env.label_grid


def test_reference_route_table_hard():
    """Spot checks against traffic_junction.md §1.3 (move strings)."""
    env, _ = make_traffic_junction("hard")
    moves = {(1, 0): "D", (-1, 0): "U", (0, 1): "R", (0, -1): "L"}

    def as_moves(rid):
        cells = env.route_cells[rid, : env.route_lengths[rid]]
        return "".join(moves[tuple(int(x) for x in d)] for d in np.diff(cells, axis=0))

    assert as_moves(5) == "D" * 5 + "R" * 8 + "D" * 12
    assert as_moves(11) == "DDDD" + "L" * 7 + "UUUU"
    assert as_moves(27) == "RRRRR" + "U" * 9 + "LLLLL"
    assert as_moves(55) == "LLLLL" + "DDDDD"
    assert tuple(env.route_lengths[:7]) == (18, 17, 27, 9, 19, 26, 20)
    assert tuple(env.route_lengths[7:14]) == (18, 25, 19, 17, 16, 26, 11)


# --------------------------------------------------------------------------- #
# Replay
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("name", TJ_FILES)
def test_replay_fixture_exactly(name):
    data = load_fixture(name)
    static = data["static"]
    env = _env_of(static)
    (episode,) = data["episodes"]
    steps = episode["steps"]
    T = len(steps)
    assert T == static["max_steps"]

    # reset gives the recorded initial state and the all-zero observation
    _, params = make_traffic_junction(
        static["difficulty"],
        num_cars=static["ncar"],
        dim=static["dim_arg"],
        vision=static["vision"],
        add_rate=static["add_rate"],
        max_steps=T,
    )
    obs0, s0 = env.reset(jax.random.key(0), params)
    ref0 = state_from_fixture(episode["initial_state"], 0, static["add_rate"])
    for field in ("car_loc", "alive", "wait", "route_id", "route_pos", "last_act", "has_failed"):
        np.testing.assert_array_equal(getattr(s0, field), getattr(ref0, field), err_msg=field)
    np.testing.assert_array_equal(obs0["agents"], np.asarray(episode["initial_obs"]))

    actions = jnp.asarray([st["actions"] for st in steps], jnp.int32)
    arrivals = arrivals_from_fixture(steps, env.n_entries)
    _, out = replay_fn(env)(s0, actions, arrivals)
    out = jax.tree.map(np.asarray, out)

    after = [st["state_after"] for st in steps]
    s = out["state"]
    np.testing.assert_array_equal(s.car_loc, [a["car_loc"] for a in after])
    np.testing.assert_array_equal(s.alive, [a["alive_mask"] for a in after])
    np.testing.assert_array_equal(s.wait, [a["wait"] for a in after])
    np.testing.assert_array_equal(s.route_id, [a["route_id"] for a in after])
    np.testing.assert_array_equal(s.route_pos, [a["route_pos"] for a in after])
    np.testing.assert_array_equal(s.last_act, [a["last_act"] for a in after])
    np.testing.assert_array_equal(s.has_failed, [bool(a["has_failed"]) for a in after])
    np.testing.assert_array_equal(s.alive.sum(-1), [a["cars_in_sys"] for a in after])
    np.testing.assert_array_equal(s.step, np.arange(1, T + 1))
    np.testing.assert_array_equal(out["alive"], s.alive)
    np.testing.assert_array_equal(out["is_completed"], [st["info"]["is_completed"] for st in steps])
    np.testing.assert_array_equal(out["success"], [bool(st["info"]["success"]) for st in steps])
    np.testing.assert_array_equal(out["term"], False)
    np.testing.assert_array_equal(out["trunc"], np.arange(1, T + 1) >= T)

    ref_obs = np.asarray([st["obs"] for st in steps], np.float64)
    obs = out["obs"].astype(np.float64)
    route_col = 1  # route_id / (npath - 1) is the only non-integral entry
    other = np.ones(ref_obs.shape[-1], bool)
    other[route_col] = False
    np.testing.assert_array_equal(obs[..., other], ref_obs[..., other])
    np.testing.assert_allclose(obs[..., route_col], ref_obs[..., route_col], rtol=0, atol=1e-7)

    ref_rew = np.asarray([st["rewards"] for st in steps])
    np.testing.assert_allclose(out["rew"], ref_rew, rtol=0, atol=1e-5)
    # crash count = alive cars whose reward carries the −10
    crashed = (ref_rew < -5).sum(-1)
    np.testing.assert_array_equal(out["crashes"], crashed)


def test_replay_from_injected_mid_episode_state():
    """Inject ``state_before`` of a later step and continue: same outputs."""
    name = "tj_medium_n10_v1_ep0.json.gz"
    data = load_fixture(name)
    static = data["static"]
    env = _env_of(static)
    steps = data["episodes"][0]["steps"]
    t0 = 21
    s = state_from_fixture(steps[t0]["state_before"], t0, static["add_rate"])
    actions = jnp.asarray([st["actions"] for st in steps[t0:]], jnp.int32)
    arrivals = arrivals_from_fixture(steps[t0:], env.n_entries)
    _, out = replay_fn(env)(s, actions, arrivals)
    np.testing.assert_array_equal(np.asarray(out["state"].car_loc), [st["state_after"]["car_loc"] for st in steps[t0:]])
    np.testing.assert_allclose(np.asarray(out["obs"]), np.asarray([st["obs"] for st in steps[t0:]]), rtol=0, atol=1e-7)


def test_fixtures_cover_the_subtle_cases():
    """The replayed traces contain same-step slot re-use, entry crashes and
    re-entries with a stale ``last_act`` (so the replay tests exercise them)."""
    reuse = entry_crash = 0
    for name in TJ_FILES:
        for st in load_fixture(name)["episodes"][0]["steps"]:
            done = np.asarray(st["info"]["is_completed"], bool)
            alive = np.asarray(st["state_after"]["alive_mask"], bool)
            reuse += int(np.sum(done & alive))
            for a in st["arrivals"]:
                loc = st["state_after"]["car_loc"]
                if sum(loc[j] == loc[a["slot"]] for j in range(len(loc))) > 1:
                    entry_crash += 1
    assert reuse > 0 and entry_crash > 0


# --------------------------------------------------------------------------- #
# Sampling, API, curriculum
# --------------------------------------------------------------------------- #
def test_reference_deterministic_trace_add_rate_one():
    """traffic_junction.md §1.11: easy, N=3, add rate 1, GAS except BRAKE at
    steps 2–3. The TOP and LEFT cars of step 0 crash at (3,3) at step 5
    (−10.05 each) and exit after their 7th GAS at step 9, re-entering at once."""
    env, params = make_traffic_junction("easy", num_cars=3, add_rate=1.0)
    step = jax.jit(env.step)
    _, state = env.reset(jax.random.key(0), params)
    key = jax.random.key(7)
    history = []
    for t in range(12):
        act = jnp.full((3,), 1 if t in (2, 3) else 0, jnp.int32)
        key, sub = jax.random.split(key)
        _, state, rew, _, _, info = step(sub, state, {"agents": act}, params)
        history.append((state, rew["agents"], info))
    s0 = history[0][0]
    assert int(s0.alive.sum()) == 2
    first = [int(i) for i in np.flatnonzero(np.asarray(s0.alive))]
    assert sorted(int(s0.route_id[i]) for i in first) == [0, 1]
    s5, r5, info5 = history[5]
    for i in first:
        assert tuple(np.asarray(s5.car_loc[i])) == (3, 3)
        assert float(r5[i]) == pytest.approx(-10.05, abs=1e-5)
    assert not bool(info5["success"]) and int(info5["crashes"]) >= 2
    s9, r9, info9 = history[9]
    for i in first:
        assert bool(info9["is_completed"][i]) and bool(s9.alive[i])
        assert int(s9.route_pos[i]) == 0 and int(s9.wait[i]) == 0
        assert float(r9[i]) == 0.0
    # has_failed is sticky
    assert not any(bool(h[2]["success"]) for h in history[5:])


@functools.lru_cache(maxsize=None)
def sampler(env: TrafficJunction):
    """Jitted ``(keys[B], state) -> Arrivals[B]`` for one shared state."""
    return jax.jit(jax.vmap(env.sample_arrivals, in_axes=(0, None, None)))


HARD5 = make_traffic_junction("hard", num_cars=5, add_rate=0.5)


def test_sample_arrivals_distribution_and_cap():
    env, params = HARD5
    _, state = env.reset(jax.random.key(0), params)
    # slots 0 and 3 alive: 3 free slots, so at most 3 of the 8 entries add
    state = state.replace(alive=state.alive.at[jnp.array([0, 3])].set(True))
    n = 20000
    arr = sampler(env)(jax.random.split(jax.random.key(1), n), state, params)
    arr = jax.tree.map(np.asarray, arr)
    added = arr.added
    assert added.sum(1).max() == 3
    # entry 0 is examined always: P(add) = 0.5
    assert abs(added[:, 0].mean() - 0.5) < 4 * np.sqrt(0.25 / n)
    # the last entry adds only if fewer than 3 earlier entries did
    p_last = 0.5 * sum(math.comb(7, k) * 0.5**7 for k in range(3))
    assert abs(added[:, 7].mean() - p_last) < 4 * np.sqrt(p_last * (1 - p_last) / n)
    slots = arr.slot[added]
    assert set(np.unique(slots)) == {1, 2, 4}  # only dead slots
    counts = np.bincount(slots, minlength=5)[[1, 2, 4]]
    assert np.all(np.abs(counts / counts.sum() - 1 / 3) < 0.02)
    # distinct slots within a step
    for row_added, row_slot in zip(added[:200], arr.slot[:200]):
        s = row_slot[row_added]
        assert len(set(s)) == len(s)
    # routes: uniform among the 7 of each entry, -1 when not added
    e = np.broadcast_to(np.arange(8), added.shape)
    assert np.all(arr.route[added] // 7 == e[added])
    assert np.all(arr.route[~added] == -1) and np.all(arr.slot[~added] == -1)
    ks = np.bincount(arr.route[added][e[added] == 0] % 7, minlength=7)
    assert np.all(np.abs(ks / ks.sum() - 1 / 7) < 0.02)


def test_full_system_adds_nothing():
    env, params = HARD5
    _, state = env.reset(jax.random.key(0), params)
    state = state.replace(alive=jnp.ones(5, bool), add_rate=jnp.float32(1.0))
    arr = sampler(env)(jax.random.split(jax.random.key(3), 64), state, params)
    assert not np.asarray(arr.added).any()
    # one free slot with add rate 1: exactly entry 0 adds, into that slot
    arr = sampler(env)(
        jax.random.split(jax.random.key(3), 64), state.replace(alive=state.alive.at[2].set(False)), params
    )
    np.testing.assert_array_equal(np.asarray(arr.added), np.eye(8, dtype=bool)[[0] * 64])
    np.testing.assert_array_equal(np.asarray(arr.slot)[:, 0], 2)


def test_jit_vmap_over_keys_and_params_and_auto_reset():
    env, params = envs.make("tj6")
    n = 4
    batched = jax.tree.map(lambda x: jnp.stack([x] * n), params)
    batched = batched.replace(add_rate_schedule=jnp.asarray([[0.0], [0.3], [0.6], [1.0]]))
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    keys = jax.random.split(jax.random.key(0), n)
    obs, state = reset(keys, batched)
    assert obs["agents"].shape == (n, 6, 17) and not np.asarray(obs["agents"]).any()
    np.testing.assert_allclose(state.add_rate, [0.0, 0.3, 0.6, 1.0])

    @jax.jit
    def rollout(keys, state):
        def body(carry, _):
            keys, state = carry
            split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)  # [n, 3]
            keys, k_act, k_step = split[:, 0], split[:, 1], split[:, 2]
            act = jax.vmap(env.sample_actions)(k_act)
            out = step(k_step, state, act, batched)
            return (keys, out[1]), (act["agents"], out)

        return jax.lax.scan(body, (keys, state), None, length=20)

    (_, state), (acts, (obs, _, rew, term, trunc, info)) = rollout(keys, state)
    assert acts.dtype == jnp.int32 and acts.shape == (20, n, 6)
    assert set(np.unique(np.asarray(acts))) == {0, 1}
    total_alive = np.asarray(info["alive"]).sum((0, 2))
    term, trunc = term[-1], trunc[-1]
    assert np.all(np.asarray(trunc)) and not np.any(np.asarray(term))
    # auto-reset at the end of the 20-step episode: a fresh, empty state
    assert np.all(np.asarray(state.step) == 0) and not np.asarray(state.alive).any()
    assert np.asarray(info["final_observation"]["agents"]).shape == (20, n, 6, 17)
    assert total_alive[0] == 0 and np.all(total_alive[1:] > 0)


def test_alive_hook_and_spaces():
    env, params = envs.make("tj10")
    _, state = env.reset(jax.random.key(0), params)
    state = state.replace(alive=state.alive.at[2].set(True))
    np.testing.assert_array_equal(env.alive(state)["agents"], np.asarray(state.alive))
    assert env.action_space("agents").n == 2 and env.num_agents("agents") == 10
    with pytest.raises(ValueError, match="team"):
        env.num_agents("prey")
    with pytest.raises(ValueError, match="shape"):
        env.step(jax.random.key(0), state, {"agents": jnp.zeros(9, jnp.int32)}, params)
    with pytest.raises(TypeError, match="dtype"):
        env.step(jax.random.key(0), state, {"agents": jnp.zeros(10, jnp.float32)}, params)


def test_presets():
    cases = {"tj6": ("easy", 6, 17, 20, 0.3), "tj10": ("medium", 10, 61, 40, 0.2), "tj20": ("hard", 20, 149, 80, 0.05)}
    for name, (diff, n, obs_dim, T, rate) in cases.items():
        env, params = envs.make(name)
        assert (env.difficulty, env.num_cars, env.obs_dim, env.vision) == (diff, n, obs_dim, 0)
        assert params.max_steps == T
        assert float(params.add_rate()) == pytest.approx(rate)
    env, params = envs.make("tj6", add_rate_min=0.1, add_rate_max=0.3, curr_start=250, curr_end=1250)
    assert float(params.replace(epoch=jnp.int32(2000)).add_rate()) == pytest.approx(0.29)


def test_curriculum_schedule_values():
    easy = add_rate_schedule(0.1, 0.3, 250, 1250)
    assert easy[0] == 0.1 and easy[250] == 0.1  # epoch 0..249: min, epoch 250 adds 1 step
    assert easy[249] == 0.1
    assert np.all(np.diff(easy) >= 0)
    assert easy[-1] == pytest.approx(0.29, abs=1e-12)  # float round-down, not 0.30
    assert len(easy) == 1251
    med = add_rate_schedule(0.05, 0.2, 250, 1250)
    hard = add_rate_schedule(0.02, 0.05, 250, 1250)
    assert med[-1] == pytest.approx(0.20, abs=1e-12) and hard[-1] == pytest.approx(0.05, abs=1e-12)
    # every value is a multiple of 0.01 after the first increment
    assert np.allclose(np.round(easy[251:] / 0.01) * 0.01, easy[251:], atol=1e-12)
    # no curriculum: constant
    assert add_rate_schedule(0.3, 0.3, 250, 1250).tolist() == [0.3]
    assert add_rate_schedule(0.1, 0.3, 0, 0).tolist() == [0.1]
    # against the original's stateful loop, reset(epoch) called every epoch
    exact = rate = 0.1
    for e in range(1, 1300):
        if 250 <= e < 1250:
            exact += 0.2 / 1000
            rate = 0.01 * (exact // 0.01)
        assert easy[min(e, 1250)] == rate


def test_epoch_in_params_is_traced_and_latched_at_reset():
    env, params = make_traffic_junction("easy", add_rate_min=0.1, add_rate_max=0.3, curr_start=250, curr_end=1250)
    reset = jax.jit(env.reset)
    rates = [
        float(reset(jax.random.key(0), params.replace(epoch=jnp.int32(e)))[1].add_rate) for e in (0, 251, 750, 5000)
    ]
    sched = add_rate_schedule(0.1, 0.3, 250, 1250)
    np.testing.assert_allclose(rates, [sched[0], sched[251], sched[750], sched[-1]], rtol=1e-6)
    # the latched rate drives sampling, whatever params.epoch says mid-episode
    _, state = reset(jax.random.key(0), params.replace(epoch=jnp.int32(0)))
    arr = env.sample_arrivals(
        jax.random.key(0), state.replace(add_rate=jnp.float32(0.0)), params.replace(epoch=jnp.int32(5000))
    )
    assert not bool(arr.added.any())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(difficulty="extreme"), "difficulty"),
        (dict(difficulty="easy", dim=7), "even"),
        (dict(difficulty="medium", dim=13), "even"),
        (dict(difficulty="easy", dim=6, vision=3), "4 \\+ vision"),
        (dict(difficulty="medium", dim=4, vision=1), "4 \\+ vision"),
        (dict(difficulty="hard", dim=16), "multiple of 3"),
        (dict(difficulty="hard", dim=6), "multiple of 3"),
        (dict(add_rate=1.5), "add_rate must be in \\[0, 1\\]"),
        (dict(add_rate=-0.1), "add_rate must be in \\[0, 1\\]"),
        (dict(add_rate_min=0.1, add_rate_max=1.2), "add_rate_max"),
        (dict(add_rate_min=-0.1, add_rate_max=0.2), "add_rate_min"),
        (dict(add_rate_min=0.05, add_rate_max=0.02), "add_rate_max .* >= add_rate_min"),
        (dict(add_rate_min=0.05), "both"),
        (dict(add_rate=0.2, add_rate_min=0.1, add_rate_max=0.3), "not both"),
        (dict(num_cars=0), "num_cars"),
        (dict(vision=-1), "vision"),
        (dict(max_steps=0), "max_steps"),
        (dict(curr_start=10, curr_end=5), "curr_end"),
    ],
)
def test_bad_arguments_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_traffic_junction(**kwargs)


def test_params_defaults_are_a_valid_pytree():
    p = TrafficJunctionParams()
    leaves = jax.tree.leaves(p)
    assert len(leaves) == 3
    assert float(p.add_rate()) == pytest.approx(0.3)


def _numpy_observation(env: TrafficJunction, state: TrafficJunctionState) -> np.ndarray:
    """Reference observation by the original's recipe: a padded one-hot grid,
    +1 at CAR_CLASS of every slot's cell (dead ones at (0,0) too), then each
    alive car's window."""
    v, n = env.vision, env.num_cars
    grid = np.eye(env.vocab_size)[env.padded_labels]
    loc = np.asarray(state.car_loc)
    for r, c in loc:
        grid[r + v, c + v, env.car_class] += 1
    out = np.zeros((n, env.obs_dim))
    for i in range(n):
        if state.alive[i]:
            r, c = loc[i]
            win = grid[r : r + 2 * v + 1, c : c + 2 * v + 1]
            out[i] = np.concatenate([[int(state.last_act[i]), int(state.route_id[i]) / (env.npath - 1)], win.ravel()])
    return out


def test_wide_vision_window_counts_dead_slots_at_origin():
    """Medium dim 6, vision 2: windows of cars near (0, 0) reach the corner
    where dead slots are parked, and count them (as the original does)."""
    env, params = make_traffic_junction("medium", num_cars=6, dim=6, vision=2, add_rate=0.3)
    steps = 30

    def body(state, key):
        act = (jax.random.uniform(key, (6,)) < 0.2).astype(jnp.int32)  # mostly GAS
        obs, state, *_ = env.step_env(jax.random.fold_in(key, 1), state, {"agents": act}, params)
        return state, (state, obs["agents"])

    rollout = jax.jit(lambda key, state: jax.lax.scan(body, state, jax.random.split(key, steps)))
    _, state = env.reset(jax.random.key(0), params)
    _, (states, obs) = rollout(jax.random.key(5), state)
    seen_corner = False
    for t in range(steps):
        s = jax.tree.map(lambda x: x[t], states)
        ref = _numpy_observation(env, s)
        np.testing.assert_allclose(np.asarray(obs[t]), ref, rtol=0, atol=1e-7)
        # a window cell at (0,0) with dead slots: its car count is > 0
        near = np.asarray(s.alive) & np.all(np.asarray(s.car_loc) <= 2, axis=1)
        seen_corner |= bool(near.any() and (~np.asarray(s.alive)).any())
    assert seen_corner


def test_direct_constructor_defaults_per_difficulty():
    for diff, (n, dim, T, rate) in {
        "easy": (5, 6, 20, 0.3),
        "medium": (10, 14, 40, 0.2),
        "hard": (20, 18, 80, 0.05),
    }.items():
        env = TrafficJunction(diff)
        assert (env.num_cars, env.dim) == (n, dim)
        assert env.default_params.max_steps == T
        assert float(env.default_params.add_rate()) == pytest.approx(rate)
