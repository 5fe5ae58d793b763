"""The traffic-junction crash diagnostic (`experiments/tj_crashes.py`):
junction cells, the look-ahead classes and the yielding rule
(`envs/traffic_junction/teacher.py`, also the trainer's teacher), and the
crash classes against the environment's own crash count on baseline rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.traffic_junction import teacher
from experiments import tj_crashes


@pytest.mark.parametrize(
    "name, cells",
    [
        ("tj6", [(3, 3)]),
        ("tj10", [(6, 6), (6, 7), (7, 6), (7, 7)]),
        ("tj20", [(r, c) for r in (4, 5, 12, 13) for c in (4, 5, 12, 13)]),
    ],
)
def test_junction_cells_are_where_the_roads_cross(name, cells):
    env, _ = envs.make(name)
    assert sorted(map(tuple, np.argwhere(tj_crashes.junction_cells(env)).tolist())) == cells
    place = tj_crashes.route_places(env)
    for p, n in enumerate(env.route_lengths):
        seq = place[p, :n].tolist()
        # before, then junction cells, then after: never back to an earlier place
        assert seq == sorted(seq) and seq[0] == 0 and seq[-1] == 2 and 1 in seq


def test_next_cell_conflicts_on_a_hand_built_easy_state():
    env, _ = envs.make("tj6")
    # routes: 0 = TOP (0,3) down column 3, 1 = LEFT (3,0) along row 3; junction (3,3)
    car_loc = jnp.asarray([[2, 3], [3, 2], [1, 3], [3, 6], [0, 0], [0, 0]])
    alive = jnp.asarray([True, True, True, True, False, False])
    route_id = jnp.asarray([0, 1, 0, 1, -1, -1])
    route_pos = jnp.asarray([2, 2, 1, 6, -1, -1])
    out = teacher.next_cell_conflicts(env, car_loc, alive, route_id, route_pos)
    # cars 0 and 1 both enter the junction under GAS; car 2 follows car 0 (its
    # next cell is occupied, not contested: car 0 leaves it); car 3 exits next
    assert out["contested"].tolist() == [True, True, False, False, False, False]
    assert out["occupied"].tolist() == [False, False, True, False, False, False]
    # the yielding rule: of the tied pair the lower slot goes, the other waits;
    # the follower of a moving car and the exiting car press GAS
    state = envs.traffic_junction.TrafficJunctionState(
        step=jnp.int32(3),
        car_loc=car_loc,
        alive=alive,
        wait=jnp.zeros(6, jnp.int32),
        route_id=route_id,
        route_pos=route_pos,
        last_act=jnp.zeros(6, jnp.int32),
        has_failed=jnp.bool_(False),
        add_rate=jnp.float32(0.3),
    )
    assert teacher.yield_rule(env, state)[:4].tolist() == [0, 1, 0, 0]
    # once car 1 stands, a car behind it on its lane waits too
    state = state.replace(
        car_loc=state.car_loc.at[4].set([3, 1]),
        alive=alive.at[4].set(True),
        route_id=route_id.at[4].set(1),
        route_pos=route_pos.at[4].set(1),
    )
    assert teacher.yield_rule(env, state)[:5].tolist() == [0, 1, 0, 0, 1]


@pytest.fixture(scope="module")
def tj10_baselines():
    env, params = envs.make("tj10")
    out = {}
    for policy in ("gas", "random", "rule"):
        act, carry0 = tj_crashes.actor(None, policy, env)
        rec = tj_crashes.rollout(env, params, act, carry0, jax.random.key(1), 32)
        out[policy] = tj_crashes.classify(env, rec)
    return out


def test_crash_classes_partition_the_crashes_the_environment_counts(tj10_baselines):
    # classify asserts that its classes cover the env's `crashes` exactly
    for policy in ("gas", "random"):
        row = tj10_baselines[policy]
        classes = row["crash_classes"]
        assert sum(c["share"] for c in classes.values()) == pytest.approx(1.0)
        for c in classes.values():
            assert sum(c[p] for p in tj_crashes.PLACES) == pytest.approx(c["share"])
        assert row["crashed_car_steps_per_episode"] > 0


def test_always_gas_never_brakes_and_crashes_only_while_moving(tj10_baselines):
    gas, rnd = tj10_baselines["gas"], tj10_baselines["random"]
    assert all(v["p_brake"] == 0.0 for v in gas["braking"].values() if v["n"])
    classes = gas["crash_classes"]
    assert classes["arrival"]["share"] == classes["into_standing"]["share"] == 0.0
    assert classes["standing_together"]["share"] == 0.0
    # crossing cars meet in the junction only; merged pairs drive on together
    assert classes["met_moving"]["share"] == classes["met_moving"]["junction"] > 0
    assert gas[f"share_in_standing_streak_ge{tj_crashes.STREAK}"] == 0.0
    # a random policy brakes half the time and is rear-ended while standing
    assert rnd["braking"]["all"]["p_brake"] == pytest.approx(0.5, abs=0.03)
    assert rnd["crash_classes"]["into_standing"]["share"] > 0.2
    assert rnd["team_return"] < gas["team_return"]


def test_the_centralised_yielding_rule_solves_the_medium_junction(tj10_baselines):
    rule, gas = tj10_baselines["rule"], tj10_baselines["gas"]
    # measured over 1,000 episodes: 1.000 crash-free at add rate 0.2, braking 1.5 % of car-steps
    assert (
        rule["success"] >= 0.95 and rule["crashed_car_steps_per_episode"] < 0.1 * gas["crashed_car_steps_per_episode"]
    )
    assert rule["braking"]["all"]["p_brake"] < 0.05
    assert rule["braking"]["uncontested_free_before_junction"]["p_brake"] == 0.0
    assert rule["braking"]["contested"]["p_brake"] == pytest.approx(0.5, abs=0.1)


@pytest.mark.slow  # two jitted training steps and two closed-loop rollouts: about 40 s of compiling
def test_represent_probe_imitates_the_rule_on_the_medium_junction():
    from experiments.tj_diagnosis import measure_representation

    out = measure_representation("commnet", 0.2, 2, 8, 0, env_name="tj10", label="rule", route_onehot=True)
    assert [c["step"] for c in out["curve"]] == [0, 1, 2] and out["route_onehot"]
    assert all(0.0 < c["positive_share"] < 0.2 and np.isfinite(c["loss"]) for c in out["curve"])
    assert out["closed_loop"]["rule"] == {"success": 1.0, "crashed_cars_per_episode": 0.0}
    assert 0.0 <= out["closed_loop"]["model"]["success"] <= 1.0
    with pytest.raises(ValueError, match="easy junction only"):
        measure_representation("commnet", 0.2, 1, 4, 0, env_name="tj10", label="conflict")
