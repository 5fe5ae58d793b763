"""The on-policy trainer's state and static context: traced hyperparameters,
the runner state, the per-step records, the :class:`Context` every scan body
reads, and the curriculum's environment parameters.

Shapes: ``T`` episode length, ``K`` episodes per update, ``E`` environments,
``N`` car slots (agents), ``O`` observation width.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax import models
from sarnet_jax.algos.reinforce.config import JUNCTION_INFO, ReinforceConfig
from sarnet_jax.training.config import ConfigError
from sarnet_jax.training.hparams import hparams_class
from sarnet_jax.training.optim import make_optimizer, make_rmsprop
from sarnet_jax.training.resolve import resolve

Tree = Any


# --------------------------------------------------------------------- state
#: the traced hyperparameters (scalars; vmappable for sweeps): one field per
#: :func:`~sarnet_jax.training.hparams.traced` field of :class:`ReinforceConfig`;
#: the PPO ones (``gae_lambda``, ``clip_eps``, ``value_clip_eps``) are carried
#: but unused under REINFORCE
HParams = hparams_class(ReinforceConfig, module=__name__, doc="The on-policy trainer's traced hyperparameters.")


@struct.dataclass
class TrainState:
    """Policy parameters, optimiser state, the number of updates done (int32)
    and the log entropy weight of the adaptive entropy bonus (float32; kept
    at ``log(entropy_coeff)`` and unused unless ``adaptive_entropy``)."""

    params: Tree
    opt_state: Tree
    updates: jax.Array
    log_entropy_coeff: jax.Array


@struct.dataclass
class RunnerState:
    """Everything a run needs to continue: checkpoint this and resume exactly.

    No environment state is carried: every update starts from freshly reset
    environments (the episodes are fixed-length and reset together)."""

    train: TrainState
    hparams: HParams
    key: jax.Array
    #: environment steps taken so far (int32)
    env_steps: jax.Array


@struct.dataclass
class StepCarry:
    """Scan carry of :func:`rollout_step`, batched over ``E`` environments."""

    env_state: Any
    obs: jax.Array  # [E, N, O]
    model_carry: Any  # leaves [E, N, ...]
    t: jax.Array  # int32 step index within the episode


@struct.dataclass
class StepRecord:
    """What one vectorised step stores (leading ``[E]``; stacked ``[T, E, ...]``).

    - ``log_prob``: ``[E, N]`` log-probability of the sampled action, plus the
      gate's for a sampled IC3Net gate (differentiable in training rollouts);
    - ``value``: ``[E, N]`` the baseline; ``entropy``: ``[E, N]`` of the heads;
    - ``action``: ``int32[E, N]``; ``gate``: ``[E, N]`` the gate the model chose
      (IC3Net), or None;
    - ``reward``: ``[E, N]``;
    - ``alive``: ``bool[E, N]`` before the step (what the model saw);
      ``next_alive``: after the step (moves and arrivals);
      ``completed``: the slot's car exited in this step (for an environment
      without the junction's ``info``: ``next_alive`` all True, ``completed``
      all False);
    - ``success``: ``bool[E]`` no crash so far in the episode;
      ``crashes``: ``int32[E]`` crashed cars in this step (both None for an
      environment without ``info["success"]``);
    - stored by a replayable rollout only (PPO re-evaluates from them), else
      None: ``obs``: ``[E, N, O]`` what the model saw; ``act_key``: ``key[E]``
      each environment's policy key of the step (its train-time noise, e.g.
      SARNet's dropout masks, is redrawn from it); ``carry``: the model carry
      the step started from, leaves ``[E, N, ...]``.
    """

    log_prob: jax.Array
    value: jax.Array
    entropy: jax.Array
    action: jax.Array
    gate: jax.Array | None
    reward: jax.Array
    alive: jax.Array
    next_alive: jax.Array
    completed: jax.Array
    success: jax.Array | None
    crashes: jax.Array | None
    obs: jax.Array | None = None
    act_key: jax.Array | None = None
    carry: Any = None
    #: Monte-Carlo control with ``q_bootstrap``: ``[E, N]`` the state's value (:class:`Act`), else None
    bootstrap: jax.Array | None = None
    #: Monte-Carlo control with IC3Net's learned gate: ``[E, N]`` ``Q_g(s, g)`` of the gate decided, else None
    gate_value: jax.Array | None = None
    #: with a ``teacher``: ``int32[E, N]`` the teacher's action in the state the step acted in, and
    #: ``[E, N]`` its log-probability under the acting distribution (differentiable); else None
    teacher_action: jax.Array | None = None
    teacher_log_prob: jax.Array | None = None
    #: Monte-Carlo control with ``teacher_mix``: ``bool[E, N]`` the car-steps the teacher drove
    #: (``action`` is then the teacher's); else None
    teacher_driven: jax.Array | None = None


# ------------------------------------------------------------ static context
@dataclass(frozen=True)
class Context:
    """Static structure shared by the scan bodies (never traced)."""

    config: ReinforceConfig
    env: Any
    env_params: Any
    team: str
    model: models.Model
    num_agents: int
    obs_dim: int
    num_actions: int
    episode_len: int
    optimizer: Any
    #: which of the junction's ``info`` keys (:data:`~.config.JUNCTION_INFO`) the env's step returns
    info_keys: tuple[str, ...] = JUNCTION_INFO
    #: ``teacher(env_state) -> int32[E, N]``, the config's ``teacher`` on this env, or None
    teacher: Callable[[Any], jax.Array] | None = None

    @property
    def has_success(self) -> bool:
        """The environment reports ``info["success"]`` (the traffic junction)."""
        return "success" in self.info_keys

    @property
    def replays_gate(self) -> bool:
        """The model's gate is a sampled action (a learned IC3Net gate), so a
        re-evaluation must replay the stored gate (``apply(..., gate_action=)``)."""
        return getattr(self.model.config, "gate", None) == "learned"

    @property
    def steps_per_update(self) -> int:
        """Environment steps of one update (``E · K · T``)."""
        return self.config.num_envs * self.config.episodes_per_update * self.episode_len


def make_context(config: ReinforceConfig) -> Context:
    resolved = resolve(config)
    env, env_params, team = resolved.env, resolved.env_params, resolved.teams[0]
    model = resolved.models[team]
    n, obs_dim = resolved.team_sizes[team], resolved.obs_dims[team]
    num_actions = int(resolved.action_spaces[team].n)
    # Probe one step (trace only) for the info keys and the model's heads.
    obs_s, state_s = jax.eval_shape(lambda k: env.reset(k, env_params), jax.random.key(0))
    actions = {team: jnp.zeros((n,), jnp.int32)}
    step_s = jax.eval_shape(lambda k, s: env.step(k, s, actions, env_params), jax.random.key(0), state_s)
    # the junction's per-slot masks and success where the env has them; without
    # them every slot is alive, none completes and there is no success metric
    info_keys = tuple(k for k in JUNCTION_INFO if k in step_s[5])
    # model.init runs eagerly here (outside any trace): it is cheap, and the
    # shapes of its parameters feed the probe below
    params_s = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), model.init(jax.random.key(0), obs_dim, num_actions, n)
    )
    out_s = jax.eval_shape(
        lambda p, o, k: model.apply(p, model.initial_carry((), n), o, jnp.ones((n,), bool), k, True)[1],
        params_s,
        obs_s[team],
        jax.random.key(0),
    )
    if out_s.value is None:
        raise ConfigError(
            f"ReinforceConfig.model.name={config.model.name!r} has no value head (ModelOutput.value "
            "is None); the on-policy trainer needs it as the baseline"
        )
    if config.optimizer == "rmsprop":
        optimizer = make_rmsprop(
            config.rms_decay, config.optimizer_eps, config.max_grad_norm, bias_correction=config.rms_bias_correction
        )
    else:
        optimizer = make_optimizer(config.max_grad_norm, eps=config.optimizer_eps)
    teacher = None
    if config.teacher != "none":
        from envs.traffic_junction.teacher import TEACHERS

        teacher = functools.partial(TEACHERS[config.teacher], env)
    return Context(
        config=config,
        env=env,
        env_params=env_params,
        team=team,
        model=model,
        num_agents=n,
        obs_dim=obs_dim,
        num_actions=num_actions,
        episode_len=int(env_params.max_steps),
        optimizer=optimizer,
        info_keys=info_keys,
        teacher=teacher,
    )


def epoch_params(ctx: Context, epoch: jax.Array | int | None) -> Any:
    """The env params at curriculum ``epoch`` (None, or an environment without
    an ``epoch`` parameter: the params unchanged)."""
    if epoch is None or not hasattr(ctx.env_params, "epoch"):
        return ctx.env_params
    return ctx.env_params.replace(epoch=jnp.asarray(epoch, jnp.int32))


def curriculum_params(ctx: Context, updates: jax.Array) -> Any:
    """The env params of the update after ``updates`` updates: the curriculum
    epoch is ``updates // updates_per_epoch``."""
    return epoch_params(ctx, updates // ctx.config.updates_per_epoch)
