"""Multi-agent recurrent trajectory TD3 (the paper's particle-environment trainer).

Algorithm (``sarnet_original.md`` §4; defaults = the paper's configuration):

- one shared actor per team (any model of :mod:`sarnet_jax.models`; teams may
  use different models), all teams trained at once;
- per-agent twin centralised critics Dense 256 ReLU → GRU 256 → Dense 1 over
  all agents' observations and actions, stacked ``[N, 2]`` and vmapped;
- replay of 10-step chunks aligned with the episodes, each stored with the
  actor and critic recurrent states before and after its first step; the
  online unrolls start from the former, the target unrolls (over the next
  observations) from the latter; no burn-in;
- ``y = r + γ (1 − terminated) min(Q1', Q2')`` with target actions from the
  target actor plus fresh Gumbel noise (τ = 1), bootstrapping through the time
  limit (``truncated``); critic loss MSE + 1e-3·mean Q²; actor update every
  2nd critic update with ``−Q1`` where the agent's own action is a
  reparameterised Gumbel-softmax sample and the others' come from the buffer,
  + 1e-3·mean Σ logits²; Polyak 0.05, Adam 1e-3, per-variable clip 0.5
  (each twin's variables clipped separately, as the original's separate Q1
  and Q2 steps);
- IC3Net's learned gate is sampled (Gumbel) while acting and in the target
  passes, as the actions are; argmax only in evaluation;
- optional prioritised replay (α 0.8, β 0.6) from |δ|;
- ``action_mode="continuous"``: deterministic tanh policy, Gaussian acting
  noise, TD3's clipped Gaussian target smoothing; env action ``(a + 1) / 2``.

Deviations from the original code, each deliberate:

1. LSTM ``(h, c)`` are not swapped between acting steps (original bug): the
   acting recurrence is the training recurrence.
2. Dropout (and any other train-time noise of the model) is off while acting
   and in target passes; it is on only in the actor-loss unroll. Exploration
   comes from the Gumbel (or Gaussian) action noise alone.
3. Target networks start as copies of the online networks (the original
   initialised them independently).
4. Priorities use ``min(|δ1|, |δ2|)``, not the signed errors (which floor most
   priorities at 0.01); mixture ``η max_t + (1 − η) mean_t`` with η = 0.8 (the
   original reused α = 0.8 as η), clipped to [0.01, 2], raised to α.
5. ``actor_update="per_agent"`` (default) is the original's schedule: per
   actor update, the team's agents take one Adam step each in turn (a
   ``lax.scan``; agent p's gradient at the parameters after agent p − 1's
   step, p's own Adam state over the shared parameters, Polyak τ/n after each
   step). The deviation is only that all critics are updated before the
   actors (the original interleaves agent p's critic and actor steps), and
   each agent's Adam state serves its actor steps only (the original shared
   one instance per agent between its Q1, Q2 and actor steps, i.e. the β-power
   counters). ``actor_update="mean"`` takes one step on the mean of the
   agents' losses with τ (about n× less movement per update: Adam's step does
   not scale with the number of losses averaged).
6. The update rounds of a chunk (``chunk_len / update_every``, 2 by default)
   run after the chunk is stored, not interleaved at steps 5 and 10; the
   update-to-data ratio is unchanged.
7. Critic target networks are Polyak-averaged after every critic update (as
   the original), the actor target after every actor update.
8. Steps of a chunk after an episode end (only possible with early
   termination, never in the particle environments) are masked out of the
   losses instead of being trained through a reset; ``(1 − terminated)``
   is applied (the original had no done mask, equivalent for time limits).
9. ``shared_batch=True`` (off by default): one index set per update round
   for all agents instead of one per agent, so the target actors run once
   per round and, with ``actor_update="mean"``, the team's actor unroll too;
   target-action and own-action noise are then drawn once for the shared
   batch. Uniform replay only.
10. ``critic_arch="shared_trunk"`` (off by default): instead of two critics
    per agent, one twin trunk (Dense + GRU over the global input) shared by
    every agent, with a linear head per agent and twin. Each head is trained
    on its agent's loss, the trunk on the sum of the agents' losses. With a
    shared batch the trunk runs once per batch for the targets and the critic
    step instead of once per agent (the actor losses still run it once per
    agent: each puts its own fresh action into the input). The replay keeps
    one trunk state per chunk instead of ``N``.

Public API: :class:`TD3Config`, :class:`TeamModel`, :func:`make_train`,
:func:`make_trainer` (a :class:`~sarnet_jax.training.trainer.Trainer`: init / warmup /
train_segment / train / evaluate) and its registry entry (``spec.SPEC``); the host loop
with checkpoints and logs is :func:`sarnet_jax.runs.run` / :func:`sarnet_jax.runs.train`.
"""

from sarnet_jax.algos.td3.config import TD3Config, TeamModel
from sarnet_jax.algos.td3.state import Chunk, HParams, RunnerState
from sarnet_jax.algos.td3.train import make_train, make_trainer
from sarnet_jax.training.trainer import Trainer

__all__ = [
    "Chunk",
    "HParams",
    "RunnerState",
    "TD3Config",
    "TeamModel",
    "Trainer",
    "make_train",
    "make_trainer",
]
