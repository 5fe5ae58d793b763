"""Typed, validated configuration of the recurrent trajectory TD3 trainer.

Defaults are the paper's configuration (``sarnet_original.md`` §4.5):
200 environments, 100-step episodes, 10-step chunks, 1e5-chunk buffer,
learning after 1e4 chunks, one update round every 5 vectorised steps, batch
256 chunks per agent, γ = 0.96, Polyak 0.05, Adam 1e-3, per-variable clip 0.5,
actor delay 2, regularisers 1e-3, Gumbel temperature 1, 5e6 environment steps.

Static sizes (``num_envs``, ``chunk_len``, widths, ...) are Python ints baked
into the compiled program; the float hyperparameters are copied into a traced
:class:`~sarnet_jax.algos.td3.state.HParams` pytree inside the runner state, so
they can be vmapped for sweeps and are saved with every checkpoint.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from sarnet_jax.training.actions import ACTION_MODES
from sarnet_jax.training.config import (
    Config,
    ConfigError,
    TeamModel,
    check_choice,
    check_divides,
    check_float,
    check_int,
    check_positive,
    make_env_checked,
    make_model_checked,
)
from sarnet_jax.training.hparams import traced

__all__ = ["ACTOR_UPDATES", "CRITIC_ARCHS", "TD3Config", "TeamModel"]

#: values of :attr:`TD3Config.actor_update`
ACTOR_UPDATES = ("per_agent", "mean")
#: values of :attr:`TD3Config.critic_arch` (the layouts of :mod:`sarnet_jax.algos.td3.critic`)
CRITIC_ARCHS = ("per_agent", "shared_trunk")


@dataclasses.dataclass(frozen=True)
class TD3Config(Config):
    """Multi-agent recurrent trajectory TD3 (see :mod:`sarnet_jax.algos.td3`)."""

    # ------------------------------------------------------------ environment
    #: registered environment name (``envs.registered()``)
    env: str = "cooperative_navigation"
    #: keyword arguments of the environment factory (e.g. ``num_agents``)
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    #: actor used by every team not listed in ``team_models``
    model: TeamModel = TeamModel("sarnet")
    #: per-team actors, e.g. ``{"predators": TeamModel("sarnet"), "prey": TeamModel("commnet")}``
    team_models: Mapping[str, TeamModel] = dataclasses.field(default_factory=dict)
    #: teams whose actors are never updated (they act with their initial parameters, e.g. an
    #: untrained prey to measure the predators against a prey that does not learn); their critics
    #: train as usual. Empty (every team trains, the paper) by default
    frozen_teams: tuple[str, ...] = ()
    #: ``"discrete"`` (Gumbel-softmax soft vectors, the paper) or ``"continuous"`` (tanh + Gaussian)
    action_mode: str = "discrete"

    # ---------------------------------------------------------------- sizes
    num_envs: int = 200
    #: steps per replay item; must divide the episode length so chunks align with episodes
    chunk_len: int = 10
    #: replay capacity in chunks
    buffer_capacity: int = 100_000
    #: chunks in the buffer before the first update
    learning_starts: int = 10_000
    #: one update round every this many vectorised steps (must divide ``chunk_len``)
    update_every: int = 5
    #: chunks sampled per agent per update
    batch_size: int = 256
    #: critic update rounds per actor update
    policy_delay: int = 2
    #: width of the critics' input layer and GRU
    critic_units: int = 256
    #: how a team's shared actor is stepped per actor update: ``"per_agent"`` (the
    #: original: one Adam step per agent in turn, each agent with its own Adam state
    #: and Polyak τ/n after each step) or ``"mean"`` (one step on the mean of the
    #: agents' losses, Polyak τ)
    actor_update: str = "per_agent"
    #: one sampled index set per update round for all agents (the original samples one
    #: per agent): the target actors run once per round instead of once per agent, and
    #: with ``actor_update="mean"`` the team's actor unroll too (a deviation; uniform
    #: replay only)
    shared_batch: bool = False
    #: the critics' layout: ``"per_agent"`` (the original: twin critics per agent) or
    #: ``"shared_trunk"`` (one twin Dense + GRU trunk over the global input for every
    #: agent, a linear head per agent and twin: with ``shared_batch`` the trunk runs once
    #: per batch instead of once per agent; a deviation, see :mod:`~sarnet_jax.algos.td3.critic`)
    critic_arch: str = "per_agent"
    #: total environment steps (``num_envs`` × vectorised steps), warm-up included
    total_env_steps: int = 5_000_000
    #: chunk rounds (``chunk_len`` vectorised steps + their updates) per ``train_segment``
    segment_chunks: int = 50
    #: environments used by ``evaluate``
    eval_envs: int = 200

    # ------------------------------------------------- traced hyperparameters
    gamma: float = traced(0.96)
    tau: float = traced(0.05)
    actor_lr: float = traced(1e-3)
    critic_lr: float = traced(1e-3)
    #: per-variable gradient-norm clip (static: part of the optimiser)
    max_grad_norm: float = 0.5
    #: coefficient of ``mean Q²`` in the critic loss
    q_reg: float = traced(1e-3)
    #: coefficient of ``mean Σ logits²`` in the actor loss
    logit_reg: float = traced(1e-3)
    gumbel_temperature: float = traced(1.0)
    #: continuous mode: std of the acting noise
    explore_noise: float = traced(0.1)
    #: continuous mode: std and clip of the target-policy smoothing noise
    target_noise: float = traced(0.2)
    target_noise_clip: float = traced(0.5)

    # ---------------------------------------------------------------- replay
    prioritized: bool = False
    per_alpha: float = traced(0.8)
    per_beta: float = traced(0.6)
    #: priority = η·max_t|δ| + (1 − η)·mean_t|δ| (R2D2's mixture)
    per_eta: float = traced(0.8)

    # ------------------------------------------------------------ validation
    def validate(self) -> None:
        own = "TD3Config"
        for name in (
            "num_envs",
            "chunk_len",
            "buffer_capacity",
            "learning_starts",
            "update_every",
            "batch_size",
            "policy_delay",
            "critic_units",
            "total_env_steps",
            "segment_chunks",
            "eval_envs",
        ):
            check_int(getattr(self, name), name, owner=own)
        check_divides(self.update_every, "update_every", self.chunk_len, "chunk_len", owner=own)
        if self.batch_size > self.learning_starts:
            raise ConfigError(
                f"{own}.batch_size={self.batch_size} must not exceed "
                f"{own}.learning_starts={self.learning_starts} (the warm-up fill of the buffer)"
            )
        if self.learning_starts > self.buffer_capacity:
            raise ConfigError(
                f"{own}.learning_starts={self.learning_starts} must not exceed "
                f"{own}.buffer_capacity={self.buffer_capacity}"
            )
        if self.num_envs > self.buffer_capacity:
            raise ConfigError(
                f"{own}.num_envs={self.num_envs} must not exceed {own}.buffer_capacity="
                f"{self.buffer_capacity} (one chunk per environment is written at once)"
            )
        check_choice(self.action_mode, "action_mode", ACTION_MODES, owner=own)
        check_choice(self.actor_update, "actor_update", ACTOR_UPDATES, owner=own)
        check_choice(self.critic_arch, "critic_arch", CRITIC_ARCHS, owner=own)
        check_float(self.gamma, "gamma", low=0.0, high=1.0, owner=own)
        check_float(self.tau, "tau", low=0.0, high=1.0, low_inclusive=False, owner=own)
        for name in ("actor_lr", "critic_lr", "max_grad_norm", "gumbel_temperature"):
            check_positive(getattr(self, name), name, owner=own)
        for name in (
            "q_reg",
            "logit_reg",
            "explore_noise",
            "target_noise",
            "target_noise_clip",
            "per_alpha",
            "per_beta",
        ):
            check_float(getattr(self, name), name, low=0.0, owner=own)
        check_float(self.per_eta, "per_eta", low=0.0, high=1.0, owner=own)
        if not isinstance(self.prioritized, bool):
            raise ConfigError(f"{own}.prioritized must be a bool, got {self.prioritized!r}")
        if not isinstance(self.shared_batch, bool):
            raise ConfigError(f"{own}.shared_batch must be a bool, got {self.shared_batch!r}")
        if self.shared_batch and self.prioritized:
            raise ConfigError(
                f"{own}.shared_batch=True needs prioritized=False: priorities are per agent, a shared batch is not"
            )
        if not isinstance(self.team_models, Mapping) or not all(
            isinstance(v, TeamModel) for v in self.team_models.values()
        ):
            raise ConfigError(f"{own}.team_models must map team names to TeamModel")
        self._validate_env_and_models()
        if self.num_segments < 1:
            raise ConfigError(
                f"{own}.total_env_steps={self.total_env_steps} leaves no full training segment: "
                f"warm-up takes {self.warmup_rounds} chunk rounds of {self.num_envs * self.chunk_len} "
                f"steps and a segment needs {self.segment_chunks} more (segment_chunks)"
            )

    def _validate_env_and_models(self) -> None:
        from envs.spaces import Box

        own = "TD3Config"
        env, params = make_env_checked(self.env, self.env_kwargs, owner=own)
        unknown = sorted(set(self.team_models) - set(env.teams))
        if unknown:
            raise ConfigError(
                f"{own}.team_models has team(s) {unknown} that {self.env!r} does not have; "
                f"its teams are {list(env.teams)}"
            )
        frozen = self.frozen_teams
        if not isinstance(frozen, tuple) or not all(isinstance(t, str) for t in frozen):
            raise ConfigError(f"{own}.frozen_teams must be a tuple of team names, got {frozen!r}")
        if set(frozen) - set(env.teams) or len(set(frozen)) != len(frozen):
            raise ConfigError(
                f"{own}.frozen_teams={list(frozen)} must name distinct teams of {self.env!r}: {list(env.teams)}"
            )
        if set(frozen) == set(env.teams):
            raise ConfigError(f"{own}.frozen_teams={list(frozen)} freezes every team: nothing would train")
        for team in env.teams:
            space = env.action_space(team)
            if not isinstance(space, Box) or len(space.shape) != 1:
                raise ConfigError(
                    f"{own}.env={self.env!r}: team {team!r} has action space {space}; TD3 needs a "
                    "1-D Box of soft action vectors (the particle environments)"
                )
        episode = int(params.max_steps)
        if episode % self.chunk_len != 0:
            raise ConfigError(
                f"{own}.chunk_len={self.chunk_len} must divide the episode length "
                f"max_steps={episode} of {self.env!r} so chunks align with episodes"
            )
        where = {t: f"{own}.team_models[{t!r}]" if t in self.team_models else f"{own}.model" for t in env.teams}
        built = {t: make_model_checked(self.model_for(t), where=where[t]) for t in env.teams}
        for team, model in built.items():
            if model.foreign_width is None:
                continue
            # a cross-team message sums the other teams' hidden states into this team's: same widths
            others = {t: int(m.initial_carry((), 1).h.shape[-1]) for t, m in built.items() if t != team}
            if not others:
                raise ConfigError(
                    f"{where[team]}.kwargs['foreign_senders']=True reads the other teams' hidden states; "
                    f"{self.env!r} has the one team {team!r}"
                )
            wrong = {t: w for t, w in others.items() if w != model.foreign_width}
            if wrong:
                raise ConfigError(
                    f"{where[team]}.kwargs['foreign_senders']=True sums the other teams' hidden states into "
                    f"its {model.foreign_width}-wide messages; team(s) {wrong} have other LSTM widths "
                    "(give them lstm_units the same)"
                )

    # ------------------------------------------------------------- derived
    def model_for(self, team: str) -> TeamModel:
        """The actor spec used for ``team``."""
        return self.team_models.get(team, self.model)

    @property
    def updates_per_chunk(self) -> int:
        return self.chunk_len // self.update_every

    @property
    def warmup_rounds(self) -> int:
        """Chunk rounds collected before learning starts (``learning_starts`` chunks)."""
        return math.ceil(self.learning_starts / self.num_envs)

    @property
    def steps_per_round(self) -> int:
        return self.num_envs * self.chunk_len

    @property
    def num_segments(self) -> int:
        """Full ``train_segment`` calls that fit in ``total_env_steps`` after warm-up."""
        rounds = self.total_env_steps // self.steps_per_round
        return (rounds - self.warmup_rounds) // self.segment_chunks
