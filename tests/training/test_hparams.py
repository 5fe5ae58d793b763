"""Traced hyperparameters marked on the config fields (``training.hparams``):
the generated ``HParams`` of both trainers and the marker's errors."""

from __future__ import annotations

import dataclasses
import pickle

import jax
import numpy as np
import pytest

from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.algos.reinforce.state import HParams as ReinforceHParams
from sarnet_jax.algos.td3 import TD3Config
from sarnet_jax.algos.td3.state import HParams as TD3HParams
from sarnet_jax.training.config import Config
from sarnet_jax.training.hparams import hparams_class, traced, traced_fields

# the traced sets (checkpoints store these pytrees): a field added here restores from older
# checkpoints with its config value (checkpoint.FILLED_FROM_TEMPLATE), never reordered or removed
TD3_TRACED = (
    "gamma tau actor_lr critic_lr q_reg logit_reg gumbel_temperature explore_noise target_noise "
    "target_noise_clip per_alpha per_beta per_eta"
).split()
REINFORCE_TRACED = (
    "gamma reward_scale mean_ratio value_coeff entropy_coeff entropy_final entropy_target entropy_coeff_lr "
    "learning_rate learning_rate_final gae_lambda clip_eps value_clip_eps q_temperature q_temperature_final "
    "explore_eps explore_eps_final imitation_coeff imitation_brake_weight teacher_mix"
).split()


@pytest.mark.parametrize(
    "config_cls, hparams_cls, expected",
    [(TD3Config, TD3HParams, TD3_TRACED), (ReinforceConfig, ReinforceHParams, REINFORCE_TRACED)],
)
def test_generated_hparams_hold_the_marked_fields_in_config_order(config_cls, hparams_cls, expected):
    assert list(traced_fields(config_cls)) == expected
    assert [f.name for f in dataclasses.fields(hparams_cls)] == expected
    config = config_cls()
    h = hparams_cls.from_config(config)
    for name in expected:
        value = getattr(h, name)
        assert value.dtype == np.float32 and value.shape == ()
        assert float(value) == pytest.approx(getattr(config, name))
    assert len(jax.tree.leaves(h)) == len(expected)
    assert hparams_cls.__module__.endswith(".state") and hparams_cls.__name__ == "HParams"
    back = pickle.loads(pickle.dumps(h))
    assert jax.tree.structure(back) == jax.tree.structure(h)


def test_static_fields_are_not_traced():
    assert "max_grad_norm" not in traced_fields(TD3Config)  # part of the optimiser
    assert "num_envs" not in traced_fields(ReinforceConfig)


def test_from_config_rejects_another_config():
    with pytest.raises(TypeError, match="expected a TD3Config"):
        TD3HParams.from_config(ReinforceConfig())


@pytest.mark.parametrize("bad", [True, "0.1", None])
def test_traced_rejects_a_non_float_default(bad):
    with pytest.raises(TypeError, match="must be a float"):
        traced(bad)


def test_a_config_without_traced_fields_has_no_hparams():
    @dataclasses.dataclass(frozen=True)
    class Plain(Config):
        size: int = 3

        def validate(self) -> None:
            pass

    with pytest.raises(TypeError, match="marks no field"):
        hparams_class(Plain, module=__name__)


def test_a_user_config_gets_its_own_hparams():
    @dataclasses.dataclass(frozen=True)
    class Mine(Config):
        size: int = 3
        lr: float = traced(3e-4)

        def validate(self) -> None:
            pass

    h_cls = hparams_class(Mine, module=__name__, name="MineHParams")
    h = h_cls.from_config(Mine(lr=0.5))
    assert [f.name for f in dataclasses.fields(h_cls)] == ["lr"] and float(h.lr) == 0.5
    assert float(jax.vmap(lambda x: x.lr * 2)(jax.tree.map(lambda v: v[None], h))[0]) == 1.0
