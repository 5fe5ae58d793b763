"""The hand-written cooperative-navigation reference (``experiments/cn_assignment_baseline.py``)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from experiments import cn_assignment_baseline as baseline


def test_assignment_is_the_permutation_of_least_total_distance():
    landmarks = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    agents = landmarks[jnp.array([2, 0, 1])] + 0.05  # agent i sits next to landmark perm[i]
    np.testing.assert_array_equal(baseline.assignment(agents, landmarks), [2, 0, 1])
    # the nearest landmark of both agents 0 and 1 is landmark 0; the least total distance splits them
    agents = jnp.array([[0.1, 0.0], [0.3, 0.0], [0.0, 0.9]])
    np.testing.assert_array_equal(baseline.assignment(agents, landmarks), [0, 1, 2])


def test_pd_action_pushes_towards_the_goal_in_both_action_forms():
    p, v = jnp.array([[0.0, 0.0], [0.0, 0.0]]), jnp.zeros((2, 2))
    goal = jnp.array([[1.0, 0.1], [0.0, -0.5]])
    soft = baseline.pd_action(p, v, goal, 2.0, 0.5, False, 0.0)
    np.testing.assert_allclose(soft, [[0, 1, 0, 0.2, 0], [0, 0, 0, 0, 1]], atol=1e-6)  # u = (a1 - a2, a3 - a4)
    index = baseline.pd_action(p, v, goal, 2.0, 0.5, True, 0.1)
    np.testing.assert_array_equal(index, [2, 3])  # +x, -y in the original's discrete input
    np.testing.assert_array_equal(baseline.pd_action(p, v, p + 0.01, 2.0, 0.5, True, 0.1), [0, 0])  # dead band


def test_the_reference_spreads_the_agents_onto_the_landmarks():
    out = baseline.evaluate(3, True, episodes=16, kp=2.0, kd=0.5, dead_band=0.1)
    assert out["agents/occupied"] > 70 and out["agents/min_dist"] < 15 and out["agents/reward"] > -25, out
