"""The final-step coverage count of experiments/cn_coverage.py against hand-placed agents."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from experiments.cn_coverage import covered_landmarks, summary


def test_covered_landmarks_counts_landmarks_with_an_agent_within_the_radius():
    landmarks = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    spread = jnp.array([[0.05, 0.0], [1.0, 0.1], [0.1, 0.95]])  # one agent on each
    crowded = jnp.array([[0.05, 0.0], [0.0, 0.05], [0.5, 0.5]])  # two on the first, one between
    got = covered_landmarks(jnp.stack([spread, crowded]), jnp.stack([landmarks, landmarks]), 0.2)
    np.testing.assert_array_equal(got, [3, 1])
    assert int(covered_landmarks(spread, landmarks, 0.09)) == 1  # only the first agent is that close


def test_summary_histogram_and_all_covered_fraction():
    s = summary(np.array([3, 3, 2, 0]), 3)
    assert s == {"episodes": 4, "mean_covered_landmarks": 2.0, "all_covered_fraction": 0.5, "histogram": [1, 0, 1, 2]}


@pytest.mark.slow  # ~25 s: trains a tiny 2-seed run
def test_a_run_of_two_seeds_is_evaluated_per_seed_and_pooled(tmp_path):
    from experiments import cn_coverage, configs
    from sarnet_jax import runs

    config = configs.fast_ppo_config({"num_agents": 3, "max_steps": 5}, "commnet", budget=0, quick=True)
    runs.train(config, tmp_path / "run", seeds=(0, 1), progress=False, checkpoint_every=config.num_segments)
    out = cn_coverage.main([str(tmp_path / "run"), "--episodes", "4"])
    assert out["seeds"] == [0, 1] and out["trained"]["episodes"] == 8
    assert [s["episodes"] for s in out["trained_per_seed"]] == [4, 4]
    assert sum(s["histogram"][k] for s in out["trained_per_seed"] for k in range(4)) == 8
    assert out["random"]["episodes"] == 4
