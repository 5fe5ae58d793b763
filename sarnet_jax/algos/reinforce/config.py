"""Typed, validated configuration of the on-policy trainer (REINFORCE with a
learned baseline, or PPO: ``update``).

Two presets (:func:`ic3net_preset`, :func:`sarnet_preset`) give the original
settings; every field can be overridden. Static sizes (``num_envs``,
``episodes_per_update``, ``detach_gap``, ``ppo_epochs``, ``num_minibatches``,
...) are Python ints baked into the compiled program; the float
hyperparameters (``gamma``, ``reward_scale``, ``mean_ratio``, ``value_coeff``, ``entropy_coeff``,
``learning_rate``, ``learning_rate_final``, PPO's ``gae_lambda``, ``clip_eps``, ``value_clip_eps``,
Monte-Carlo control's temperatures and ε) are copied into a traced
:class:`~sarnet_jax.algos.reinforce.state.HParams` pytree in the runner state, so
they can be vmapped for sweeps and are saved with every checkpoint.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from envs.traffic_junction.teacher import TEACHERS as _TEACHER_FNS
from sarnet_jax.algos.td3.config import TeamModel
from sarnet_jax.training.config import (
    Config,
    ConfigError,
    check_choice,
    check_divides,
    check_float,
    check_int,
    check_positive,
    make_env_checked,
    make_model_checked,
)
from sarnet_jax.training.hparams import traced

#: which alive mask selects the trained (slot, step) entries
LOSS_MASKS = ("post", "pre")
#: which alive mask weights the entropy bonus: the loss mask, or the pre-step mask
ENTROPY_MASKS = ("loss", "pre")
#: divisor of the summed loss
NORMALIZERS = ("steps", "alive")
OPTIMIZERS = ("rmsprop", "adam")
#: the update rule: REINFORCE through the rollout, or PPO over stored rollouts
UPDATES = ("reinforce", "ppo", "mc_control")
#: what IC3Net's gate values regress on under Monte-Carlo control (``ReinforceConfig.gate_target``)
GATE_TARGETS = ("team", "own")
#: Monte-Carlo control's regression targets (``ReinforceConfig.q_bootstrap``)
Q_BOOTSTRAPS = ("none", "max", "expected")
#: the privileged teachers a run can imitate (``ReinforceConfig.teacher``): "none" and
#: the names of the traffic junction's registry, :data:`envs.traffic_junction.teacher.TEACHERS`
TEACHERS = ("none", *_TEACHER_FNS)
#: the distributions Monte-Carlo control's imitation term can train (``ReinforceConfig.imitation_target``)
IMITATION_TARGETS = ("boltzmann", "behaviour")
#: the traffic junction's per-step ``info`` keys the trainer reads when present;
#: an environment without them (the particle environments) has every slot alive,
#: no slot completing, and no success metric (:func:`~.train.make_context`)
JUNCTION_INFO = ("alive", "is_completed", "success")


@dataclasses.dataclass(frozen=True)
class ReinforceConfig(Config):
    """REINFORCE with a learned value baseline, or PPO (``update="ppo"``), see
    :mod:`sarnet_jax.algos.reinforce`.

    One *update* = ``episodes_per_update`` whole episodes from each of
    ``num_envs`` environments (``num_envs · episodes_per_update · max_steps``
    env steps), then one optimiser step (REINFORCE) or ``ppo_epochs ·
    num_minibatches`` steps (PPO). One *epoch* = ``updates_per_epoch`` updates;
    the environment's add-rate curriculum advances by epoch. One
    ``train_segment`` = ``epochs_per_segment`` epochs.
    """

    # ------------------------------------------------------------ environment
    #: registered environment name with a discrete action space and one team; the
    #: traffic junction's step ``info`` (alive / is_completed / success) is used when present
    env: str = "tj6"
    #: keyword arguments of the environment factory (e.g. ``num_cars``, ``add_rate_min``)
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    #: the policy (shared by all slots): a registered model with a value head
    model: TeamModel = TeamModel("sarnet")

    # ---------------------------------------------------------------- sizes
    num_envs: int = 50
    #: whole episodes per environment in one update (run one after the other)
    episodes_per_update: int = 1
    updates_per_epoch: int = 10
    num_epochs: int = 1000
    epochs_per_segment: int = 1
    #: stop gradients through the recurrent state before steps detach_gap, 2·detach_gap, ...
    detach_gap: int = 10
    #: environments of the separate evaluation episodes at the end of each segment (0: none)
    eval_envs: int = 100
    #: evaluation actions: the argmax (True) or samples (False) of the policy
    eval_greedy: bool = True

    # ----------------------------------------------------------------- update
    #: ``"reinforce"``: one gradient step through the rollout per update;
    #: ``"ppo"``: the clipped-surrogate PPO update over the stored rollout;
    #: ``"mc_control"``: on-policy Monte-Carlo control — the action logits are
    #: action values Q(s, ·) regressed on the returns of the taken actions, and
    #: the cars act ε-soft Boltzmann on them (``q_temperature``, ``explore_eps``)
    update: str = "reinforce"
    #: PPO: passes over each update's rollout
    ppo_epochs: int = 4
    #: PPO: minibatches per pass, split over the environments (must divide ``num_envs``)
    num_minibatches: int = 1
    #: PPO: split the ``num_envs`` environments into this many shards, each
    #: rolled out and cut into minibatches on its own (its own noise keys and
    #: permutation), the gradients summed over the shards; each shard runs on
    #: a device of its own when this process has that many (data parallelism:
    #: one run on every CPU core, see :mod:`~.ppo`), else the shards are
    #: vmapped on one device with the same numbers. Results depend on the
    #: shard count, not on the devices (1: the unsharded update)
    env_shards: int = 1

    # ------------------------------------------------------------------- loss
    #: ``"post"``: the alive mask returned by the step (IC3Net's off-by-one);
    #: ``"pre"``: the mask the model saw (dead slots' actions are not trained)
    loss_mask: str = "pre"
    #: ``"steps"``: summed loss / env steps (IC3Net); ``"alive"``: / masked entries (a mean)
    normalizer: str = "alive"
    #: standardise the advantages over the trained entries (mean 0, std 1): over
    #: each update's (REINFORCE) or each minibatch's (PPO, its usual setting: True)
    normalize_advantages: bool = False
    #: ``"loss"``: the entropy bonus over the loss mask; ``"pre"``: over the cars the model saw
    entropy_mask: str = "loss"
    #: anneal the entropy weight linearly from ``entropy_coeff`` to ``entropy_final``
    #: over this many updates, then hold it (0: a constant ``entropy_coeff``)
    entropy_anneal_updates: int = 0
    #: adapt the entropy weight (from ``entropy_coeff``) so the policy's mean entropy
    #: tracks ``entropy_target`` (see ``train.next_log_entropy_coeff``)
    adaptive_entropy: bool = False
    #: the first updates train only the value head (policy and entropy terms off)
    value_warmup_updates: int = 0
    #: Monte-Carlo control: anneal ε linearly to ``explore_eps_final`` over this many updates (0: constant)
    explore_anneal_updates: int = 0
    #: Monte-Carlo control: anneal the temperature linearly to ``q_temperature_final``
    #: over this many updates (0: a constant ``q_temperature``)
    q_temperature_anneal_updates: int = 0
    #: Monte-Carlo control with IC3Net's learned gate: the target its values
    #: ``Q_g(s, g)`` regress on. ``"team"``: the team-mean λ-return (the
    #: cooperative stream, ``mean_ratio`` 1), since a car's gate changes what the
    #: *other* cars hear and so its own return hardly depends on it; ``"own"``:
    #: the action's target (``mean_ratio`` of the config)
    gate_target: str = "team"
    #: Monte-Carlo control's regression targets: ``"none"``, the Monte-Carlo
    #: returns; ``"max"``, λ-returns bootstrapped from ``max_a Q`` (Peng's
    #: Q(λ)); ``"expected"``, from the behaviour policy's ``E_a Q`` (expected
    #: SARSA(λ)); λ is ``gae_lambda`` (1: the Monte-Carlo returns again)
    q_bootstrap: str = "none"
    #: linear learning-rate warm-up from ``learning_rate / lr_warmup_updates`` (0: none)
    lr_warmup_updates: int = 0
    #: anneal the learning rate linearly from ``learning_rate`` to ``learning_rate_final``
    #: over this many updates after the value warm-up, then hold it (0: constant)
    lr_anneal_updates: int = 0
    #: a documented deviation, off by default: ``"yield_rule"`` adds an imitation
    #: term toward the traffic junction's centralised yielding rule
    #: (:func:`envs.traffic_junction.teacher.yield_rule`), read from the true state
    #: at the states the learner's own behaviour policy visits (DAgger's labels,
    #: centralised training only: the policy still acts on its observations and
    #: messages). The term is ``imitation_coeff · mean(−log π(a_teacher))`` over
    #: the cars that acted, ``π`` the policy (Monte-Carlo control: the Boltzmann
    #: policy on Q, ``imitation_target``, so it pushes ``Q(s, a_teacher)`` above the
    #: other action); REINFORCE and Monte-Carlo control
    teacher: str = "none"
    #: anneal ``imitation_coeff`` linearly to 0 over this many updates, then hold
    #: it at 0 (0: a constant weight)
    imitation_anneal_updates: int = 0
    #: anneal ``teacher_mix`` linearly to 0 over this many updates, then hold it
    #: at 0 (0: a constant share)
    teacher_mix_anneal_updates: int = 0
    #: Monte-Carlo control: the distribution the imitation term trains.
    #: ``"boltzmann"``: ``softmax(Q/τ)``, whose greedy action evaluation takes;
    #: ``"behaviour"``: the ε-soft behaviour policy the actions were drawn from,
    #: whose floor ``ε/A`` bounds ``−log π_b`` by ``log(A/ε)`` and so flattens the
    #: gradient (by about ``p·A/ε``) exactly where the learner's greedy choice
    #: disagrees most with the teacher (kept for the runs made with it).
    #: REINFORCE imitates its policy either way
    imitation_target: str = "boltzmann"

    # ------------------------------------------------- traced hyperparameters
    gamma: float = traced(0.96)
    #: rewards are multiplied by this before the returns (and GAE) are formed: the
    #: value targets and the value loss scale with it (1: the originals); the logged
    #: returns and rewards stay unscaled
    reward_scale: float = traced(1.0)
    #: λ: 1 = every slot gets the slot-mean return (CommNet), 0 = individual returns (IC3Net)
    mean_ratio: float = traced(0.0)
    value_coeff: float = traced(1.0)
    entropy_coeff: float = traced(0.0)
    #: the entropy weight at the end of the anneal (``entropy_anneal_updates`` > 0)
    entropy_final: float = traced(0.0)
    #: the mean entropy (nats per car and step) the adaptive weight holds
    entropy_target: float = traced(0.1)
    #: step size of the adaptive weight's log per update, per unit relative error
    entropy_coeff_lr: float = traced(0.05)
    learning_rate: float = traced(1e-3)
    #: the learning rate at the end of its anneal (``lr_anneal_updates`` > 0)
    learning_rate_final: float = traced(0.0)
    #: PPO's GAE λ (1: Monte-Carlo returns minus the value, as REINFORCE's advantage);
    #: also the λ of Monte-Carlo control's bootstrapped targets (``q_bootstrap``)
    gae_lambda: float = traced(0.95)
    #: PPO's ratio clip ε: the surrogate uses ``clip(ratio, 1 − ε, 1 + ε)``
    clip_eps: float = traced(0.2)
    #: PPO's value clip: the new value may move ``±value_clip_eps`` from the rollout's
    #: before the clipped error counts (a large value switches the clipping off)
    value_clip_eps: float = traced(0.2)
    #: Monte-Carlo control: Boltzmann temperature of the behaviour policy on Q (reward units)
    q_temperature: float = traced(1.0)
    #: Monte-Carlo control: the temperature at the end of its anneal (``q_temperature_anneal_updates`` > 0)
    q_temperature_final: float = traced(1.0)
    #: Monte-Carlo control: the uniform share of the behaviour policy (every action ≥ ε/A)
    explore_eps: float = traced(0.05)
    #: Monte-Carlo control: ε at the end of its anneal (``explore_anneal_updates`` > 0)
    explore_eps_final: float = traced(0.0)
    #: the imitation term's starting weight (``teacher``; 0 switches it off)
    imitation_coeff: float = traced(0.0)
    #: the weight of a car-step whose teacher action is not 0 (on the junction: the
    #: rule's BRAKEs, about 3 % of the labels) against 1 for action 0 (GAS) inside the
    #: imitation term, a weighted mean (``Σ w·(−log π(a_t)) / Σ w``), so the rare
    #: brakes are not outvoted; 1: the plain mean
    imitation_brake_weight: float = traced(1.0)
    #: DAgger's β, a documented deviation (Monte-Carlo control with a ``teacher``):
    #: the probability that a car executes the teacher's action instead of its own
    #: at a training step (drawn per car and step). The action values still regress
    #: on the returns of the actions executed, so Q sees what yielding earns while
    #: the learner is still a poor driver; evaluation never mixes. 0: the learner
    #: alone (the runs before this option)
    teacher_mix: float = traced(0.0)

    # ------------------------------------------------------- optimiser (static)
    optimizer: str = "adam"
    #: RMSprop's ``decay`` (PyTorch's alpha)
    rms_decay: float = 0.97
    #: RMSprop's second moment bias-corrected as Adam's (PyTorch's and IC3Net's is not)
    rms_bias_correction: bool = False
    #: RMSprop / Adam epsilon (RMSprop: outside the square root)
    optimizer_eps: float = 1e-6
    #: per-variable gradient-norm clip; None: no clipping (both originals)
    max_grad_norm: float | None = None

    # ------------------------------------------------------------ validation
    def validate(self) -> None:
        own = "ReinforceConfig"
        for name in (
            "num_envs",
            "episodes_per_update",
            "updates_per_epoch",
            "num_epochs",
            "epochs_per_segment",
            "detach_gap",
            "ppo_epochs",
            "num_minibatches",
            "env_shards",
        ):
            check_int(getattr(self, name), name, owner=own)
        for name in (
            "eval_envs",
            "entropy_anneal_updates",
            "value_warmup_updates",
            "lr_warmup_updates",
            "lr_anneal_updates",
            "explore_anneal_updates",
            "q_temperature_anneal_updates",
            "imitation_anneal_updates",
            "teacher_mix_anneal_updates",
        ):
            check_int(getattr(self, name), name, minimum=0, owner=own)
        check_divides(self.epochs_per_segment, "epochs_per_segment", self.num_epochs, "num_epochs", owner=own)
        for name in ("eval_greedy", "normalize_advantages", "rms_bias_correction", "adaptive_entropy"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{own}.{name} must be a bool, got {getattr(self, name)!r}")
        check_choice(self.update, "update", UPDATES, owner=own)
        if self.update == "ppo":
            # minibatches are sets of whole environments (their recurrent chunks stay together)
            check_divides(self.num_minibatches, "num_minibatches", self.num_envs, "num_envs", owner=own)
            check_divides(self.env_shards, "env_shards", self.num_envs, "num_envs", owner=own)
            if self.num_envs // self.env_shards % self.num_minibatches:
                raise ConfigError(
                    f"{own}.num_minibatches={self.num_minibatches} must divide the environments of one shard, "
                    f"num_envs / env_shards = {self.num_envs} / {self.env_shards} = {self.num_envs // self.env_shards}"
                )
        elif self.env_shards != 1:
            raise ConfigError(
                f"{own}.env_shards={self.env_shards} needs update='ppo' "
                f"(the {self.update!r} update is not sharded); use env_shards=1"
            )
        check_choice(self.entropy_mask, "entropy_mask", ENTROPY_MASKS, owner=own)
        check_choice(self.loss_mask, "loss_mask", LOSS_MASKS, owner=own)
        check_choice(self.normalizer, "normalizer", NORMALIZERS, owner=own)
        check_choice(self.optimizer, "optimizer", OPTIMIZERS, owner=own)
        check_float(self.gamma, "gamma", low=0.0, high=1.0, owner=own)
        check_positive(self.reward_scale, "reward_scale", owner=own)
        check_float(self.mean_ratio, "mean_ratio", low=0.0, high=1.0, owner=own)
        check_float(self.value_coeff, "value_coeff", low=0.0, owner=own)
        check_float(self.entropy_coeff, "entropy_coeff", low=0.0, owner=own)
        check_float(self.entropy_final, "entropy_final", low=0.0, owner=own)
        check_float(self.learning_rate_final, "learning_rate_final", low=0.0, owner=own)
        check_positive(self.entropy_target, "entropy_target", owner=own)
        check_positive(self.entropy_coeff_lr, "entropy_coeff_lr", owner=own)
        check_positive(self.q_temperature, "q_temperature", owner=own)
        check_positive(self.q_temperature_final, "q_temperature_final", owner=own)
        check_choice(self.q_bootstrap, "q_bootstrap", Q_BOOTSTRAPS, owner=own)
        check_choice(self.gate_target, "gate_target", GATE_TARGETS, owner=own)
        if self.q_bootstrap != "none" and self.update != "mc_control":
            raise ConfigError(
                f"{own}.q_bootstrap={self.q_bootstrap!r} needs update='mc_control' "
                f"(got update={self.update!r}); use q_bootstrap='none'"
            )
        check_float(self.explore_eps, "explore_eps", low=0.0, high=1.0, owner=own)
        check_choice(self.teacher, "teacher", TEACHERS, owner=own)
        check_choice(self.imitation_target, "imitation_target", IMITATION_TARGETS, owner=own)
        check_float(self.imitation_coeff, "imitation_coeff", low=0.0, owner=own)
        check_positive(self.imitation_brake_weight, "imitation_brake_weight", owner=own)
        check_float(self.teacher_mix, "teacher_mix", low=0.0, high=1.0, owner=own)
        if self.teacher_mix > 0 and (self.teacher == "none" or self.update != "mc_control"):
            raise ConfigError(
                f"{own}.teacher_mix={self.teacher_mix} needs a teacher and update='mc_control' (got "
                f"teacher={self.teacher!r}, update={self.update!r}): a policy gradient cannot use actions "
                "its policy did not draw; use teacher_mix=0"
            )
        if self.teacher != "none" and self.update == "ppo":
            raise ConfigError(
                f"{own}.teacher={self.teacher!r} needs update='reinforce' or 'mc_control' (PPO's "
                "re-evaluation stores no teacher labels); use teacher='none' with PPO"
            )
        if self.teacher == "none" and self.imitation_coeff > 0:
            raise ConfigError(
                f"{own}.imitation_coeff={self.imitation_coeff} needs a teacher (one of {TEACHERS[1:]}); "
                "set teacher, or imitation_coeff=0"
            )
        check_float(self.explore_eps_final, "explore_eps_final", low=0.0, high=1.0, owner=own)
        if self.adaptive_entropy and self.entropy_anneal_updates:
            raise ConfigError(
                f"{own}.adaptive_entropy and {own}.entropy_anneal_updates={self.entropy_anneal_updates} "
                "both set the entropy weight; use one (entropy_anneal_updates=0 with the adaptive weight)"
            )
        if self.adaptive_entropy and not self.entropy_coeff > 0:
            raise ConfigError(
                f"{own}.adaptive_entropy needs entropy_coeff > 0 (its starting weight), got {self.entropy_coeff}"
            )
        check_positive(self.learning_rate, "learning_rate", owner=own)
        check_float(self.gae_lambda, "gae_lambda", low=0.0, high=1.0, owner=own)
        check_positive(self.clip_eps, "clip_eps", owner=own)
        check_positive(self.value_clip_eps, "value_clip_eps", owner=own)
        check_float(self.rms_decay, "rms_decay", low=0.0, high=1.0, high_inclusive=False, owner=own)
        check_positive(self.optimizer_eps, "optimizer_eps", owner=own)
        if self.max_grad_norm is not None:
            check_positive(self.max_grad_norm, "max_grad_norm", owner=own)
        if not isinstance(self.model, TeamModel):
            raise ConfigError(f"{own}.model must be a TeamModel, got {type(self.model).__name__}")
        self._validate_env_and_model()

    def _validate_env_and_model(self) -> None:
        from envs.spaces import Discrete

        own = "ReinforceConfig"
        env, _ = make_env_checked(self.env, self.env_kwargs, owner=own)
        if len(env.teams) != 1:
            raise ConfigError(
                f"{own}.env={self.env!r} has teams {list(env.teams)}; the on-policy trainer trains one team "
                "(the traffic junction's 'agents')"
            )
        space = env.action_space(env.teams[0])
        if not isinstance(space, Discrete):
            raise ConfigError(
                f"{own}.env={self.env!r}: action space {space} is not Discrete; the on-policy trainer "
                "samples categorical actions"
            )
        if self.teacher != "none":
            from envs.traffic_junction import TrafficJunction

            if not isinstance(env, TrafficJunction):
                raise ConfigError(
                    f"{own}.teacher={self.teacher!r} is a traffic-junction rule; env={self.env!r} is a "
                    f"{type(env).__name__}"
                )
        spec = self.model
        model = make_model_checked(spec, where=f"{own}.model")
        cfg = model.config
        if model.foreign_width is not None:
            raise ConfigError(
                f"{own}.model.kwargs['foreign_senders']=True reads other teams' hidden states; the on-policy "
                "trainer trains a single team (the cross-team message is a TD3 predator-prey reproduction flag)"
            )
        if getattr(cfg, "gate", None) == "learned" and getattr(cfg, "gate_mode", None) != "sample":
            raise ConfigError(
                f"{own}.model: a learned {spec.name} gate must use gate_mode='sample' under {self.update} "
                "(a gate decided as an action: its log-probability joins the policy loss, or Monte-Carlo "
                f"control regresses its values), got gate_mode={cfg.gate_mode!r}"
            )

    # ------------------------------------------------------------- derived
    @property
    def num_updates(self) -> int:
        return self.num_epochs * self.updates_per_epoch

    @property
    def num_segments(self) -> int:
        return self.num_epochs // self.epochs_per_segment

    @property
    def updates_per_segment(self) -> int:
        return self.epochs_per_segment * self.updates_per_epoch


def _env_max_steps(env: str, env_kwargs: Mapping[str, Any]) -> int:
    import envs

    _, params = envs.make(env, **dict(env_kwargs))
    return int(params.max_steps)


#: IC3Net README's easy command: 5 cars, dim 6, 20 steps, add rate 0.1 → 0.3 over epochs 250 → 1250
IC3NET_EASY = {
    "difficulty": "easy",
    "num_cars": 5,
    "dim": 6,
    "max_steps": 20,
    "add_rate_min": 0.1,
    "add_rate_max": 0.3,
    "curr_start": 250,
    "curr_end": 1250,
}


def ic3net_preset(
    env: str = "traffic_junction",
    env_kwargs: Mapping[str, Any] | None = None,
    model: TeamModel | str = "ic3net",
    **overrides: Any,
) -> ReinforceConfig:
    """IC3Net's trainer (``traffic_junction.md`` §2.4–2.6).

    γ = 1; ``mean_ratio`` 0 for ``ic3net`` (individual returns) and 1 for every
    other model (CommNet's team-averaged returns); the post-step alive mask;
    the summed loss divided by the number of env steps; value coefficient
    0.01; no entropy; RMSprop(lr 1e-3, decay 0.97, eps 1e-6 outside the
    square root), no clipping; 10 updates per epoch over 2000 epochs; detach
    gap 10. IC3Net's batch of 16 processes × ⌈500 / max_steps⌉ episodes becomes
    ``num_envs = 16·⌈500 / max_steps⌉`` environments × one episode (400 × 20
    steps on easy, 208 × 40 on medium, 112 × 80 on hard). ``env_kwargs``
    defaults to the README's easy curriculum (:data:`IC3NET_EASY`) when
    ``env="traffic_junction"``. The ``ic3net`` model defaults to a live learned
    gate sampled as an action (``gate_mode="sample"``), whose log-probability
    joins the policy loss; pass ``TeamModel("ic3net", {"gate": "always"})`` for
    IC3Net's traffic-junction quirk of talking always (``comm_action_one``,
    where the original still trained a gate head that had no effect).
    """
    if env_kwargs is None:
        env_kwargs = dict(IC3NET_EASY) if env == "traffic_junction" else {}
    if isinstance(model, str):
        model = TeamModel(model, {"gate": "learned", "gate_mode": "sample"} if model == "ic3net" else {})
    fields = dict(
        env=env,
        env_kwargs=dict(env_kwargs),
        model=model,
        num_envs=16 * math.ceil(500 / _env_max_steps(env, env_kwargs)),
        episodes_per_update=1,
        updates_per_epoch=10,
        num_epochs=2000,
        detach_gap=10,
        loss_mask="post",
        normalizer="steps",
        gamma=1.0,
        mean_ratio=0.0 if model.name == "ic3net" else 1.0,
        value_coeff=0.01,
        entropy_coeff=0.0,
        learning_rate=1e-3,
        optimizer="rmsprop",
        rms_decay=0.97,
        optimizer_eps=1e-6,
        max_grad_norm=None,
    )
    fields.update(overrides)
    return ReinforceConfig(**fields)


def sarnet_preset(
    env: str = "tj6",
    env_kwargs: Mapping[str, Any] | None = None,
    model: TeamModel | str = "sarnet",
    **overrides: Any,
) -> ReinforceConfig:
    """SARNet's traffic-junction setting (``sarnet_original.md`` §4.4) with its
    bugs fixed: γ 0.96, Adam 1e-3 (eps 1e-8, no clipping), 50 environments,
    returns in time order over whole episodes (individual, cut at the car's
    exit), dead slots masked (the pre-step alive mask), losses averaged over
    the trained entries, 10-step truncated backpropagation, 1000 epochs of 10
    updates (500k episodes). Deviations from the original are listed in
    :mod:`sarnet_jax.algos.reinforce`.
    """
    if isinstance(model, str):
        model = TeamModel(model)
    fields = dict(
        env=env,
        env_kwargs=dict(env_kwargs or {}),
        model=model,
        num_envs=50,
        episodes_per_update=1,
        updates_per_epoch=10,
        num_epochs=1000,
        detach_gap=10,
        loss_mask="pre",
        normalizer="alive",
        gamma=0.96,
        mean_ratio=0.0,
        value_coeff=1.0,
        entropy_coeff=0.0,
        learning_rate=1e-3,
        optimizer="adam",
        optimizer_eps=1e-8,
        max_grad_norm=None,
    )
    fields.update(overrides)
    return ReinforceConfig(**fields)


PRESETS = {"ic3net": ic3net_preset, "sarnet": sarnet_preset}
