"""The on-policy training program: rollout, returns, loss and update in one jit.

One REINFORCE update (:func:`update_step`, the scan body of ``train_segment``;
PPO's update, :func:`~.ppo.ppo_update_step`, shares the rollout, schedules and
metrics):

1. set the curriculum epoch ``updates // updates_per_epoch`` in the env params;
2. inside ``jax.value_and_grad``, roll out ``episodes_per_update`` whole
   episodes from ``num_envs`` freshly reset environments in lockstep
   (:func:`rollout_episode`, a ``lax.scan`` of :func:`rollout_step`), sampling
   actions (and IC3Net's gate) from the current policy with its train-time
   noise on; the model carry starts at zero and is detached every
   ``detach_gap`` steps;
3. returns backwards over the episodes (:func:`~.losses.discounted_returns`),
   advantage ``R − stop_gradient(V)``, the masked REINFORCE + value loss
   (:func:`~.losses.reinforce_loss`), one optimiser step.

The loss is differentiated through the rollout's own forward pass instead of
re-running the model over stored observations: the environment's integer
state carries no tangents, so the backward pass only touches the model, and
the update skips a second forward pass (measured in
``experiments/bench_reinforce.py``). The log-probabilities trained are thus
exactly those the actions were sampled with.

Environments without the traffic junction's ``info`` keys (the particle
environments) run too: every slot is alive, none completes, and the episode
metrics are returns instead of successes (:func:`episode_stats`).

Shapes: ``T`` episode length, ``K`` episodes per update, ``E`` environments,
``N`` car slots (agents), ``O`` observation width.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

import envs
from sarnet_jax import models
from sarnet_jax.algos.reinforce.config import JUNCTION_INFO, ReinforceConfig
from sarnet_jax.algos.reinforce.losses import LossTerms, discounted_returns, gae_advantages, reinforce_loss, total
from sarnet_jax.training.config import ConfigError
from sarnet_jax.training.optim import make_optimizer, make_rmsprop, optimizer_step
from sarnet_jax.training.trainer import traced_from_config

Tree = Any


# --------------------------------------------------------------------- state
@struct.dataclass
class HParams:
    """Traced float hyperparameters (scalars; vmappable for sweeps). The PPO
    ones (``gae_lambda``, ``clip_eps``, ``value_clip_eps``) are carried but
    unused under REINFORCE."""

    gamma: jax.Array
    reward_scale: jax.Array
    mean_ratio: jax.Array
    value_coeff: jax.Array
    entropy_coeff: jax.Array
    entropy_final: jax.Array
    entropy_target: jax.Array
    entropy_coeff_lr: jax.Array
    learning_rate: jax.Array
    learning_rate_final: jax.Array
    gae_lambda: jax.Array
    clip_eps: jax.Array
    value_clip_eps: jax.Array
    q_temperature: jax.Array
    q_temperature_final: jax.Array
    explore_eps: jax.Array
    explore_eps_final: jax.Array

    @classmethod
    def from_config(cls, config: ReinforceConfig) -> HParams:
        return traced_from_config(cls, config)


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
    env, env_params = envs.make(config.env, **dict(config.env_kwargs))
    team = env.teams[0]
    model = models.make(config.model.name, **dict(config.model.kwargs))
    n = int(env.num_agents(team))
    obs_dim = int(env.observation_space(team).shape[0])
    num_actions = int(env.action_space(team).n)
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


# ------------------------------------------------------------------- acting
@struct.dataclass
class Act:
    """What one policy step returns next to the model carry (leading ``[E, N]``
    or one environment's ``[N]``).

    - ``action``: ``int32`` the actions taken;
    - ``log_prob``: their log-probability (plus the gate's for a sampled
      IC3Net gate); ``entropy``: of the heads;
    - ``value``: the baseline ``V(s)`` (Monte-Carlo control: ``Q(s, a)`` of the
      action taken, the regressed quantity);
    - ``gate``: the gate the model chose (IC3Net), or None;
    - ``bootstrap``: Monte-Carlo control with bootstrapped targets
      (``q_bootstrap``): the constant value of the state, ``max_a Q(s, a)`` or
      ``E_{a~behaviour} Q(s, a)``, that the λ-returns bootstrap from; else None.
    """

    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    entropy: jax.Array
    gate: jax.Array | None = None
    bootstrap: jax.Array | None = None


#: ``act(params, carry, obs, alive, key) -> (carry, Act)``
ActFn = Callable[..., tuple[Any, Act]]


def _head_terms(logits: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(log π(action), entropy)`` of a categorical head ``logits: [..., A]``."""
    log_probs = jax.nn.log_softmax(logits, axis=-1)
    log_prob = jnp.take_along_axis(log_probs, action[..., None], axis=-1)[..., 0]
    entropy = -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)
    return log_prob, entropy


def policy_terms(out: models.ModelOutput, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(log π(action), entropy)``, both ``[..., N]``, of the model output
    ``out``: the action head's, plus the gate head's where the gate is a
    sampled action (``out.gate_log_prob``: the log-probability of ``out.gate``)."""
    log_prob, entropy = _head_terms(out.logits, action)
    if out.gate_log_prob is not None:
        # IC3Net's gate is an action head of its own: the joint log-density sums the heads
        log_prob = log_prob + out.gate_log_prob
        gate_lp = jax.nn.log_softmax(out.gate_logits, axis=-1)
        entropy = entropy - jnp.sum(jnp.exp(gate_lp) * gate_lp, axis=-1)
    return log_prob, entropy


def act_policy(
    ctx: Context, train: bool, greedy: bool, params: Tree, carry: Any, obs: jax.Array, alive: jax.Array, key: jax.Array
):
    """One policy step for ``obs: [E, N, O]`` (or one environment's ``[N, O]``).

    ``train=True``: the model's train-time noise (dropout, IC3Net's sampled
    gate) is on and the gate's log-probability and entropy join the action's.
    ``greedy``: argmax actions instead of samples. The model's noise is drawn
    from the first half of ``jax.random.split(key)``, the action from the second."""
    key_model, key_action = jax.random.split(key)
    carry, out = ctx.model.apply(params, carry, obs, alive, key_model, train)
    if greedy:
        action = jnp.argmax(out.logits, axis=-1).astype(jnp.int32)
    else:
        action = jax.random.categorical(key_action, out.logits, axis=-1).astype(jnp.int32)
    log_prob, entropy = policy_terms(out, action)
    return carry, Act(action=action, log_prob=log_prob, value=out.value, entropy=entropy, gate=out.gate)


def behaviour_logits(q: jax.Array, temperature: jax.Array, eps: jax.Array) -> jax.Array:
    """``log((1 − ε)·softmax(Q/τ) + ε/A)``: the ε-soft Boltzmann policy on the
    action values ``q: [..., A]`` (Monte-Carlo control's behaviour policy)."""
    probs = (1.0 - eps) * jax.nn.softmax(q / temperature, axis=-1) + eps / q.shape[-1]
    return jnp.log(probs)


def state_value(q: jax.Array, behaviour: jax.Array, bootstrap: str) -> jax.Array | None:
    """The value of a state that Monte-Carlo control's λ-returns bootstrap
    from, constant in the parameters: ``max_a Q(s, a)`` (``bootstrap="max"``,
    Peng's Q(λ): the targets lean toward the greedy policy's values) or
    ``Σ_a b(a|s)·Q(s, a)`` under the behaviour policy ``behaviour`` (log-probs,
    ``"expected"``: expected SARSA(λ)); None for ``"none"`` (Monte-Carlo
    returns). ``q``, ``behaviour``: ``[..., A]``."""
    if bootstrap == "none":
        return None
    if bootstrap == "max":
        v = jnp.max(q, axis=-1)
    else:
        v = jnp.sum(jnp.exp(behaviour) * q, axis=-1)
    return jax.lax.stop_gradient(v)


def act_mc_control(
    ctx: Context,
    temperature: jax.Array,
    eps: jax.Array,
    params: Tree,
    carry: Any,
    obs: jax.Array,
    alive: jax.Array,
    key: jax.Array,
):
    """One training step of Monte-Carlo control: the model's logits are the
    action values ``Q(s, ·)``; the action is drawn from
    :func:`behaviour_logits`; the returned "value" is ``Q(s, a)`` of the drawn
    action (differentiable), which the value term of the loss regresses on the
    return — a regression whose gradient does not shrink with the action's
    probability, unlike a policy gradient's. Log-probability and entropy are
    the behaviour policy's (diagnostics; the policy term is off); the
    bootstrap is :func:`state_value` under the config's ``q_bootstrap``."""
    key_model, key_action = jax.random.split(key)
    carry, out = ctx.model.apply(params, carry, obs, alive, key_model, True)
    logits = behaviour_logits(out.logits, temperature, eps)
    action = jax.random.categorical(key_action, logits, axis=-1).astype(jnp.int32)
    q_taken = jnp.take_along_axis(out.logits, action[..., None], axis=-1)[..., 0]
    log_prob, entropy = _head_terms(logits, action)
    return carry, Act(
        action=action,
        log_prob=jax.lax.stop_gradient(log_prob),
        value=q_taken,
        entropy=jax.lax.stop_gradient(entropy),
        gate=out.gate,
        bootstrap=state_value(out.logits, logits, ctx.config.q_bootstrap),
    )


def act_fixed(ctx: Context, action: int, params: Tree, carry: Any, obs: jax.Array, alive: jax.Array, key: jax.Array):
    """A constant action for every slot (e.g. the always-GAS baseline); no model."""
    del params, alive, key
    shape = obs.shape[:-1]
    zeros = jnp.zeros(shape, jnp.float32)
    return carry, Act(action=jnp.full(shape, action, jnp.int32), log_prob=zeros, value=zeros, entropy=zeros)


# ------------------------------------------------------------------- rollout
def _detach_every(carry: Any, t: jax.Array, gap: int) -> Any:
    """Stop gradients through ``carry`` before steps ``gap, 2·gap, ...``
    (IC3Net detaches after steps 9, 19, ... with ``detach_gap = 10``)."""
    detach = (t > 0) & (t % gap == 0)
    return jax.tree.map(lambda x: jnp.where(detach, jax.lax.stop_gradient(x), x), carry)


def rollout_step(
    ctx: Context,
    act: ActFn,
    params: Tree,
    env_params: Any,
    carry: StepCarry,
    key: jax.Array,
    replayable: bool = False,
) -> tuple[StepCarry, StepRecord]:
    """One vectorised step of all ``E`` environments (scan body).

    ``replayable`` (static): ``act`` gets one key per environment
    (``key[E]``, split from the step's act key) instead of one for the batch,
    and the record stores the inputs of the step (``obs``, ``act_key``,
    ``carry``), so that a re-evaluation of any subset of the environments
    redraws the same train-time noise (PPO)."""
    key_act, key_env = jax.random.split(key)
    alive = jax.vmap(ctx.env.alive)(carry.env_state)[ctx.team]
    model_carry = _detach_every(carry.model_carry, carry.t, ctx.config.detach_gap)
    start_carry = model_carry
    if replayable:
        key_act = jax.random.split(key_act, alive.shape[0])
    model_carry, out = act(params, model_carry, carry.obs, alive, key_act)
    action = out.action

    env_keys = jax.random.split(key_env, alive.shape[0])
    obs, env_state, rewards, _, _, info = jax.vmap(ctx.env.step, in_axes=(0, 0, 0, None))(
        env_keys, carry.env_state, {ctx.team: action}, env_params
    )
    if ctx.has_success:
        success = info["success"]
        crashes = info["crashes"] if "crashes" in info else jnp.zeros(alive.shape[:1], jnp.int32)
    else:
        success = crashes = None
    record = StepRecord(
        log_prob=out.log_prob,
        value=out.value,
        entropy=out.entropy,
        action=action,
        gate=out.gate,
        bootstrap=out.bootstrap,
        reward=rewards[ctx.team],
        alive=alive,
        next_alive=info["alive"] if "alive" in ctx.info_keys else jnp.ones_like(alive),
        completed=info["is_completed"] if "is_completed" in ctx.info_keys else jnp.zeros_like(alive),
        success=success,
        crashes=crashes,
        obs=carry.obs if replayable else None,
        act_key=key_act if replayable else None,
        carry=start_carry if replayable else None,
    )
    return StepCarry(env_state=env_state, obs=obs[ctx.team], model_carry=model_carry, t=carry.t + 1), record


def rollout_episode(
    ctx: Context, act: ActFn, params: Tree, env_params: Any, key: jax.Array, num_envs: int, replayable: bool = False
) -> StepRecord:
    """One whole episode from ``num_envs`` freshly reset environments, the model
    carry starting at zero; returns the records ``[T, E, ...]`` (``replayable``:
    see :func:`rollout_step`)."""
    key_reset, key_steps = jax.random.split(key)
    obs, env_state = jax.vmap(ctx.env.reset, in_axes=(0, None))(jax.random.split(key_reset, num_envs), env_params)
    start = StepCarry(
        env_state=env_state,
        obs=obs[ctx.team],
        model_carry=ctx.model.initial_carry((num_envs,), ctx.num_agents),
        t=jnp.int32(0),
    )
    body = functools.partial(rollout_step, ctx, act, params, env_params, replayable=replayable)
    _, records = jax.lax.scan(body, start, jax.random.split(key_steps, ctx.episode_len))
    return records


def rollout_episodes(
    ctx: Context,
    act: ActFn,
    params: Tree,
    env_params: Any,
    key: jax.Array,
    num_envs: int,
    num_episodes: int,
    replayable: bool = False,
) -> StepRecord:
    """``num_episodes`` episodes per environment, one after the other,
    concatenated on the time axis: records ``[K·T, E, ...]``."""
    records = jax.lax.map(
        lambda k: rollout_episode(ctx, act, params, env_params, k, num_envs, replayable),
        jax.random.split(key, num_episodes),
    )
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), records)


def episode_mask(episode_len: int, num_episodes: int, num_envs: int) -> jax.Array:
    """``float[K·T, E]``: 0 at the last step of every episode, else 1."""
    last = (jnp.arange(num_episodes * episode_len) % episode_len) == episode_len - 1
    return jnp.broadcast_to(jnp.where(last, 0.0, 1.0)[:, None], (num_episodes * episode_len, num_envs))


def episode_stats(records: StepRecord, episode_len: int) -> dict[str, jax.Array]:
    """Per-episode statistics averaged over the episodes in ``records [K·T, E]``.

    With the traffic junction's success (``records.success`` not None):

    - ``success``: fraction of crash-free episodes (IC3Net's success rate);
    - ``steps_before_first_crash``: mean over episodes of ``Σ_t success_t / T``,
      the number SARNet's training log calls "mean episode success" (the
      fraction of steps before the first crash, ≥ ``success``);
    - ``reward``: episode reward summed over slots; ``crashes``: crashed cars
      per episode (a crash of two cars counts 2);
    - ``cars``: mean number of cars on the grid per step.

    Without it (the particle environments): ``reward``, the episode reward
    summed over slots, and ``return``, the episode reward of one agent (the
    mean over slots)."""
    steps, num_envs = records.reward.shape[:2]
    per_episode = lambda x: x.reshape((steps // episode_len, episode_len, num_envs) + x.shape[2:])
    if records.success is None:
        episode_reward = jnp.sum(per_episode(records.reward), axis=1)  # [K, E, N]
        return {
            "reward": jnp.mean(jnp.sum(episode_reward, axis=-1)),
            "return": jnp.mean(episode_reward),
        }
    success = per_episode(records.success.astype(jnp.float32))
    return {
        "success": jnp.mean(success[:, -1]),
        "steps_before_first_crash": jnp.mean(jnp.mean(success, axis=1)),
        "reward": jnp.mean(jnp.sum(per_episode(records.reward), axis=(1, 3))),
        "crashes": jnp.mean(jnp.sum(per_episode(records.crashes.astype(jnp.float32)), axis=1)),
        "cars": jnp.mean(jnp.sum(records.alive.astype(jnp.float32), axis=-1)),
    }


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
      over the first ``q_temperature_anneal_updates``."""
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
    return Coefficients(
        policy=policy_on,
        entropy=policy_on * entropy,
        learning_rate=lr * lr_scale,
        explore_eps=eps,
        q_temperature=temperature,
    )


# -------------------------------------------------------------------- update
def loss_masks(config: ReinforceConfig, records: StepRecord) -> tuple[jax.Array, jax.Array]:
    """``(mask, entropy_mask)``, float ``[K·T, E, N]``: the trained entries —
    the post-step (``loss_mask="post"``) or pre-step (``"pre"``) alive mask —
    and the entries whose entropy earns the bonus (``entropy_mask="pre"``: the
    pre-step alive mask; ``"loss"``: the loss mask). REINFORCE and PPO."""
    mask = (records.next_alive if config.loss_mask == "post" else records.alive).astype(jnp.float32)
    entropy_mask = records.alive.astype(jnp.float32) if config.entropy_mask == "pre" else mask
    return mask, entropy_mask


def loss_normalizer(
    config: ReinforceConfig, mask: jax.Array, env_steps: int, axis_name: str | None = None
) -> jax.Array:
    """The divisor of a summed loss: the ``env_steps`` the loss covers
    (``normalizer="steps"``, IC3Net) or the number of trained entries
    (``"alive"``, a mean; at least 1; over all shards of ``axis_name`` when
    given). REINFORCE and PPO."""
    if config.normalizer == "steps":
        return jnp.float32(env_steps)
    return jnp.maximum(total(mask, axis_name), 1.0)


def lambda_returns(
    records: StepRecord, values: jax.Array, em: jax.Array, mask: jax.Array, hparams: HParams
) -> tuple[jax.Array, jax.Array]:
    """``(advantages, targets)`` ``[K·T, E, N]`` of :func:`~.losses.gae_advantages`
    on the records' scaled rewards and exits, ``values`` bootstrapping where
    ``mask`` trains them (γ, λ = ``gae_lambda``, ``mean_ratio`` from
    ``hparams``; ``em``: the episode mask). PPO's GAE (``values`` = V) and
    Monte-Carlo control's Q(λ) targets (``values`` = the recorded state values)."""
    return gae_advantages(
        hparams.reward_scale * records.reward,
        values,
        em,
        records.completed,
        mask,
        hparams.gamma,
        hparams.gae_lambda,
        hparams.mean_ratio,
    )


def records_loss(
    config: ReinforceConfig,
    records: StepRecord,
    hparams: HParams,
    episode_len: int,
    coeffs: Coefficients | None = None,
) -> tuple[LossTerms, jax.Array, jax.Array]:
    """The REINFORCE loss of one update's records ``[K·T, E, N]`` (whole
    episodes of ``episode_len`` steps back to back on the time axis).

    Returns ``(terms, returns [K·T, E, N], mask [K·T, E, N])``: the returns
    restart at every episode end and are cut at a slot's exit; the mask is
    the post-step (``loss_mask="post"``) or pre-step (``"pre"``) alive mask;
    the summed loss is divided by the env steps ``K·T·E`` (``normalizer=
    "steps"``) or the number of trained entries (``"alive"``). ``coeffs``
    (default: the schedules at update 0 — no warm-up or anneal in effect when
    none is configured) weighs the policy and entropy terms."""
    coeffs = coefficients(config, hparams, 0) if coeffs is None else coeffs
    steps, num_envs = records.reward.shape[:2]
    em = episode_mask(episode_len, steps // episode_len, num_envs)
    mask, entropy_mask = loss_masks(config, records)
    if records.bootstrap is None:
        returns = discounted_returns(
            hparams.reward_scale * records.reward, em, records.completed, hparams.gamma, hparams.mean_ratio
        )
    else:
        # Monte-Carlo control with bootstrapped targets: the λ-returns of the
        # state values the rollout recorded (λ = gae_lambda), each slot's own
        # value bootstrapping both return streams where it is trained
        _, returns = lambda_returns(records, records.bootstrap, em, mask, hparams)
    normalizer = loss_normalizer(config, mask, steps * num_envs)
    terms = reinforce_loss(
        records.log_prob,
        records.value,
        returns,
        mask,
        records.entropy,
        hparams.value_coeff,
        coeffs.entropy,
        normalizer,
        policy_coeff=coeffs.policy,
        entropy_mask=entropy_mask,
        normalize_advantages=config.normalize_advantages,
    )
    return terms, returns, mask


def update_loss(
    ctx: Context, params: Tree, hparams: HParams, coeffs: Coefficients, env_params: Any, key: jax.Array
) -> tuple[jax.Array, tuple[LossTerms, StepRecord]]:
    """Roll out one update's episodes with ``params`` and return the REINFORCE
    loss (differentiable in ``params``) with its terms and the records."""
    cfg = ctx.config
    if cfg.update == "mc_control":
        act = functools.partial(act_mc_control, ctx, coeffs.q_temperature, coeffs.explore_eps)
    else:
        act = functools.partial(act_policy, ctx, True, False)
    records = rollout_episodes(ctx, act, params, env_params, key, cfg.num_envs, cfg.episodes_per_update)
    terms, _, _ = records_loss(cfg, records, hparams, ctx.episode_len, coeffs)
    return terms.loss, (terms, records)


def update_step(ctx: Context, runner: RunnerState, _: Any = None) -> tuple[RunnerState, dict[str, jax.Array]]:
    """One on-policy update (scan body of ``train_segment``)."""
    train = runner.train
    key, key_roll = jax.random.split(runner.key)
    env_params = curriculum_params(ctx, train.updates)
    coeffs = coefficients(ctx.config, runner.hparams, train.updates, train.log_entropy_coeff)
    (_, (terms, records)), grads = jax.value_and_grad(functools.partial(update_loss, ctx), has_aux=True)(
        train.params, runner.hparams, coeffs, env_params, key_roll
    )
    params, opt_state = optimizer_step(ctx.optimizer, train.params, grads, train.opt_state, coeffs.learning_rate)
    grad_norm = optax.global_norm(grads)
    metrics = update_metrics(ctx, records, terms, grad_norm, coeffs, env_params)
    runner = runner.replace(
        train=next_train_state(ctx, runner, params, opt_state, terms.entropy),
        key=key,
        env_steps=runner.env_steps + ctx.steps_per_update,
    )
    return runner, metrics


def update_metrics(
    ctx: Context, records: StepRecord, terms: Any, grad_norm: jax.Array, coeffs: Coefficients, env_params: Any
) -> dict[str, jax.Array]:
    """The scalars every update reports (REINFORCE, PPO, Monte-Carlo control):
    the training episodes' statistics, the loss terms, the gradient norm, the
    scheduled coefficients, the add rate and IC3Net's talk rate."""
    metrics = {
        **{f"train/{k}": v for k, v in episode_stats(records, ctx.episode_len).items()},
        "loss/total": terms.loss,
        "loss/policy": terms.policy_loss,
        "loss/value": terms.value_loss,
        "entropy": terms.entropy,
        "advantage": terms.mean_advantage,
        "grad_norm": grad_norm,
        "coeff/entropy": coeffs.entropy,
        "coeff/learning_rate": coeffs.learning_rate,
        "coeff/explore_eps": coeffs.explore_eps,
        "coeff/q_temperature": coeffs.q_temperature,
        "add_rate": env_params.add_rate() if hasattr(env_params, "add_rate") else jnp.float32(jnp.nan),
    }
    if records.gate is not None:
        alive = records.alive.astype(jnp.float32)
        metrics["comm_rate"] = jnp.sum(records.gate * alive) / jnp.maximum(jnp.sum(alive), 1.0)
    return metrics


def next_train_state(
    ctx: Context, runner: RunnerState, params: Tree, opt_state: Tree, entropy: jax.Array
) -> TrainState:
    """The train state after one update (REINFORCE or PPO): new parameters
    and optimiser state, one more update, the adapted entropy weight."""
    train = runner.train
    return TrainState(
        params=params,
        opt_state=opt_state,
        updates=train.updates + 1,
        log_entropy_coeff=next_log_entropy_coeff(ctx.config, runner.hparams, train.log_entropy_coeff, entropy),
    )


# -------------------------------------------------------------- evaluation
def evaluate(
    ctx: Context, params: Tree, key: jax.Array, num_envs: int, greedy: bool = True, env_params: Any = None
) -> dict[str, jax.Array]:
    """One episode in ``num_envs`` fresh environments with the deterministic
    model (no dropout, gate argmax) and argmax (``greedy``) or sampled
    actions; returns :func:`episode_stats`."""
    env_params = ctx.env_params if env_params is None else env_params
    act = functools.partial(act_policy, ctx, False, greedy)
    return episode_stats(rollout_episode(ctx, act, params, env_params, key, num_envs), ctx.episode_len)


def evaluate_fixed(
    ctx: Context, action: int, key: jax.Array, num_envs: int, env_params: Any = None
) -> dict[str, jax.Array]:
    """:func:`episode_stats` of one episode in ``num_envs`` environments where
    every car always takes ``action`` (0 = GAS: the no-communication baseline
    a learned policy must beat)."""
    env_params = ctx.env_params if env_params is None else env_params
    act = functools.partial(act_fixed, ctx, action)
    return episode_stats(rollout_episode(ctx, act, None, env_params, key, num_envs), ctx.episode_len)


# --------------------------------------------------------------------- init
def init_runner(ctx: Context, key: jax.Array, hparams: HParams | None = None) -> RunnerState:
    """Fresh runner state: policy parameters, optimiser state, counters."""
    hparams = HParams.from_config(ctx.config) if hparams is None else hparams
    key, key_model = jax.random.split(key)
    params = ctx.model.init(key_model, ctx.obs_dim, ctx.num_actions, ctx.num_agents)
    train = TrainState(
        params=params,
        opt_state=ctx.optimizer.init(params),
        updates=jnp.int32(0),
        log_entropy_coeff=initial_log_entropy_coeff(hparams),
    )
    return RunnerState(train=train, hparams=hparams, key=key, env_steps=jnp.int32(0))


def summarize_segment(
    ctx: Context, runner: RunnerState, updates: dict[str, jax.Array], evaluation: dict[str, jax.Array] | None
) -> dict[str, jax.Array]:
    """Scalars of one segment: update metrics averaged over its updates (every
    update has the same number of episodes, so ``train/success`` is Σ successes
    / Σ episodes as IC3Net logs it), counters, and the evaluation episodes."""
    out = {
        "env_steps": runner.env_steps,
        "updates": runner.train.updates,
        "epoch": runner.train.updates // ctx.config.updates_per_epoch,
        **{k: jnp.mean(v) for k, v in updates.items()},
    }
    if evaluation is not None:
        out.update({f"eval/{k}": v for k, v in evaluation.items()})
    return out
