"""The fast traffic-junction preset learns (slow): Monte-Carlo control with
Peng's Q(λ) targets, ε-soft Boltzmann exploration and the add-rate curriculum
(:func:`experiments.configs.fast_tj_config`) leaves always-GAS within a fixed
budget on a small junction.

The junction is the easy one at 5×5 (``dim=4``) with 2 car slots and 10-step
episodes, so the run fits a test: 100 epochs of 10 updates × 128 environments
(1.28M env steps; the curriculum 0.1 → 0.3 over epochs 10 → 50). The preset's
mechanics are unchanged; only the sizes (CommNet at width 32, 128
environments) and the schedule lengths are scaled down.

Calibrated on the 2-core reference machine (greedy on 4,000 episodes at the
final add rate 0.3; always-GAS on the same episodes: 0.804): seed 0 reaches
0.997 and seed 1 1.000, so the threshold 0.95 leaves a margin. About 35 s
alone (compile included); much longer when the CPU is shared.
"""

from __future__ import annotations

import time

import jax
import pytest

from experiments.configs import small_tj_config
from sarnet_jax import runs


def small_preset():
    """:func:`small_tj_config` with CommNet."""
    return small_tj_config("commnet")


@pytest.mark.slow
def test_fast_tj_preset_leaves_always_gas_on_a_small_junction():
    cfg = small_preset()
    assert cfg.update == "mc_control" and cfg.q_bootstrap == "max"  # the preset's mechanics, unchanged
    comp = runs.compiled(cfg)
    trainer = comp.trainer
    start = time.perf_counter()
    state = comp.init(jax.random.key(0))
    for _ in range(cfg.num_segments):
        state, metrics = comp.train_segment(state)
    final = cfg.num_epochs  # both at the curriculum's final add rate, 0.3
    learned = jax.jit(lambda p, k: trainer.evaluate(p, k, 4000, True, final))(state.train.params, jax.random.key(9))
    gas = trainer.evaluate_fixed(0, jax.random.key(9), 4000, final)
    elapsed = time.perf_counter() - start
    print(f"learned {float(learned['success']):.3f} vs always-GAS {float(gas['success']):.3f} in {elapsed:.0f} s")
    assert float(gas["success"]) < 0.85  # the junction has conflicts to learn
    assert float(learned["success"]) > 0.95
