"""On-policy acting and rollouts: the policy steps (:func:`act_policy`,
Monte-Carlo control's :func:`act_mc_control`, the constant :func:`act_fixed`),
the lockstep episode rollout (:func:`rollout_episodes`), the episode
statistics and the evaluation episodes.

Shapes: ``T`` episode length, ``K`` episodes per update, ``E`` environments,
``N`` car slots (agents), ``O`` observation width.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from sarnet_jax import models
from sarnet_jax import rollout as rollouts
from sarnet_jax.algos.reinforce.state import Context, StepCarry, StepRecord

Tree = Any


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
    - ``gate_value``: Monte-Carlo control with IC3Net's learned gate: the gate
      head's action value ``Q_g(s, g)`` of the gate decided (differentiable),
      regressed on the same target as ``value``; else None.
    - ``log_probs``: ``[..., A]`` the log-probabilities a teacher's imitation
      term reads (differentiable): the policy's, or Monte-Carlo control's
      ``softmax(Q/τ)`` (its ε-soft behaviour policy with
      ``imitation_target="behaviour"``); None for the constant policy.
    - ``q_values``: Monte-Carlo control: ``[..., A]`` the action values
      ``Q(s, ·)`` (differentiable), from which a step the teacher drives reads
      ``Q(s, a)`` of the executed action; else None.
    - ``teacher_mix``: Monte-Carlo control with a teacher: DAgger's β, the
      probability that :func:`rollout_step` hands each car's action to the
      teacher; None: the learner acts alone.
    """

    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    entropy: jax.Array
    gate: jax.Array | None = None
    bootstrap: jax.Array | None = None
    gate_value: jax.Array | None = None
    log_probs: jax.Array | None = None
    q_values: jax.Array | None = None
    teacher_mix: jax.Array | None = None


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
    return carry, Act(
        action=action,
        log_prob=log_prob,
        value=out.value,
        entropy=entropy,
        gate=out.gate,
        log_probs=jax.nn.log_softmax(out.logits, axis=-1),
    )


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
    *,
    teacher_mix: jax.Array | None = None,
):
    """One training step of Monte-Carlo control: the model's logits are the
    action values ``Q(s, ·)``; the action is drawn from
    :func:`behaviour_logits`; the returned "value" is ``Q(s, a)`` of the drawn
    action (differentiable), which the value term of the loss regresses on the
    return — a regression whose gradient does not shrink with the action's
    probability, unlike a policy gradient's. Log-probability and entropy are
    the behaviour policy's (diagnostics; the policy term is off); the
    bootstrap is :func:`state_value` under the config's ``q_bootstrap``.

    IC3Net's learned gate (``model.set_gate`` not None) is a second action
    with its own values: ``gate_logits`` are ``Q_g(s, ·)`` (index 1 = talk at
    the next step), the gate is drawn from the same ε-soft Boltzmann policy
    on them (key ``fold_in(action key, 1)``) and put into the carry in place
    of the model's own sample, and ``Q_g(s, g)`` is returned as
    ``gate_value``: the two heads share the state's target (one λ-return
    bootstrapped from the action head), as the branches of a factored
    action-value network do. Evaluation takes argmax of both heads.

    ``teacher_mix`` (β, with a teacher) is passed on in the :class:`Act` with
    the action values: :func:`rollout_step` then lets the teacher drive each
    car with probability β and takes ``Q(s, a)`` of the action executed; the
    log-probability and entropy stay those of the learner's own draw."""
    key_model, key_action = jax.random.split(key)
    carry, out = ctx.model.apply(params, carry, obs, alive, key_model, True)
    logits = behaviour_logits(out.logits, temperature, eps)
    action = jax.random.categorical(key_action, logits, axis=-1).astype(jnp.int32)
    q_taken = jnp.take_along_axis(out.logits, action[..., None], axis=-1)[..., 0]
    log_prob, entropy = _head_terms(logits, action)
    gate, gate_value = out.gate, None
    if ctx.model.set_gate is not None:
        gate_behaviour = behaviour_logits(out.gate_logits, temperature, eps)
        choice = jax.random.categorical(jax.random.fold_in(key_action, 1), gate_behaviour, axis=-1)
        gate_value = jnp.take_along_axis(out.gate_logits, choice[..., None], axis=-1)[..., 0]
        gate = choice.astype(jnp.float32)
        carry = ctx.model.set_gate(carry, gate)
    return carry, Act(
        action=action,
        log_prob=jax.lax.stop_gradient(log_prob),
        value=q_taken,
        entropy=jax.lax.stop_gradient(entropy),
        gate=gate,
        bootstrap=state_value(out.logits, logits, ctx.config.q_bootstrap),
        gate_value=gate_value,
        # what the imitation term trains: without the ε floor its gradient does not
        # vanish where Q prefers the other action most (ReinforceConfig.imitation_target)
        log_probs=logits
        if ctx.config.imitation_target == "behaviour"
        else jax.nn.log_softmax(out.logits / temperature, axis=-1),
        q_values=out.logits,
        teacher_mix=teacher_mix,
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


def teacher_driven(out: Act, teacher_action: jax.Array, key: jax.Array) -> tuple[Act, jax.Array]:
    """DAgger's mixture (``teacher_mix``): each car executes ``teacher_action``
    (``int32[E, N]``) with probability ``out.teacher_mix`` (β), else its own
    ``out.action``; the returned :class:`Act` carries the executed action and
    ``Q(s, a)`` of it (``out.q_values``), so the value term regresses the
    action values of what was done. Returns ``(act, driven bool[E, N])``. At β
    = 0 the action and value are the learner's, bit for bit."""
    driven = jax.random.bernoulli(key, out.teacher_mix, out.action.shape)
    action = jnp.where(driven, teacher_action.astype(out.action.dtype), out.action)
    value = jnp.take_along_axis(out.q_values, action[..., None], axis=-1)[..., 0]
    return out.replace(action=action, value=value), driven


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
    model_carry = _detach_every(carry.model_carry, carry.t, ctx.config.detach_gap)
    # the teacher reads the state the cars act in (privileged: training only)
    teacher_action = None if ctx.teacher is None else ctx.teacher(carry.env_state)

    def team_act(params, model_carry, obs, alive, key_act):
        if replayable:
            key_act = jax.random.split(key_act, carry.obs.shape[0])
        model_carry, out = act(params, model_carry, obs[ctx.team], alive[ctx.team], key_act)
        driven = None
        if out.teacher_mix is not None and teacher_action is not None:
            out, driven = teacher_driven(out, teacher_action, jax.random.fold_in(key_act, 2))
        return model_carry, {ctx.team: out.action}, (out, key_act, driven)

    new_carry, tr = rollouts.act_and_step(
        ctx.env, env_params, team_act, params, {ctx.team: carry.obs}, carry.env_state, model_carry, key
    )
    out, key_act, driven = tr.aux
    alive, action, info, rewards = tr.alive[ctx.team], out.action, tr.step.info, tr.step.rewards
    if ctx.has_success:
        success = info["success"]
        crashes = info["crashes"] if "crashes" in info else jnp.zeros(alive.shape[:1], jnp.int32)
    else:
        success = crashes = None
    teacher_log_prob = None
    if teacher_action is not None and out.log_probs is None:
        teacher_action = None  # a constant policy (the always-GAS baseline) learns nothing from labels
    if teacher_action is not None:
        teacher_log_prob = jnp.take_along_axis(out.log_probs, teacher_action[..., None], axis=-1)[..., 0]
    record = StepRecord(
        log_prob=out.log_prob,
        value=out.value,
        entropy=out.entropy,
        action=action,
        gate=out.gate,
        bootstrap=out.bootstrap,
        gate_value=out.gate_value,
        reward=rewards[ctx.team],
        alive=alive,
        next_alive=info["alive"] if "alive" in ctx.info_keys else jnp.ones_like(alive),
        completed=info["is_completed"] if "is_completed" in ctx.info_keys else jnp.zeros_like(alive),
        success=success,
        crashes=crashes,
        obs=carry.obs if replayable else None,
        act_key=key_act if replayable else None,
        carry=model_carry if replayable else None,
        teacher_action=teacher_action,
        teacher_log_prob=teacher_log_prob,
        teacher_driven=driven,
    )
    next_carry = StepCarry(env_state=tr.step.state, obs=tr.step.obs[ctx.team], model_carry=new_carry, t=carry.t + 1)
    return next_carry, record


def rollout_episode(
    ctx: Context, act: ActFn, params: Tree, env_params: Any, key: jax.Array, num_envs: int, replayable: bool = False
) -> StepRecord:
    """One whole episode from ``num_envs`` freshly reset environments, the model
    carry starting at zero; returns the records ``[T, E, ...]`` (``replayable``:
    see :func:`rollout_step`)."""
    key_reset, key_steps = jax.random.split(key)
    obs, env_state = rollouts.reset_envs(ctx.env, env_params, key_reset, num_envs)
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
