"""The on-policy trainer: REINFORCE with a learned value baseline for the
traffic junction, PPO, or on-policy Monte-Carlo control
(``ReinforceConfig.update``), on the traffic junction and on single-team
particle environments with discrete actions.

REINFORCE (``update="reinforce"``, ``traffic_junction.md`` §2.4,
``sarnet_original.md`` §4.4):

- every update rolls out ``episodes_per_update`` whole fixed-length episodes
  from ``num_envs`` environments in lockstep, all reset together, the model
  carry zeroed at each episode start, actions (and IC3Net's sampled gate)
  drawn from the current policy;
- returns backwards per slot with the episode and exit masks
  (:func:`discounted_returns`; ``mean_ratio`` mixes team-averaged and
  individual returns), advantage ``R − stop_gradient(V)``;
- loss ``Σ mask·(−A·Σ_heads log π) + c_v Σ mask·(V − R)² − c_e Σ mask·H``
  divided by the env steps or by the trained entries; the recurrent state is
  detached every ``detach_gap`` steps; one optimiser step per update;
- the add-rate curriculum advances by epoch (``updates_per_epoch`` updates),
  taking effect at the next reset as in the original;
- the model's train-time noise (SARNet's dropout, IC3Net's sampled gate) is on
  in the training rollouts, as the originals acted, and off in evaluation.

The loss is differentiated through the rollout's own forward pass (the
environment's integer state carries no tangents), which a test checks against
the textbook re-run of the model over the stored observations.

PPO (``update="ppo"``, :mod:`~sarnet_jax.algos.reinforce.ppo`) shares the
rollout, the models, the schedules (value warm-up, entropy anneal, learning-rate
warm-up), the loss and entropy masks, the normaliser, the curriculum, the host
loop, checkpoints and sweeps:

- the rollout runs outside the gradient and is stored: observations, the
  pre-step alive mask, actions (and IC3Net's gate), log π_old, V_old, rewards
  and masks, each environment's per-step policy key (the train-time noise,
  e.g. SARNet's dropout, is redrawn identically when re-evaluated), and the
  model carry at every chunk start (every ``detach_gap`` steps);
- GAE(λ) advantages with the value head as baseline, with the masks of the
  returns (:func:`gae_advantages`: episode end, a slot's exit, ``mean_ratio``
  mixing team-mean and individual streams; an untrained value, e.g. of an empty
  slot, is never bootstrapped from); value targets ``A + V_old``; at λ = 1
  they are REINFORCE's returns;
- ``ppo_epochs`` passes × ``num_minibatches`` minibatches of whole
  environments; each minibatch re-runs the model over its chunks from the
  stored carries (truncated backpropagation over ``detach_gap`` steps) and
  takes one optimiser step on ``[c_p·Σ mask·(−min(ρA, clip(ρ, 1±ε)A)) + c_v·Σ
  mask·max((V − G)², (V_clip − G)²) − c_e·Σ emask·H] / normalizer``
  (:func:`ppo_loss`; ``A`` standardised per minibatch with
  ``normalize_advantages=True``, PPO's usual setting);
- traced hyperparameters ``gae_lambda``, ``clip_eps``, ``value_clip_eps`` in
  :class:`HParams`; IC3Net's learned gate is replayed as a stored action, so
  its log-probability joins the action's as in REINFORCE.

Monte-Carlo control (``update="mc_control"``, a deviation from the paper's
REINFORCE, documented in ``experiments/results/tj_diagnosis/README.md``): the
model's action logits are read as action values ``Q(s, ·)``; the cars act
ε-soft Boltzmann on them (:func:`~.train.behaviour_logits`: temperature
``q_temperature``, uniform share ``explore_eps`` annealed to
``explore_eps_final`` over ``explore_anneal_updates``); the loss is the value
term alone, ``Σ mask·(Q(s, a) − R)²`` on the action taken, through the same
rollout, returns and masks as REINFORCE; evaluation is greedy in Q. Why: a
policy gradient moves an action's logit by ``π(1 − π)·A`` in expectation, so
on the junction, where an unneeded brake is heavily punished, every brake logit
collapses before the few states where braking pays (a rear-end merge, a
conflict at the junction) separate; a regression on the taken action's return
keeps a constant-size step for rare actions. With ``q_bootstrap="max"`` the
regression targets are Peng's Q(λ) returns, bootstrapped from ``max_a Q`` of
the next state the rollout recorded (λ = ``gae_lambda``; ``"expected"``: the
behaviour policy's ``E_a Q``, expected SARSA(λ)): the targets follow the
greedy policy the evaluation runs instead of the exploring one, whose random
brakes cause rear-end crashes, and carry less noise than whole-episode returns
(measured: the easy junction learns about twice as fast,
``experiments/results/tj_diagnosis/``). ``q_temperature`` can be annealed to
``q_temperature_final`` over ``q_temperature_anneal_updates``. IC3Net's
learned gate is a second action head under Monte-Carlo control: its logits are
the gate's values ``Q_g(s, ·)``, the gate is drawn from the same ε-soft
Boltzmann policy and written into the carry (``model.set_gate``), and
``Q_g(s, g)`` is regressed on the same target as ``Q(s, a)`` (the factored
heads share the state's λ-return).

Switchable pieces against the collapse, each tested by itself (all off in the
presets): ``normalize_advantages`` (per batch over trained entries),
``entropy_mask="pre"`` (the bonus over the cars the model saw),
``entropy_anneal_updates``/``entropy_final`` (a linear anneal),
``adaptive_entropy`` (the weight adapts to hold ``entropy_target``),
``value_warmup_updates`` (value-only first updates), ``lr_warmup_updates``,
``lr_anneal_updates``/``learning_rate_final`` (a linear learning-rate anneal),
``rms_bias_correction`` (RMSprop without PyTorch's 5.8× first steps).

A privileged teacher (``teacher="yield_rule"``, a labelled deviation, off by
default; REINFORCE and Monte-Carlo control): at every step of the training
rollouts the traffic junction's centralised yielding rule
(:func:`envs.traffic_junction.teacher.yield_rule`) reads the true state and
names its action for every car; the loss adds ``imitation_coeff ·
mean(−log π(a_teacher))`` over the cars that acted (the rule's brakes
weighted by ``imitation_brake_weight`` against 1 for GAS), ``π`` the policy
(Monte-Carlo control: ``softmax(Q/τ)``, or the ε-soft behaviour policy the
cars act from with ``imitation_target="behaviour"``), the weight annealed to 0
over ``imitation_anneal_updates`` (0: constant). The cars still act on
their own observations and messages, so the labels come from the states the
learner visits (DAgger's, with the learner in control from the start) and the
trained policy needs no teacher at execution. Why: on TJ10 no model learns,
from the returns, which car will enter its next cell, while the same network
trained by cross-entropy on the rule's actions reaches 0.67 crash-free in
1000 steps (``experiments/results/tj_diagnosis`` §5); with the teacher at a
constant weight (1, or 16 in the ``tj_fast`` preset), Monte-Carlo control takes
SARNet there to 0.65 crash-free in 8M env steps (3 seeds), yielding in 99.6 %
of the contested states (``experiments/results/tj_fast/``); with the rule's
brakes weighted 16 against GAS (``imitation_brake_weight``, the preset's
since) 0.924 ± 0.042 over 3 seeds at 8M steps and 0.946 ± 0.006 at 12M, the
table's evaluation (paper 0.948;
``experiments/results/sweeps/tj/tj10_brake16`` and ``tj_fast/``). Metrics:
``loss/imitation``, ``coeff/imitation``, ``teacher/agreement``,
``teacher/recall`` (on the car-steps where the rule brakes) and
``teacher/brakes`` (the share of car-steps where it does). With Monte-Carlo
control, ``teacher_mix`` (DAgger's β, annealed over
``teacher_mix_anneal_updates``) also lets the rule drive each car with
probability β at the training steps (``teacher/driven``); the action values
regress on the returns of the actions executed.

Environments without the junction's ``info`` keys (alive / is_completed /
success; e.g. ``simple_spread`` with discrete actions, or ``jaxmarl`` with
``MPE_simple_spread_v3``) have every slot alive, no slot completing, and report
episode returns (``train/reward``, ``train/return``) instead of successes.

Presets: :func:`ic3net_preset` (IC3Net's trainer, faithful including the
post-step alive mask) and :func:`sarnet_preset` (the paper's setting with the
original's bugs fixed).

Deviations of ``sarnet_preset`` from SARNet's code, each deliberate:

1. Returns are in time order (the original never re-reversed its reversed
   return list, so step t got ``R_{T−1−t}``).
2. Updates are episode-aligned: one update per 20-step episode of the 50
   environments (1000 env steps), instead of one per 10-step chunk (500
   steps) whose chunks drifted across episode resets because one step was
   dropped after each update. Two on-policy 10-step updates per episode would
   need each chunk's returns before the episode ends, and a second update
   from the first update's stored carries would be off-policy; so the batch
   is 1000 steps and the gradient is truncated at 10 steps (``detach_gap``).
3. Returns run to the episode end, cut when the slot's car exits (the
   original summed the rewards of whatever occupied the slot within a chunk).
4. Dead slots are masked out (the pre-step alive mask: the actions of the
   cars the model saw); the losses are means over the trained entries.
5. One Adam step per update on ``policy + value`` (value coefficient 1), not
   two separate Adam steps on the two losses.
6. The LSTM ``(h, c)`` are not swapped between steps (the original's bug).
7. The curriculum epoch is ``updates // 10``, i.e. every 10 episodes per
   environment, which is the original's ``⌊train_step / T / 10⌋``.

Metrics of each segment: ``train/success`` (fraction of crash-free training
episodes, sampled actions: the number IC3Net reports),
``train/steps_before_first_crash`` (the fraction of steps before the first
crash: what SARNet's training log calls "mean episode success"),
``eval/success`` and ``eval/steps_before_first_crash`` from ``eval_envs``
separate evaluation episodes (deterministic model, argmax actions by default),
rewards, crashes, losses, entropy, the add rate, IC3Net's ``comm_rate``.
PPO adds ``ppo/approx_kl``, ``ppo/clip_fraction`` and
``ppo/value_clip_fraction`` (means over its minibatches, as its losses).

Public API: :class:`ReinforceConfig`, the presets, :func:`make_train`,
:func:`make_trainer` (a :class:`~sarnet_jax.training.trainer.Trainer`: init /
train_segment / train / evaluate / evaluate_fixed) and its registry entry
(``spec.SPEC``; the host loop with checkpoints and logs is
:func:`sarnet_jax.runs.run` / :func:`sarnet_jax.runs.train`); the losses (:func:`discounted_returns`,
:func:`reinforce_loss`, :func:`gae_advantages`, :func:`ppo_loss`) and PPO's
update (:func:`ppo_update_step`, :class:`PPOBatch`).
"""

from sarnet_jax.algos.reinforce.config import (
    IC3NET_EASY,
    PRESETS,
    ReinforceConfig,
    ic3net_preset,
    sarnet_preset,
)
from sarnet_jax.algos.reinforce.losses import (
    LossTerms,
    PPOLossTerms,
    discounted_returns,
    gae_advantages,
    ppo_loss,
    reinforce_loss,
)
from sarnet_jax.algos.reinforce.ppo import PPOBatch, ppo_update_step
from sarnet_jax.algos.reinforce.state import HParams, RunnerState, StepRecord, TrainState
from sarnet_jax.algos.reinforce.trainer import make_train, make_trainer
from sarnet_jax.training.trainer import Trainer

__all__ = [
    "IC3NET_EASY",
    "PRESETS",
    "HParams",
    "LossTerms",
    "PPOBatch",
    "PPOLossTerms",
    "ReinforceConfig",
    "RunnerState",
    "StepRecord",
    "TrainState",
    "Trainer",
    "discounted_returns",
    "gae_advantages",
    "ic3net_preset",
    "make_train",
    "make_trainer",
    "ppo_loss",
    "ppo_update_step",
    "reinforce_loss",
    "sarnet_preset",
]
