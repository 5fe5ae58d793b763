"""The on-policy trainer's schedules: the coefficients each update reads
(entropy, learning rate, exploration, temperature), annealed or adapted from
the update count.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax.algos.reinforce.config import ReinforceConfig
from sarnet_jax.algos.reinforce.state import HParams


# ---------------------------------------------------------------- schedules
@struct.dataclass
class Coefficients:
    """The loss weights and learning rate of one update (traced scalars)."""

    policy: jax.Array
    entropy: jax.Array
    learning_rate: jax.Array
    #: Monte-Carlo control's uniform share of the behaviour policy
    explore_eps: jax.Array
    #: Monte-Carlo control's Boltzmann temperature
    q_temperature: jax.Array
    #: the imitation term's weight (``teacher``)
    imitation: jax.Array
    #: DAgger's β: the share of car-steps the teacher drives (``teacher_mix``)
    teacher_mix: jax.Array


def _anneal(start: jax.Array, end: jax.Array, done: jax.Array, length: int) -> jax.Array:
    """``start → end`` linearly over ``length`` steps, ``done`` steps in, then
    held at ``end`` (``start`` when ``length`` is 0)."""
    if length == 0:
        return start
    frac = jnp.minimum(1.0, jnp.asarray(done, jnp.float32) / length)
    return start + frac * (end - start)


def _ramp(updates: jax.Array, length: int) -> jax.Array:
    """``min(1, (updates + 1) / length)``: 1/length at the first update, 1 from
    update ``length − 1`` on (1 when ``length`` is 0)."""
    if length == 0:
        return jnp.float32(1.0)
    return jnp.minimum(1.0, (jnp.asarray(updates, jnp.float32) + 1.0) / length)


#: bounds of the adaptive entropy weight (its log is clipped to these)
ADAPTIVE_ENTROPY_RANGE = (1e-4, 10.0)


def initial_log_entropy_coeff(hparams: HParams) -> jax.Array:
    """``log(entropy_coeff)``, clipped to :data:`ADAPTIVE_ENTROPY_RANGE`."""
    low, high = ADAPTIVE_ENTROPY_RANGE
    return jnp.log(jnp.clip(hparams.entropy_coeff, low, high)).astype(jnp.float32)


def next_log_entropy_coeff(
    config: ReinforceConfig, hparams: HParams, log_coeff: jax.Array, entropy: jax.Array
) -> jax.Array:
    """One step of the adaptive entropy weight (``adaptive_entropy``):
    ``log c ← log c + η·(H* − H)/H*`` with ``H`` the update's mean entropy over
    the entropy mask, ``H*`` = ``entropy_target``, ``η`` = ``entropy_coeff_lr``;
    clipped to :data:`ADAPTIVE_ENTROPY_RANGE`. Below the target the weight
    grows, above it shrinks, so the policy's entropy is held near ``H*``
    instead of the bistable fixed weight (collapse below a threshold weight,
    a near-uniform policy above it). Unchanged when the switch is off."""
    if not config.adaptive_entropy:
        return log_coeff
    low, high = ADAPTIVE_ENTROPY_RANGE
    target = jnp.maximum(hparams.entropy_target, 1e-6)
    step = hparams.entropy_coeff_lr * (target - jax.lax.stop_gradient(entropy)) / target
    return jnp.clip(log_coeff + step, jnp.log(low), jnp.log(high)).astype(jnp.float32)


def coefficients(
    config: ReinforceConfig, hparams: HParams, updates: jax.Array | int, log_entropy_coeff: jax.Array | None = None
) -> Coefficients:
    """The schedules at the update that follows ``updates`` done updates.

    - policy weight: 0 for the first ``value_warmup_updates`` updates (the
      value head fits the returns before the policy moves), then 1;
    - entropy weight: ``entropy_coeff`` → ``entropy_final`` linearly over the
      ``entropy_anneal_updates`` updates after the warm-up, then held (a
      constant ``entropy_coeff`` when the anneal length is 0); 0 during the
      warm-up; with ``adaptive_entropy``, ``exp(log_entropy_coeff)`` (the
      weight :func:`next_log_entropy_coeff` adapts) instead;
    - learning rate: ``learning_rate · min(1, (u + 1) / lr_warmup_updates)``,
      ``u`` counting from the end of the value warm-up (the value-only updates
      run at the full rate); with ``lr_anneal_updates``, ``learning_rate``
      moves linearly to ``learning_rate_final`` over that many updates after
      the warm-up (the ramp multiplies the annealed rate);
    - Monte-Carlo control's ε: ``explore_eps`` → ``explore_eps_final``
      linearly over the first ``explore_anneal_updates`` updates, then held;
      its temperature ``q_temperature`` → ``q_temperature_final`` likewise
      over the first ``q_temperature_anneal_updates``;
    - imitation weight (``teacher``): ``imitation_coeff`` → 0 linearly over the
      first ``imitation_anneal_updates`` updates, then 0 (constant when the
      anneal length is 0); 0 without a teacher;
    - DAgger's β (``teacher_mix``): likewise to 0 over the first
      ``teacher_mix_anneal_updates`` updates; 0 without a teacher or outside
      Monte-Carlo control."""
    u = jnp.asarray(updates, jnp.int32)
    warm = config.value_warmup_updates
    warmed = (u >= warm).astype(jnp.float32)
    # Monte-Carlo control trains only the regression of Q(s, a) (the value term)
    policy_on = warmed * (0.0 if config.update == "mc_control" else 1.0)
    after = jnp.maximum(u - warm, 0)
    if config.adaptive_entropy:
        if log_entropy_coeff is None:
            log_entropy_coeff = initial_log_entropy_coeff(hparams)
        entropy = jnp.exp(log_entropy_coeff)
    else:
        entropy = _anneal(hparams.entropy_coeff, hparams.entropy_final, after, config.entropy_anneal_updates)
    lr_scale = jnp.where(warmed > 0, _ramp(after, config.lr_warmup_updates), 1.0)
    eps = _anneal(hparams.explore_eps, hparams.explore_eps_final, u, config.explore_anneal_updates)
    lr = _anneal(hparams.learning_rate, hparams.learning_rate_final, after, config.lr_anneal_updates)
    temperature = _anneal(hparams.q_temperature, hparams.q_temperature_final, u, config.q_temperature_anneal_updates)
    imitation = _anneal(hparams.imitation_coeff, jnp.float32(0.0), u, config.imitation_anneal_updates)
    mix = _anneal(hparams.teacher_mix, jnp.float32(0.0), u, config.teacher_mix_anneal_updates)
    if config.teacher == "none":
        imitation = jnp.float32(0.0)
    if config.teacher == "none" or config.update != "mc_control":
        mix = jnp.float32(0.0)
    return Coefficients(
        policy=policy_on,
        entropy=policy_on * entropy,
        learning_rate=lr * lr_scale,
        explore_eps=eps,
        q_temperature=temperature,
        imitation=jnp.asarray(imitation, jnp.float32),
        teacher_mix=jnp.asarray(mix, jnp.float32),
    )
