"""A tiny trainer with the project's trainer shape, for the sweep tests (test-only).

Noisy minibatch SGD with momentum on a random linear-regression problem:
``make_trainer(config).train(key, hparams) -> (state, metrics)`` with
``metrics["loss"]: [num_segments]``, the scan of ``train_segment`` over
``init(key, hparams)`` (the project's segment interface, so a sweep runs it
segment by segment by default). Compiles in well under a second, so the
sweep machinery (planning, chunking, sharding) can be tested exhaustively;
the TD3 equality test covers a real trainer.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax.training.config import Config, check_float, check_int


@dataclasses.dataclass(frozen=True)
class ToyConfig(Config):
    dim: int = 4
    batch: int = 8
    steps_per_segment: int = 5
    num_segments: int = 3
    lr: float = 0.1
    momentum: float = 0.5
    noise: float = 0.1

    def validate(self) -> None:
        for name in ("dim", "batch", "steps_per_segment", "num_segments"):
            check_int(getattr(self, name), name, owner="ToyConfig")
        check_float(self.lr, "lr", low=0.0, low_inclusive=False, owner="ToyConfig")
        check_float(self.momentum, "momentum", low=0.0, high=1.0, high_inclusive=False, owner="ToyConfig")
        check_float(self.noise, "noise", low=0.0, owner="ToyConfig")


@struct.dataclass
class HParams:
    lr: jax.Array
    momentum: jax.Array
    noise: jax.Array

    @classmethod
    def from_config(cls, config: ToyConfig) -> HParams:
        return cls(**{f: jnp.float32(getattr(config, f)) for f in cls.__dataclass_fields__})


@struct.dataclass
class State:
    w: jax.Array  # [dim]
    velocity: jax.Array  # [dim]
    w_true: jax.Array  # [dim]
    key: jax.Array
    hparams: HParams


@dataclasses.dataclass(frozen=True)
class Trainer:
    config: ToyConfig

    def init(self, key: jax.Array, hparams: HParams | None = None) -> State:
        key, key_true = jax.random.split(key)
        dim = self.config.dim
        hp = HParams.from_config(self.config) if hparams is None else hparams
        return State(jnp.zeros(dim), jnp.zeros(dim), jax.random.normal(key_true, (dim,)), key, hp)

    def _step(self, hp: HParams, state: State, _: Any) -> tuple[State, jax.Array]:
        key, key_x, key_y = jax.random.split(state.key, 3)
        x = jax.random.normal(key_x, (self.config.batch, self.config.dim))
        y = x @ state.w_true + hp.noise * jax.random.normal(key_y, (self.config.batch,))
        loss, grad = jax.value_and_grad(lambda w: jnp.mean(jnp.square(x @ w - y)))(state.w)
        velocity = hp.momentum * state.velocity + grad
        return state.replace(w=state.w - hp.lr * velocity, velocity=velocity, key=key), loss

    def _segment(self, hp: HParams, state: State, _: Any) -> tuple[State, dict[str, jax.Array]]:
        state, losses = jax.lax.scan(lambda s, x: self._step(hp, s, x), state, None, self.config.steps_per_segment)
        # one nested entry: the sweep flattens it to "stats/w_norm"
        return state, {
            "loss": jnp.mean(losses),
            "w_err": jnp.sum(jnp.square(state.w - state.w_true)),
            "stats": {"w_norm": jnp.linalg.norm(state.w)},
        }

    def train_segment(self, state: State) -> tuple[State, dict[str, jax.Array]]:
        return self._segment(state.hparams, state, None)

    def train(self, key: jax.Array, hparams: HParams | None = None) -> tuple[State, dict[str, jax.Array]]:
        return jax.lax.scan(lambda s, _: self.train_segment(s), self.init(key, hparams), None, self.config.num_segments)


def make_trainer(config: ToyConfig) -> Trainer:
    return Trainer(config)
