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
  + 1e-3·mean Σ logits²; Polyak 0.05, Adam 1e-3, per-variable clip 0.5;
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
5. The shared actor of a team takes one Adam step per actor update on the
   mean of its agents' losses (each on that agent's own minibatch), with
   Polyak τ = 0.05, instead of one step per agent with τ/N; one Adam state per
   critic (per agent), one per team actor.
6. The update rounds of a chunk (``chunk_len / update_every``, 2 by default)
   run after the chunk is stored, not interleaved at steps 5 and 10; the
   update-to-data ratio is unchanged.
7. Critic target networks are Polyak-averaged after every critic update (as
   the original), the actor target after every actor update.
8. Steps of a chunk after an episode end (only possible with early
   termination, never in the particle environments) are masked out of the
   losses instead of being trained through a reset; ``(1 − terminated)``
   is applied (the original had no done mask, equivalent for time limits).

Public API: :class:`TD3Config`, :class:`TeamModel`, :func:`make_train`,
:func:`make_trainer` (init / warmup / train_segment / train / evaluate) and
:func:`run` (host loop with checkpoints and logs, used by the CLI).
"""

from sarnet_jax.algos.td3.config import TD3Config, TeamModel
from sarnet_jax.algos.td3.run import load_config, run
from sarnet_jax.algos.td3.train import (
    Chunk,
    HParams,
    RunnerState,
    Trainer,
    make_train,
    make_trainer,
)

__all__ = [
    "Chunk",
    "HParams",
    "RunnerState",
    "TD3Config",
    "TeamModel",
    "Trainer",
    "make_train",
    "load_config",
    "make_trainer",
    "run",
]
