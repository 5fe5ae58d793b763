"""Traffic junction statistics against the original environment.

``traffic_junction.md`` §1.11 tabulates, from 10,000 episodes of the original
numpy environment (vision 0, fixed add rate), the success rate, mean team return
and mean number of alive cars for an always-GAS and a uniform-random policy.
Here 2000 vectorized episodes with a fixed key must agree with each row within
3 standard errors of the difference (ours and the reference's, the reference's
estimated from our spread), plus half a unit of the table's rounding.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.traffic_junction import make_traffic_junction

N_EPISODES = 2000
N_REFERENCE = 10_000

# (difficulty, N, T, add rate, policy): (success, team return, mean alive)
REFERENCE = {
    ("easy", 5, 20, 0.3, "gas"): (0.281, -23.3, 3.13),
    ("easy", 5, 20, 0.3, "random"): (0.006, -203.1, 3.72),
    ("easy", 6, 20, 0.3, "gas"): (0.222, -27.6, 3.37),
    ("easy", 6, 20, 0.3, "random"): (0.003, -260.5, 4.22),
    ("medium", 10, 40, 0.2, "gas"): (0.033, -208.5, 7.46),
    ("medium", 10, 40, 0.2, "random"): (0.000, -702.0, 8.16),
    ("medium", 10, 40, 0.05, "gas"): (0.737, -25.0, 2.34),
    ("medium", 10, 40, 0.05, "random"): (0.210, -144.0, 3.62),
    ("hard", 20, 80, 0.05, "gas"): (0.074, -251.8, 6.74),
    ("hard", 20, 80, 0.05, "random"): (0.000, -1074.8, 11.19),
    ("hard", 20, 80, 0.02, "gas"): (0.638, -51.5, 2.70),
    ("hard", 20, 80, 0.02, "random"): (0.146, -220.3, 4.52),
}
# half a unit of the last printed digit of each column
ROUNDING = (0.0005, 0.05, 0.005)


def _episode(env, T, key, params, p_brake):
    """One episode of ``T`` steps where every slot brakes with
    probability ``p_brake`` (0: always GAS; 0.5: uniform over GAS/BRAKE).
    Returns (success, team return, mean alive cars after each step)."""
    _, state = env.reset(key, params)
    n = env.num_cars

    def body(carry, key_t):
        state, ret, alive = carry
        key_act, key_env = jax.random.split(key_t)
        act = (jax.random.uniform(key_act, (n,)) < p_brake).astype(jnp.int32)
        _, state, rew, _, _, info = env.step_env(key_env, state, {"agents": act}, params)
        ret = ret + jnp.sum(rew["agents"])
        alive = alive + jnp.sum(info["alive"].astype(jnp.float32))
        return (state, ret, alive), None

    (state, ret, alive), _ = jax.lax.scan(body, (state, jnp.float32(0.0), jnp.float32(0.0)), jax.random.split(key, T))
    return ~state.has_failed, ret, alive / T


POLICY_P_BRAKE = {"gas": 0.0, "random": 0.5}


@functools.lru_cache(maxsize=None)
def group_results(difficulty: str, n: int, T: int, seed: int = 2024) -> dict:
    """All reference rows of one (difficulty, N) in one compiled call: vmap
    over the rows' (add rate, policy), then over ``N_EPISODES`` episodes."""
    rows = [k for k in REFERENCE if k[:3] == (difficulty, n, T)]
    env, _ = make_traffic_junction(difficulty, num_cars=n)
    params = [make_traffic_junction(difficulty, num_cars=n, add_rate=k[3], max_steps=T)[1] for k in rows]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *params)
    p_brake = jnp.asarray([POLICY_P_BRAKE[k[4]] for k in rows], jnp.float32)

    def run(key, params, p_brake):
        keys = jax.random.split(key, N_EPISODES)
        per_row = jax.vmap(lambda k, p, b: _episode(env, T, k, p, b), in_axes=(None, 0, 0))
        return jax.vmap(per_row, in_axes=(0, None, None))(keys, params, p_brake)

    out = jax.jit(run)(jax.random.key(seed), stacked, p_brake)
    success, ret, alive = (np.asarray(x) for x in out)  # [episodes, rows]
    return {k: (success[:, i], ret[:, i], alive[:, i]) for i, k in enumerate(rows)}


@pytest.mark.parametrize("case", list(REFERENCE), ids=lambda k: "-".join(map(str, k)))
def test_statistics_match_original(case):
    difficulty, n, T, _, _ = case
    success, ret, alive = group_results(difficulty, n, T)[case]
    ref = REFERENCE[case]
    ours = (success.mean(), ret.mean(), alive.mean())
    # success: pooled Bernoulli SE; means: our sample std for both samples
    p = (success.sum() + ref[0] * N_REFERENCE) / (N_EPISODES + N_REFERENCE)
    inv = 1 / N_EPISODES + 1 / N_REFERENCE
    ses = (np.sqrt(p * (1 - p) * inv), ret.std(ddof=1) * np.sqrt(inv), alive.std(ddof=1) * np.sqrt(inv))
    for name, o, r, se, rnd in zip(("success", "team return", "mean alive"), ours, ref, ses, ROUNDING):
        assert abs(o - r) <= 3 * se + rnd, f"{case} {name}: ours {o:.4f} vs reference {r} (3 SE = {3 * se:.4f})"


def test_statistics_detect_a_wrong_add_rate():
    """The tolerance is tight enough to reject a neighbouring setting: the
    easy N=5 gas statistics at add rate 0.3 do not pass for N=6's table row."""
    success, ret, alive = group_results("easy", 5, 20)[("easy", 5, 20, 0.3, "gas")]
    other = REFERENCE[("easy", 6, 20, 0.3, "gas")]
    se_ret = ret.std(ddof=1) * np.sqrt(1 / N_EPISODES + 1 / N_REFERENCE)
    assert abs(ret.mean() - other[1]) > 3 * se_ret
