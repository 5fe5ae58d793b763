"""Typed presets for every experiment of the paper.

A :class:`Cell` is one entry of a results table: a trainer config (TD3 for the
particle environments, REINFORCE for traffic junction), the evaluation
protocol, the metric columns, the paper's numbers where they are sourced, and
the environment-step budget per run.

Tables (:data:`TABLES`, :func:`cells`):

- ``table1``: cooperative navigation N = 6 and 10 × SARNet, TarMAC, CommNet,
  IC3Net, MADDPG (recurrent, shared actor): reward, collisions, distance to the
  nearest landmark, occupied landmarks (per agent and episode);
- ``table2``: predator-prey 6 v 2 and 12 v 4 (the predators use the model, the
  prey a CommNet, both trained) → captures per predator per episode; traffic
  junction N = 6, 10, 20 (``tj6``/``tj10``/``tj20``, REINFORCE) → crash-free
  episode fraction;
- ``deception``: physical deception, 4 goal-knowing agents v 2 adversaries
  (the original ``simple_adversary_6``; adversaries CommNet) → success of each
  team and their difference;
- ``memory``: the memory-unit ablation on cooperative navigation N = 6: SARNet
  against SARNet with the memory read from ``m = 0`` (``memory=False``);
- ``attention``: SARNet on cooperative navigation N = 6, whose trained policy
  the attention analysis (Fig. 3 top) records;
- ``fast``: Table 1's cells and Table 2's predator-prey cells with the fast
  TD3 preset (:func:`fast_td3_config`, the quickstart's sizes; cooperative
  navigation trained on the benchmark reward), next to the paper's numbers
  for the same cell (``fast/cn6/sarnet``, ...);
- ``ppo``: Table 1's cells with the fast PPO preset (:func:`fast_ppo_config`,
  the quickstart's algorithm: PPO with discrete actions, not the paper's TD3),
  next to the paper's numbers for the same cell (``ppo/cn6/sarnet``, ...);
- ``tj_fast``: the traffic junction with the Monte-Carlo control preset
  (:func:`fast_tj_config`: action values regressed on Q(λ) targets, not the
  paper's REINFORCE, which collapses to always-GAS): IC3Net's easy junction
  (5 cars, ``easy/<model>``) and the paper's TJ N = 6 (``tj6/<model>``, next to
  the paper's Table 2 numbers), both with IC3Net's add-rate curriculum 0.1 → 0.3
  and evaluated at its final rate.

Budgets. The paper trains every particle run for 5e6 environment steps
(200 environments; :data:`PAPER_BUDGET`) and TJ6 for 500k episodes (1e7
steps). The defaults here (:data:`DEFAULT_BUDGETS`) are sized for a 2-core
CPU: about 3 hours per table with 5 seeds, from a measured throughput of the
TD3 trainer of roughly 340 environment steps per second on cooperative
navigation N = 3 (32 environments, batch 32, shared 2-core CPU); larger teams
are slower, so the N = 10 and 12 v 4 cells run the same budget for longer.
They are 1-2 % of the paper's budget: the resulting numbers are early-training
numbers, and the markdown says so next to each. ``paper_scale=True`` selects
the paper's own sizes and budget instead.

The TD3 presets at reduced budgets keep the paper's update-to-data ratio:
50 environments, one update round every 5 vectorised steps with 64 chunks
(10 steps) per agent = 2.56 sampled transitions per environment step, as the
original's 256 × 10 per 1000 steps.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from collections.abc import Mapping
from typing import Any

from sarnet_jax.evaluate import TJ_EVAL, EvalConfig
from sarnet_jax.training.config import Config
from sarnet_jax.validation import check_int, check_positive

#: (column label, metric key of :func:`sarnet_jax.evaluate.evaluate`)
CN_COLUMNS = (
    ("Reward", "agents/reward"),
    ("Coll.", "agents/collisions"),
    ("Avg. dist.", "agents/min_dist"),
    ("Occ. landmarks", "agents/occupied"),
)
PP_COLUMNS = (("# captures", "predators/captures"),)
TJ_COLUMNS = (("Success (crash-free)", "crash_free"), ("Steps before first crash", "success_steps"))
PD_COLUMNS = (
    ("Team success (steps)", "agents/success"),
    ("Adversary success (steps)", "adversaries/success"),
    ("Deception (fraction diff.)", "deception"),
)

#: model name -> the label the paper uses
MODELS = {"sarnet": "SARNet", "tarmac": "TarMAC", "commnet": "CommNet", "ic3net": "IC3Net", "rmaddpg": "MADDPG"}

#: environment steps per run in the paper (TD3, particle environments)
PAPER_BUDGET = 5_000_000
#: environment steps per run in the paper's TJ6 command (500k episodes of 20 steps)
PAPER_TJ_BUDGET = 10_000_000

#: default per-run budgets (environment steps) of each table at 5 seeds on 2 CPU cores; ``ppo``'s
#: is the quickstart reference's budget and not sized to that time (CN N = 6 SARNet, 2 seeds vmapped,
#: trained 1.28M steps in 7.7 min: ``experiments/results/ppo``; N = 10 is slower)
DEFAULT_BUDGETS = {
    "table1": 50_000,
    "table2": 50_000,
    "deception": 100_000,
    "memory": 100_000,
    "attention": 200_000,
    "fast": 160_000,
    "ppo": 3_840_000,
    "tj_fast": 18_000_000,
}

#: the paper's numbers per (table, cell name, column), from
#: ``shared/reference/paper_results.md`` (the paper's Tables 1 and 2, means; the
#: paper's "±" is undefined there). The particle-environment numbers are the
#: publication-time int()-truncated per-step sums, to be compared with the
#: ``@int`` metrics; the traffic-junction success rates are given as fractions and
#: attached to both success definitions (which one the paper used is ambiguous).
PAPER_NUMBERS: dict[tuple[str, str, str], float] = {}
_TABLE1 = {  # model: (CN6 reward, coll., avg. dist.), (CN10 ...)
    "sarnet": ((-12.39, 11.17, 0.77), (-14.73, 14.5, 0.23)),
    "tarmac": ((-17.16, 16.34, 0.81), (-21.71, 21.4, 0.3)),
    "commnet": ((-23.34, 22.51, 0.81), (-21.31, 21.03, 0.28)),
    "ic3net": ((-16.97, 13.62, 3.35), (-27.67, 27.35, 0.28)),
    "rmaddpg": ((-13.12, 12.11, 1.01), (-20.97, 20.82, 0.14)),
}
_TABLE2_PP = {
    "sarnet": (17.51, 25.34),
    "tarmac": (16.18, 23.33),
    "commnet": (13.14, 18.83),
    "ic3net": (13.22, 17.16),
    "rmaddpg": (13.52, 15.33),
}
_TABLE2_TJ = {
    "sarnet": (74.27, 94.81, 65.65),
    "tarmac": (76.35, 85.94, 59.36),
    "commnet": (77.08, 83.58, 53.71),
    "ic3net": (76.40, 89.82, 56.95),
}
for _m, _rows in _TABLE1.items():
    for _n, _row in zip((6, 10), _rows):
        for (_label, _), _v in zip(CN_COLUMNS, _row):
            PAPER_NUMBERS[("table1", f"cn{_n}/{_m}", _label)] = _v
    for _pp, _v in zip(("pp6v2", "pp12v4"), _TABLE2_PP[_m]):
        PAPER_NUMBERS[("table2", f"{_pp}/{_m}", PP_COLUMNS[0][0])] = _v
for _m, _rates in _TABLE2_TJ.items():
    for _n, _v in zip((6, 10, 20), _rates):
        for _label, _ in TJ_COLUMNS:
            PAPER_NUMBERS[("table2", f"tj{_n}/{_m}", _label)] = _v / 100.0
# the memory and attention cells are table 1's CN6 SARNet configuration
for (_n, _m), _row in {(6, "sarnet"): _TABLE1["sarnet"][0]}.items():
    for (_label, _), _v in zip(CN_COLUMNS, _row):
        PAPER_NUMBERS[("memory", "cn6/sarnet", _label)] = _v
        PAPER_NUMBERS[("attention", "cn6/sarnet", _label)] = _v


@dataclasses.dataclass(frozen=True)
class Cell:
    """One table entry.

    - ``table``/``name``: e.g. ``"table1"``, ``"cn6/sarnet"``;
    - ``algo``: ``"td3"`` or ``"reinforce"``; ``config``: its trainer config;
    - ``eval``: the evaluation protocol; ``columns``: (label, metric key);
    - ``budget``: environment steps per run; ``paper_budget``: the paper's (None: unknown);
    - ``paper``: column label → the paper's number or None (unknown).
    """

    table: str
    name: str
    label: str
    algo: str
    config: Config
    eval: EvalConfig
    columns: tuple[tuple[str, str], ...]
    budget: int
    paper_budget: int | None
    paper: Mapping[str, float | None]
    note: str = ""


# ------------------------------------------------------------ trainer configs
def td3_config(
    env: str,
    env_kwargs: Mapping[str, Any],
    model: str,
    *,
    model_kwargs: Mapping[str, Any] | None = None,
    team_models: Mapping[str, Any] | None = None,
    budget: int,
    quick: bool = False,
    paper_scale: bool = False,
    chunk_len: int = 10,
) -> Config:
    """A TD3 config for ``budget`` environment steps (see module docstring).
    ``chunk_len``: the replayed chunks' length (the paper's 10; it must divide
    the episode length)."""
    from sarnet_jax.algos.td3 import TD3Config, TeamModel

    spec = TeamModel(model, dict(model_kwargs or {}))
    common = dict(
        env=env, env_kwargs=dict(env_kwargs), model=spec, team_models=dict(team_models or {}), chunk_len=chunk_len
    )
    if paper_scale:
        return TD3Config(**common, total_env_steps=budget, prioritized=True)
    if quick:
        return TD3Config(
            **common,
            num_envs=4,
            buffer_capacity=64,
            learning_starts=8,
            batch_size=8,
            segment_chunks=1,
            total_env_steps=4 * chunk_len * 4,
            eval_envs=4,
            critic_units=32,
        )
    num_envs, chunk = 50, chunk_len
    total_chunks = max(1, budget // chunk)
    learning_starts = min(10_000, max(64, total_chunks // 10))
    rounds = budget // (num_envs * chunk)
    warm = math.ceil(learning_starts / num_envs)
    segment_chunks = max(1, (rounds - warm) // 20)
    return TD3Config(
        **common,
        num_envs=num_envs,
        buffer_capacity=max(learning_starts, min(100_000, total_chunks)),
        learning_starts=learning_starts,
        batch_size=64,
        update_every=5,
        segment_chunks=segment_chunks,
        total_env_steps=budget,
        eval_envs=num_envs,
    )


def _on_policy_model(model: str, gate: str, where: str) -> Any:
    """The team model of an on-policy preset: IC3Net's gate ``"always"`` (forced
    on) or ``"learned"`` (a sampled gate action); other models ignore ``gate``.
    ``where`` names the preset in the error for another ``gate``."""
    from sarnet_jax.algos.td3 import TeamModel

    if gate not in ("always", "learned"):
        raise ValueError(f"{where}: gate must be 'always' or 'learned', got {gate!r}")
    kwargs = {}
    if model == "ic3net":
        kwargs = {"gate": "always"} if gate == "always" else {"gate": "learned", "gate_mode": "sample"}
    return TeamModel(model, kwargs)


def reinforce_config(
    env: str, model: str, *, budget: int, quick: bool = False, paper_scale: bool = False, gate: str = "always"
) -> Config:
    """SARNet's REINFORCE setting (:func:`~sarnet_jax.algos.reinforce.sarnet_preset`)
    for ``budget`` environment steps. IC3Net's gate: ``"always"`` (forced on,
    IC3Net's ``comm_action_one`` for the traffic junction, as the paper's
    numbers were made) or ``"learned"`` (a sampled gate action)."""
    from sarnet_jax.algos.reinforce import sarnet_preset

    spec = _on_policy_model(model, gate, "reinforce_config")
    if quick:
        return sarnet_preset(env=env, model=spec, num_envs=4, updates_per_epoch=2, num_epochs=2, eval_envs=4)
    base = sarnet_preset(env=env, model=spec)
    epochs = _epochs_for(base, budget)
    if paper_scale:
        return base.replace(num_epochs=epochs)
    return base.replace(num_epochs=epochs, epochs_per_segment=_segment_epochs(epochs))


def _steps_per_update(config: Config) -> int:
    """Environment steps of one update of an on-policy (REINFORCE / PPO) config."""
    import envs

    _, params = envs.make(config.env, **dict(config.env_kwargs))
    return config.num_envs * config.episodes_per_update * int(params.max_steps)


def _epochs_for(config: Config, budget: int) -> int:
    """Whole epochs of an on-policy config within ``budget`` environment steps (at least one)."""
    return max(1, budget // (_steps_per_update(config) * config.updates_per_epoch))


def env_steps_of(config: Config) -> int:
    """Environment steps per seed a TD3 or REINFORCE config trains for
    (TD3: its whole rounds, warm-up included)."""
    if hasattr(config, "total_env_steps"):
        rounds = config.warmup_rounds + config.num_segments * config.segment_chunks
        return rounds * config.steps_per_round
    return config.num_segments * config.updates_per_segment * _steps_per_update(config)


# ------------------------------------------------------------------ tables
TABLES = ("table1", "table2", "deception", "memory", "attention", "fast", "ppo", "tj_fast")
#: which paper table a ``fast`` or ``ppo`` cell's numbers come from
_FAST_PAPER = {"cn": "table1", "pp": "table2"}


def _paper(table: str, name: str, columns: tuple[tuple[str, str], ...]) -> dict[str, float | None]:
    if table in ("fast", "ppo"):  # a fast preset stands next to the paper's number for its cell
        table = _FAST_PAPER[name[:2]]
        name = re.sub(r"-(trunk|shaped|origprey|fixedprey)$", "", name)
    elif table == "tj_fast":  # the junction cells' paper numbers are Table 2's (none for easy)
        # a value-scaled row (with or without TarMAC's head layer) stands next to its model's;
        # so does a row at fewer environments per update, with or without the teacher
        name = re.sub(r"-envs\d+(-teacher(-w64(-curr4m|-fixed(-b[\d.]+-lr[\d.]+e\d+)?)?|-pool\w+)?)?$", "", name)
        table, name = "table2", name.removesuffix(f"-head{TJ_HEAD_UNITS}").removesuffix("-scaled")
    return {label: PAPER_NUMBERS.get((table, name, label)) for label, _ in columns}


#: what every ``fast`` cell's note says
FAST_NOTE = "fast TD3 preset (fast_td3_config: 32 envs, update every step, batch 32, widths 64, critic 64)"
#: what the fast table's ``*-trunk`` cells change on the fast preset
FAST_TRUNK = {"critic_arch": "shared_trunk", "shared_batch": True}
FAST_TRUNK_NOTE = (
    "one shared-trunk critic (a twin Dense + GRU over the global input, a linear head per agent and twin) "
    "on one shared batch per update round, instead of per-agent twin critics on per-agent batches"
)
#: what the fast table's ``pp*/<model>-origprey`` cells change on the fast preset
ORIGPREY_NOTE = (
    "prey: CommNet at the fast widths, trained alongside, with the original code's cross-team message "
    "(foreign_senders: each prey's message also sums every predator's hidden state, over the prey team's "
    "size - 1; a CommNet predator team likewise sums the prey's), as the paper's numbers were made"
)
#: what the fast table's ``pp*/<model>-fixedprey`` cells change on the fast preset (a diagnostic, not the paper's setup)
FIXEDPREY_NOTE = (
    "prey: CommNet never trained (frozen_teams: it acts with its initial parameters), a diagnostic of the "
    "predators' learning without the arms race; not the paper's setup, where the prey trains alongside"
)
#: the ``pp*/<model>-shaped`` cells' ``distance_shaping`` (upstream MPE's ``simple_tag`` weight)
PP_DISTANCE_SHAPING = 0.1
#: what every ``ppo`` cell's note says
PPO_NOTE = (
    "PPO, not the paper's TD3 (fast_ppo_config: discrete actions, 64 envs, widths 64; "
    "trained on the benchmark reward plus the coverage term)"
)


#: the particle-environment protocol: 800 episodes, also the publication-time
#: int()-truncated sums (``@int`` metrics, the ones the paper's numbers are)
MPE_EVAL = EvalConfig(truncate=True)


def _eval(quick: bool, base: EvalConfig = MPE_EVAL) -> EvalConfig:
    return EvalConfig(num_envs=4, num_rounds=1, truncate=base.truncate) if quick else base


def cells(
    table: str,
    *,
    budget: int | None = None,
    quick: bool = False,
    paper_scale: bool = False,
    models: tuple[str, ...] | None = None,
) -> list[Cell]:
    """Every cell of ``table`` (one of :data:`TABLES`).

    ``budget``: environment steps per run (default :data:`DEFAULT_BUDGETS`, or
    the paper's with ``paper_scale``); ``quick``: tiny smoke-test sizes;
    ``models``: restrict to these model names (default all five)."""
    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}; expected one of {TABLES}")
    chosen = tuple(MODELS) if models is None else tuple(models)
    for m in chosen:
        if m not in MODELS:
            raise ValueError(f"unknown model {m!r} in models; expected names from {list(MODELS)}")
    if budget is None:
        budget = PAPER_BUDGET if paper_scale else DEFAULT_BUDGETS[table]
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"budget must be a positive int of environment steps, got {budget!r}")
    td3 = lambda env, kw, m, **more: td3_config(env, kw, m, budget=budget, quick=quick, paper_scale=paper_scale, **more)
    out: list[Cell] = []

    def add(
        name: str,
        label: str,
        algo: str,
        config: Config,
        ev: EvalConfig,
        columns,
        paper_budget: int | None,
        note: str = "",
    ) -> None:
        # quick mode ignores the budget: record the steps its tiny config really takes
        steps = env_steps_of(config) if quick else budget
        out.append(
            Cell(
                table,
                name,
                label,
                algo,
                config,
                _eval(quick, ev),
                columns,
                steps,
                paper_budget,
                _paper(table, name, columns),
                note,
            )
        )

    if table == "table1":
        for n in (6, 10):
            for m in chosen:
                add(
                    f"cn{n}/{m}",
                    f"CN N={n} {MODELS[m]}",
                    "td3",
                    td3("cooperative_navigation", {"num_agents": n}, m),
                    MPE_EVAL,
                    CN_COLUMNS,
                    PAPER_BUDGET,
                )
    elif table == "table2":
        prey = _prey_model()
        for p, q in ((6, 2), (12, 4)):
            for m in chosen:
                add(
                    f"pp{p}v{q}/{m}",
                    f"PP {p}v{q} {MODELS[m]}",
                    "td3",
                    td3("predator_prey", {"num_predators": p, "num_prey": q}, m, team_models={"prey": prey}),
                    MPE_EVAL,
                    PP_COLUMNS,
                    PAPER_BUDGET,
                    "prey: CommNet, trained alongside",
                )
        tj_note = "categorical actions at evaluation (as the original); the paper's TJ10/TJ20 budgets are unknown"
        for n in (6, 10, 20):
            for m in chosen:
                # IC3Net's traffic-junction runs force the gate on (its ``comm_action_one``)
                add(
                    f"tj{n}/{m}",
                    f"TJ N={n} {MODELS[m]}",
                    "reinforce",
                    reinforce_config(f"tj{n}", m, budget=budget, quick=quick, paper_scale=paper_scale),
                    TJ_EVAL,
                    TJ_COLUMNS,
                    PAPER_TJ_BUDGET if n == 6 else None,
                    tj_note + ("; IC3Net's gate forced on, as IC3Net's own junction runs" if m == "ic3net" else ""),
                )
                if m == "ic3net":
                    add(
                        f"tj{n}/ic3net-learned-gate",
                        f"TJ N={n} IC3Net (learned gate)",
                        "reinforce",
                        reinforce_config(
                            f"tj{n}", m, budget=budget, quick=quick, paper_scale=paper_scale, gate="learned"
                        ),
                        TJ_EVAL,
                        TJ_COLUMNS,
                        PAPER_TJ_BUDGET if n == 6 else None,
                        tj_note + "; the gate sampled as an action (not how the paper's numbers were made)",
                    )
    elif table == "deception":
        for m in chosen:
            add(
                f"pd4v2/{m}",
                f"PD 4v2 {MODELS[m]}",
                "td3",
                td3(
                    "physical_deception",
                    {"num_agents": 4, "num_adversaries": 2},
                    m,
                    team_models={"adversaries": _prey_model()},
                ),
                MPE_EVAL,
                PD_COLUMNS,
                PAPER_BUDGET,
                "adversaries: CommNet, trained alongside",
            )
    elif table == "memory":
        for memory in (True, False):
            name = "sarnet" if memory else "sarnet-no-memory"
            add(
                f"cn6/{name}",
                f"CN N=6 SARNet{'' if memory else ' (no memory)'}",
                "td3",
                # the full model keeps SARNet's default kwargs, so this cell's config is table1's
                # cn6/sarnet exactly and ``experiments.tables.merge`` can reuse a run of either
                td3(
                    "cooperative_navigation",
                    {"num_agents": 6},
                    "sarnet",
                    model_kwargs={} if memory else {"memory": False},
                ),
                MPE_EVAL,
                CN_COLUMNS,
                PAPER_BUDGET,
            )
    elif table == "fast":  # the fast presets of Table 1 and of Table 2's predator-prey
        fast = lambda env, kw, m, **more: fast_td3_config(env, kw, m, budget=budget, quick=quick, **more)
        for n in (6, 10):
            for m in chosen:
                add(
                    f"cn{n}/{m}",
                    f"CN N={n} {MODELS[m]} (fast)",
                    "td3",
                    fast("cooperative_navigation", {"num_agents": n}, m),
                    MPE_EVAL,
                    CN_COLUMNS,
                    PAPER_BUDGET,
                    FAST_NOTE + "; trained on the benchmark reward",
                )
        prey, prey_x = _prey_model(), _prey_model(cross_team=True)
        for p, q in ((6, 2), (12, 4)):
            for m in chosen:
                add(
                    f"pp{p}v{q}/{m}",
                    f"PP {p}v{q} {MODELS[m]} (fast)",
                    "td3",
                    fast("predator_prey", {"num_predators": p, "num_prey": q}, m, team_models={"prey": prey}),
                    MPE_EVAL,
                    PP_COLUMNS,
                    PAPER_BUDGET,
                    FAST_NOTE + "; prey: CommNet, trained alongside",
                )
                add(
                    f"pp{p}v{q}/{m}-shaped",
                    f"PP {p}v{q} {MODELS[m]} (fast, shaped)",
                    "td3",
                    fast(
                        "predator_prey",
                        {"num_predators": p, "num_prey": q, "distance_shaping": PP_DISTANCE_SHAPING},
                        m,
                        team_models={"prey": prey},
                    ),
                    MPE_EVAL,
                    PP_COLUMNS,
                    PAPER_BUDGET,
                    FAST_NOTE + "; prey: CommNet, trained alongside; predators trained with "
                    f"-{PP_DISTANCE_SHAPING} × (distance to the nearest prey) added to their reward "
                    "(upstream MPE's shape option; the benchmark is unchanged)",
                )
                add(
                    f"pp{p}v{q}/{m}-origprey",
                    f"PP {p}v{q} {MODELS[m]} (fast, the original's cross-team CommNet)",
                    "td3",
                    _cross_team(
                        fast("predator_prey", {"num_predators": p, "num_prey": q}, m, team_models={"prey": prey_x})
                    ),
                    MPE_EVAL,
                    PP_COLUMNS,
                    PAPER_BUDGET,
                    FAST_NOTE + "; " + ORIGPREY_NOTE,
                )
                add(
                    f"pp{p}v{q}/{m}-fixedprey",
                    f"PP {p}v{q} {MODELS[m]} (fast, untrained prey)",
                    "td3",
                    fast("predator_prey", {"num_predators": p, "num_prey": q}, m, team_models={"prey": prey}).replace(
                        frozen_teams=("prey",)
                    ),
                    MPE_EVAL,
                    PP_COLUMNS,
                    PAPER_BUDGET,
                    FAST_NOTE + "; " + FIXEDPREY_NOTE,
                )
        # every plain cell again with the shared-trunk critic on a shared batch (the compute deviation)
        for cell in [c for c in out if "-" not in c.name]:
            add(
                f"{cell.name}-trunk",
                cell.label.replace("(fast)", "(fast, shared trunk)"),
                "td3",
                cell.config.replace(**FAST_TRUNK),
                MPE_EVAL,
                cell.columns,
                PAPER_BUDGET,
                cell.note + "; " + FAST_TRUNK_NOTE,
            )
    elif table == "ppo":  # Table 1's cells with the fast PPO preset
        for n in (6, 10):
            for m in chosen:
                add(
                    f"cn{n}/{m}",
                    f"CN N={n} {MODELS[m]} (PPO)",
                    "reinforce",
                    fast_ppo_config({"num_agents": n}, m, budget=budget, quick=quick),
                    MPE_EVAL,
                    CN_COLUMNS,
                    PAPER_BUDGET,
                    PPO_NOTE,
                )
    elif table == "tj_fast":  # the traffic junction with the Monte-Carlo control preset
        # the paper gives TJ6's budget only (1e7 env steps); TJ10/TJ20 train the same table budget
        junctions = (
            ("easy", "TJ easy N=5", "traffic_junction", EASY_JUNCTION, None),
            ("tj6", "TJ N=6", "tj6", {}, PAPER_TJ_BUDGET),
            ("tj10", "TJ N=10", "tj10", {}, None),
            ("tj20", "TJ N=20", "tj20", {}, None),
        )
        for cell, label, env_name, kwargs, paper_budget in junctions:
            for m in chosen:
                # the value-scaled preset of this junction and model, with a row's further deviations
                scaled = functools.partial(
                    fast_tj_config, env_name, kwargs, m, budget=budget, quick=quick, value_scale=TJ_VALUE_SCALE
                )
                note = TJ_FAST_NOTE + ("; IC3Net's gate forced on" if m == "ic3net" else "")
                add(
                    f"{cell}/{m}",
                    f"{label} {MODELS[m]} (MC control)",
                    "reinforce",
                    fast_tj_config(env_name, kwargs, m, budget=budget, quick=quick),
                    TJ_EVAL,
                    TJ_COLUMNS,
                    paper_budget,
                    note,
                )
                add(
                    f"{cell}/{m}-scaled",
                    f"{label} {MODELS[m]} (MC control, value scale {TJ_VALUE_SCALE})",
                    "reinforce",
                    scaled(),
                    TJ_EVAL,
                    TJ_COLUMNS,
                    paper_budget,
                    scaled_note := note
                    + f"; rewards and Boltzmann temperature × {TJ_VALUE_SCALE} (value_scale: the same behaviour "
                    "policy, 10× larger value steps)",
                )
                if m == "tarmac":
                    add(
                        f"{cell}/tarmac-scaled-head{TJ_HEAD_UNITS}",
                        f"{label} TarMAC (MC control, value scale {TJ_VALUE_SCALE}, a {TJ_HEAD_UNITS}-unit head layer)",
                        "reinforce",
                        scaled(head_units=TJ_HEAD_UNITS),
                        TJ_EVAL,
                        TJ_COLUMNS,
                        paper_budget,
                        head_note := note
                        + f"; rewards and Boltzmann temperature × {TJ_VALUE_SCALE}; the action values through a "
                        f"{TJ_HEAD_UNITS}-unit ReLU layer (head_units, SARNet's action-unit counterpart)",
                    )
                if paper_budget is None and cell != "easy":  # TJ10 / TJ20: TJ6's env steps per update
                    envs_k = tj_update_envs(env_name)
                    head = TJ_HEAD_UNITS if m == "tarmac" else 0
                    row = f"{m}-scaled" + (f"-head{head}" if head else "") + f"-envs{envs_k}"
                    add(
                        f"{cell}/{row}",
                        f"{label} {MODELS[m]} (MC control, value scale {TJ_VALUE_SCALE}"
                        + (f", a {head}-unit head layer" if head else "")
                        + f", {envs_k} envs)",
                        "reinforce",
                        scaled(head_units=head, num_envs=envs_k),
                        TJ_EVAL,
                        TJ_COLUMNS,
                        paper_budget,
                        # the scaled (head) row's note, with this row's environment count
                        (head_note if head else scaled_note).replace(
                            f"fast_tj_config: {FAST_TJ['num_envs']} envs", f"fast_tj_config: {envs_k} envs", 1
                        )
                        + f"; {envs_k} envs per update (TJ6's {TJ_UPDATE_STEPS} env steps per update: "
                        f"{FAST_TJ['num_envs'] // envs_k}× the updates of {FAST_TJ['num_envs']} envs)",
                    )
                    # the teacher row, then the same at actor widths 64 and (CommNet, IC3Net) with pooled messages
                    teacher_label = (
                        f"{label} {MODELS[m]} (MC control, value scale {TJ_VALUE_SCALE}"
                        + (f", a {head}-unit head layer" if head else "")
                        + f", {envs_k} envs, imitation of the yielding rule"
                    )
                    teacher_note = (
                        (head_note if head else scaled_note).replace(
                            f"fast_tj_config: {FAST_TJ['num_envs']} envs", f"fast_tj_config: {envs_k} envs", 1
                        )
                        + f"; {envs_k} envs per update; a privileged teacher: a cross-entropy toward the "
                        f"centralised yielding rule's actions at the visited states, a constant weight "
                        f"{TJ_IMITATION_COEFF} (training only), the rule's brakes weighted "
                        f"{TJ_IMITATION_BRAKE_WEIGHT}× inside it, and the route id as a one-hot"
                    )
                    w64 = ("-w64", ", actor widths 64", {"fast_widths": True})
                    w64_note = "; the actor at widths 64 instead of the paper's 128 (fast_widths)"
                    variants = [
                        ("", "", {}, ""),
                        (*w64, w64_note),
                        # the w64 row with the short add-rate ramp
                        (
                            w64[0] + "-curr4m",
                            w64[1] + ", the add rate ramped over 0.4M-4M steps",
                            {**w64[2], "curriculum_steps": TJ_SHORT_CURRICULUM_STEPS},
                            w64_note + "; the add-rate curriculum ramped over env steps 0.4M-4M instead of 0.8M-8M "
                            "(curriculum_steps)",
                        ),
                        # the w64 row at the paper's fixed add rate from the start
                        (
                            w64[0] + "-fixed",
                            w64[1] + f", the fixed add rate {tj_fixed_rate(env_name)}",
                            {**w64[2], "fixed_rate": True},
                            w64_note + "; no add-rate curriculum: the paper's fixed rate from the first update "
                            "(fixed_rate)",
                        ),
                        # the fixed row with the brake weight and learning rate the fixed-rate sweeps found
                        (
                            w64[0] + TJ_FIXED_RECIPE,
                            w64[1] + f", the fixed add rate {tj_fixed_rate(env_name)}, the rule's brakes "
                            f"weighted {TJ_FIXED_BRAKE_WEIGHT:g}, learning rate {TJ_FIXED_LEARNING_RATE:g}",
                            {
                                **w64[2],
                                "fixed_rate": True,
                                "brake_weight": TJ_FIXED_BRAKE_WEIGHT,
                                "learning_rate": TJ_FIXED_LEARNING_RATE,
                            },
                            w64_note + "; no add-rate curriculum: the paper's fixed rate from the first update "
                            f"(fixed_rate); the rule's brakes weighted {TJ_FIXED_BRAKE_WEIGHT:g} instead of "
                            f"{TJ_IMITATION_BRAKE_WEIGHT:g} (brake_weight) and Adam's learning rate "
                            f"{TJ_FIXED_LEARNING_RATE:g} instead of 1e-3 (learning_rate)",
                        ),
                    ] + [
                        (
                            f"-pool{pool}",
                            f", {pool}-pooled messages",
                            {"pool": pool},
                            f"; the received hidden states {pool}-pooled instead of averaged (CommNetConfig.pool)",
                        )
                        for pool in (("sum", "max") if m in ("commnet", "ic3net") else ())
                    ]
                    for suffix, label_extra, variant, note_extra in variants:
                        add(
                            f"{cell}/{row}-teacher{suffix}",
                            teacher_label + label_extra + ")",
                            "reinforce",
                            scaled(head_units=head, num_envs=envs_k, teacher=True, **variant),
                            TJ_EVAL,
                            TJ_COLUMNS,
                            paper_budget,
                            teacher_note + note_extra,
                        )
                if m == "ic3net":
                    add(
                        f"{cell}/ic3net-learned-gate",
                        f"{label} IC3Net (learned gate, MC control)",
                        "reinforce",
                        fast_tj_config(env_name, kwargs, m, budget=budget, quick=quick, gate="learned"),
                        TJ_EVAL,
                        TJ_COLUMNS,
                        paper_budget,
                        TJ_FAST_NOTE + "; IC3Net's gate a second action with its own values (not how the "
                        "paper's numbers were made)",
                    )
    else:  # attention
        add(
            "cn6/sarnet",
            "CN N=6 SARNet",
            "td3",
            td3("cooperative_navigation", {"num_agents": 6}, "sarnet"),
            MPE_EVAL,
            CN_COLUMNS,
            PAPER_BUDGET,
        )
    return out


#: IC3Net's README junction: easy (7×7 grid), 5 cars, 20 steps (its add rate: the easy curriculum of
#: :data:`TJ_ADD_RATES`)
EASY_JUNCTION = {"difficulty": "easy", "num_cars": 5, "dim": 6, "max_steps": 20}
#: IC3Net's add-rate curricula per difficulty: easy 0.1 → 0.3 (its README), medium 0.05 → 0.2 and
#: hard 0.02 → 0.05 (the README's medium line read as the typo it is: ``traffic_junction.md`` §1.10);
#: the original's floor to 0.01 ends them at 0.29 / 0.20 / 0.04 in the fast preset's curricula (the
#: accumulated rate falls just short of 0.3 and 0.05; IC3Net's 1000 increments end hard at 0.05)
TJ_ADD_RATES = {"easy": (0.1, 0.3), "medium": (0.05, 0.2), "hard": (0.02, 0.05)}
#: when the fast junction preset's add-rate curriculum ramps, in environment steps, so that every
#: junction gets the same training before and during it: 0.8M → 8M steps, epochs 10 → 100 on the easy
#: junction and TJ6 (400 environments × 20 steps × 10 updates an epoch; IC3Net: 250 → 1250 of 2000),
#: 5 → 50 on TJ10 (40 steps) and 2 → 25 on TJ20 (80 steps)
FAST_TJ_CURRICULUM_STEPS = (800_000, 8_000_000)
#: the ``*-teacher-w64-curr4m`` rows' add-rate ramp, in environment steps (``fast_tj_config.curriculum_steps``):
#: half the preset's, so that the rises of the rate are behind a TJ20 run by 4M steps
TJ_SHORT_CURRICULUM_STEPS = (400_000, 4_000_000)
#: what every ``tj_fast`` cell's note says
TJ_FAST_NOTE = (
    "Monte-Carlo control with Q(λ) targets, not the paper's REINFORCE (fast_tj_config: 400 envs, "
    "Boltzmann 0.3, IC3Net's add-rate curriculum over env steps 0.8M-8M: easy and TJ6 0.1 → 0.3, TJ10 "
    "0.05 → 0.2, TJ20 0.02 → 0.05); greedy actions at evaluation, at the curriculum's final add rate"
)
#: the ``*-scaled`` rows' ``value_scale`` of :func:`fast_tj_config` (rewards and temperature × 0.1)
TJ_VALUE_SCALE = 0.1
#: the ``tarmac-scaled-head*`` rows' ``head_units`` of :func:`fast_tj_config`: SARNet's action-unit
#: width (its preset's 128) as a ReLU layer between TarMAC's state and its action values
TJ_HEAD_UNITS = 128
#: env steps per update of the fast preset on TJ6 (400 environments × 20 steps), which the TJ10 /
#: TJ20 ``*-envs*`` rows keep with fewer environments (:func:`tj_update_envs`)
TJ_UPDATE_STEPS = 8_000


def tj_update_envs(env: str, **env_kwargs: Any) -> int:
    """Environments per update that give the junction ``env`` :data:`TJ_UPDATE_STEPS`
    env steps per update (TJ10's 40-step episodes: 200; TJ20's 80: 100)."""
    import envs

    _, params = envs.make(env, **env_kwargs)
    return max(1, TJ_UPDATE_STEPS // int(params.max_steps))


def tj_fixed_rate(env: str) -> float:
    """The paper's fixed add rate of the junction ``env`` (its curriculum's end in
    :data:`TJ_ADD_RATES`): what ``fast_tj_config(fixed_rate=True)`` trains at."""
    import envs

    return TJ_ADD_RATES[envs.make(env)[0].difficulty][1]


#: the ``*-teacher`` rows' imitation weight (:func:`fast_tj_config`), held for the whole run. On
#: TJ10 SARNet at 8M steps (``experiments/results/sweeps/tj/tj10_teacher``, one seed, the term on
#: ``softmax(Q/τ)``) weights 1 / 4 / 16 / 64 end at 0.63 / 0.74 / 0.76 / 0.67 greedy crash-free over
#: the last 3 evaluations. The rule's brakes are a few per cent of the labels (about 2.6 % on the
#: plateau, from ``teacher/agreement`` and ``teacher/recall``), so at weight 1 their pull is small
#: next to the value regression and the cars stay near always-GAS for 4M steps
#: (``experiments/results/tj_fast`` notes). With 3 seeds weight 16 leaves it about 1M steps
#: sooner and ends at weight 1's mean (0.650 against 0.655 crash-free). Annealed to 0 over the run,
#: weight 1 had not left that plateau at 4.6M of 8M steps.
TJ_IMITATION_COEFF = 16.0
#: the ``*-teacher`` rows' weight of the rule's brakes inside the imitation term
#: (``ReinforceConfig.imitation_brake_weight``): a car-step where the rule brakes counts 16 GAS
#: car-steps. At the plain mean (1) the brakes are about 2.5 % of the labels, too few to lift
#: P(brake) over ½ where the rule brakes, and every imitation weight gave the same always-GAS
#: greedy evaluation for the first 2.1M steps; at 16 TJ10 SARNet passes 0.85 at 1.8M and 2.1M
#: steps and ends at 0.870 / 0.931 on 2 seeds against the brake-weight-1 row's 0.760 / 0.612 on the
#: same seeds (``experiments/results/sweeps/tj/tj10_brake16``); the 3-seed row, the table's
#: evaluation: 0.924 ± 0.042 crash-free (brake weight 1: 0.650 ± 0.171), at 12M steps 0.946 ± 0.006
#: (paper 0.9481). CommNet, which does not fit
#: the rule, over-brakes with it: 0.000 against 0.035 (``tj_fast`` notes). The brake-weight-1 rows are kept
#: under ``experiments/results/tj_fast/probes/*_brake1``
TJ_IMITATION_BRAKE_WEIGHT = 16.0
#: the ``*-teacher`` rows' imitation target (``ReinforceConfig.imitation_target``): the trainer's
#: default ``softmax(Q/τ)``. The first TJ10 rows (weight 1, the ε-soft behaviour policy) are kept
#: under ``experiments/results/tj_fast/probes/``
TJ_IMITATION_TARGET = "boltzmann"
#: the ``*-teacher-w64-fixed-b*-lr*`` rows' brake weight (``fast_tj_config.brake_weight``): at the
#: paper's fixed rate the rule brakes on 8–9 % of the TJ20 car-steps from the first update (the
#: curriculum's 0.02: about 1.5 %), so at :data:`TJ_IMITATION_BRAKE_WEIGHT` (16) the brakes hold about
#: 60 % of the imitation term and SARNet over-brakes (0.054 crash-free at 8M steps); at 4 three seeds end
#: at 0.55 / 0.23 / 0.61 (``experiments/results/sweeps/tj/tj20_sarnet_w64_fixed_brake4``)
TJ_FIXED_BRAKE_WEIGHT = 4.0
#: the same rows' Adam learning rate (``fast_tj_config.learning_rate``; the preset's 1e-3 otherwise):
#: at the fixed rate and brake weight 4 the imitation loss falls faster at 4e-3 and the greedy
#: evaluation leaves always-GAS's level at about 3M steps instead of 5.5M; 8M steps end at
#: 0.85 / 0.85 / 0.87 against 1e-3's 0.55 / 0.23 / 0.61 (2e-3 and 8e-3 were behind 4e-3 when stopped:
#: ``experiments/results/sweeps/tj/tj20_sarnet_w64_fixed_brake4_lr*``). The TJ20 SARNet row: 0.849 ±
#: 0.058 crash-free at 0.05 after 8M steps, every seed above the paper's 0.6565 from 5.6M
#: (``experiments/results/tj_fast``)
TJ_FIXED_LEARNING_RATE = 4e-3


def _lr_tag(learning_rate: float) -> str:
    """``4e-3`` → ``"4e3"``: a learning rate in a cell name."""
    mantissa, exponent = f"{learning_rate:e}".split("e")
    return f"{mantissa.rstrip('0').rstrip('.')}e{-int(exponent)}"


#: the suffix of the fixed-rate recipe rows (``-fixed-b4-lr4e3``)
TJ_FIXED_RECIPE = f"-fixed-b{TJ_FIXED_BRAKE_WEIGHT:g}-lr{_lr_tag(TJ_FIXED_LEARNING_RATE)}"
#: the fast junction preset (:func:`fast_tj_config`) over the trainer's defaults
FAST_TJ = dict(
    update="mc_control",
    q_bootstrap="max",
    gae_lambda=0.8,
    q_temperature=0.3,
    explore_eps=0.1,
    explore_eps_final=0.02,
    explore_anneal_updates=1000,
    num_envs=400,
    eval_envs=400,
    entropy_mask="pre",
)


def fast_tj_config(
    env: str,
    env_kwargs: Mapping[str, Any],
    model: str = "commnet",
    *,
    budget: int,
    quick: bool = False,
    gate: str = "always",
    value_scale: float = 1.0,
    head_units: int = 0,
    num_envs: int | None = None,
    teacher: bool = False,
    fast_widths: bool = False,
    pool: str = "mean",
    curriculum_steps: tuple[int, int] = FAST_TJ_CURRICULUM_STEPS,
    fixed_rate: bool = False,
    brake_weight: float | None = None,
    learning_rate: float | None = None,
) -> Config:
    """The fast traffic-junction preset: Monte-Carlo control with Q(λ) targets.

    The trainer is the on-policy one with ``update="mc_control"``
    (:mod:`sarnet_jax.algos.reinforce`) on SARNet's REINFORCE setting
    (:func:`~sarnet_jax.algos.reinforce.sarnet_preset`: γ 0.96, Adam 1e-3,
    individual returns cut at the car's exit, the loss over the cars the
    model saw, 10-step truncated backpropagation). Deviations from the paper,
    each measured in ``experiments/results/tj_diagnosis/``:

    - the action logits are action values ``Q(s, ·)`` regressed on λ-returns
      bootstrapped from ``max_a Q`` (Peng's Q(λ), λ = 0.8), instead of a
      policy gradient: REINFORCE and PPO drive P(brake) to 0 in every state
      before the states separate, and the policy collapses to always-GAS;
    - the cars act ε-soft Boltzmann on Q at temperature 0.3, ε 0.1 → 0.02
      over the first 1000 updates; evaluation is greedy (argmax Q);
    - 400 environments per update (SARNet: 50);
    - the actor stays at the paper's widths (128): at the fast widths
      :data:`FAST_MODEL` (64) CommNet trains 3× faster here (SARNet 2×) but
      one seed of 3 leaves always-GAS, at about 16M of 18M steps, where two
      leave it at about 7.6M at 128 (``experiments/results/tj_fast_w64/``);
    - IC3Net's add-rate curriculum for the junction's difficulty
      (:data:`TJ_ADD_RATES`: 0.1 → 0.3 on the easy junction and TJ6, 0.05 → 0.2
      on TJ10, 0.02 → 0.05 on TJ20), ramped over environment steps 0.8M → 8M
      (:data:`FAST_TJ_CURRICULUM_STEPS`: epochs 10 → 100 on TJ6, 5 → 50 on
      TJ10, 2 → 25 on TJ20), where the paper's junctions run at their fixed
      rate from the start; the protocol evaluates at the curriculum's final
      rate (0.29 / 0.20 / 0.04, the original's floor to 0.01 of a rate
      accumulated over the curriculum's epochs; the paper's fixed rates are 0.3 / 0.2 /
      0.05, at which ``experiments.tj_paper_rate`` re-evaluates a trained
      cell).

    ``budget``: environment steps (whole epochs of 10 updates × 400
    environments × the episode length). ``gate`` (IC3Net only): ``"always"``
    forces communication on (IC3Net's junction runs, how the paper's numbers
    were made); ``"learned"`` makes the gate a second action whose values are
    regressed on the same targets (``act_mc_control``).

    ``value_scale`` (a labelled deviation, the ``*-scaled`` rows: :data:`TJ_VALUE_SCALE`):
    the rewards are multiplied by it (``reward_scale``) and so is the Boltzmann
    temperature (``q_temperature`` 0.3 × ``value_scale``), so the action values
    and their targets shrink by that factor while the behaviour policy stays the
    same function of the unscaled values. What changes is the step Adam takes
    relative to the values: Adam's step does not shrink with the targets, so at
    0.1 the value heads move 10× further on the values' scale per update. On TJ6 at
    1e7 steps it takes CommNet from always-GAS (0.29) to 0.78 crash-free and
    SARNet from 0.90 to 0.97 over 3 seeds; TarMAC's seeds swing
    (``experiments/results/tj_fast/``).

    ``head_units`` (a labelled deviation, the ``tarmac-scaled-head*`` rows:
    :data:`TJ_HEAD_UNITS`): a ReLU layer of that width between the model's
    state and its action values, the counterpart of SARNet's action unit, for
    the models whose heads take one (TarMAC, CommNet, IC3Net); 0 keeps their
    linear heads.

    ``teacher`` (a labelled deviation, the ``*-teacher`` rows): the imitation
    term toward the centralised yielding rule (``ReinforceConfig.teacher =
    "yield_rule"``, a constant weight :data:`TJ_IMITATION_COEFF`, the rule's brakes
    weighted :data:`TJ_IMITATION_BRAKE_WEIGHT` inside it: privileged
    labels in training, none at execution) and the route
    as a one-hot in the observation (``route_onehot``, the same information as
    IC3Net's ``route_id / (npath − 1)``, in a layout the model learns from
    sooner: ``experiments/results/tj_diagnosis`` §5).

    ``fast_widths`` (a labelled deviation, the ``*-teacher-w64`` rows): the
    actor at :data:`FAST_MODEL`'s widths (64) instead of the paper's 128. Without
    the teacher the narrower actor leaves always-GAS later
    (``experiments/results/tj_fast_w64/``); with it the imitation term, not the
    escape, drives the first updates, and a TJ20 segment costs about half. TJ10
    SARNet at 12M steps, 3 seeds: 0.942 ± 0.018 crash-free against width 128's
    0.946 ± 0.006, in about 29 min alone against 47; TJ20 at 16M: 0.891 ± 0.049
    at the table's rate 0.04 and 0.793 ± 0.069 at the paper's 0.05
    (``experiments/results/tj_fast``).

    ``curriculum_steps`` (a labelled deviation unless the default, the
    ``*-teacher-w64-curr4m`` rows: :data:`TJ_SHORT_CURRICULUM_STEPS`): the env
    steps ``(start, end)`` over which the add rate ramps, in whole epochs. Every
    rise of the (floored) rate costs the TJ20 rows a dip they take 1–3M steps
    to climb out of, and the 0.8M → 8M ramp leaves them climbing at 12M
    steps, beyond the issue's hour; the short ramp puts the same three rises
    into the first 4M steps. On the hard junction at 100 envs the short ramp's
    epochs (5 → 50) also end the floored rate at the paper's 0.05, where
    10 → 100 ends it at 0.04.

    ``fixed_rate`` (the ``*-teacher-w64-fixed`` rows): no curriculum; the
    junction runs at the paper's fixed add rate (the curriculum's end,
    :data:`TJ_ADD_RATES`: 0.3 / 0.2 / 0.05) from the first update, as the
    paper's junctions do, and ``curriculum_steps`` is not used. The protocol
    then evaluates at that rate, the paper's. With the rows' brake weight 16
    TJ20 SARNet over-brakes from the start (the rule brakes on 8–9 % of the
    car-steps at 0.05, so the brakes hold about 60 % of the imitation term)
    and scores 0.054 ± 0.061 crash-free after 8M steps, where the curriculum
    row scores 0.327; at brake weight 4 three seeds end at 0.55 / 0.23 / 0.61
    (``experiments/results/sweeps/tj/tj20_sarnet_w64_fixed_brake4``).

    ``brake_weight`` (with ``teacher``; a labelled deviation, the
    ``*-teacher-w64-fixed-b*-lr*`` rows: :data:`TJ_FIXED_BRAKE_WEIGHT`): the
    rule's brakes' weight inside the imitation term instead of
    :data:`TJ_IMITATION_BRAKE_WEIGHT`. ``learning_rate`` (the same rows:
    :data:`TJ_FIXED_LEARNING_RATE`): Adam's step size instead of SARNet's 1e-3.
    With ``fixed_rate`` they make the fixed-rate recipe: TJ20 SARNet at 8M
    steps scores 0.849 ± 0.058 crash-free at the paper's 0.05 (paper 0.6565;
    every seed above it from 5.6M steps, 55 min for 3 seeds beside another
    run), where the curriculum row needs 12M steps for the paper's level.

    ``pool`` (CommNet and IC3Net; a labelled deviation unless ``"mean"``, the
    ``*-teacher-pool*`` rows): how their messages pool the other cars' hidden
    states (``CommNetConfig.pool``: ``"sum"`` or ``"max"`` instead of the mean).
    On TJ10 CommNet at 8M steps neither fits the rule: 0.058 and 0.023
    crash-free against the mean's 0.000, all three over-braking
    (``experiments/results/sweeps/tj``, ``tj10_commnet_sum`` / ``_max``)."""
    from sarnet_jax.algos.reinforce import sarnet_preset
    from sarnet_jax.algos.td3 import TeamModel

    spec = _on_policy_model(model, gate, "fast_tj_config")
    head_units = check_int(head_units, "head_units", minimum=0, owner="fast_tj_config")
    if num_envs is not None:
        num_envs = check_int(num_envs, "num_envs", minimum=1, owner="fast_tj_config")
    if head_units:
        if model not in ("tarmac", "commnet", "ic3net"):
            raise ValueError(
                f"fast_tj_config: head_units is for TarMAC, CommNet and IC3Net (linear heads), got {model!r}"
            )
        spec = TeamModel(model, {**spec.kwargs, "head_units": head_units})
    if fast_widths:
        spec = TeamModel(model, {**spec.kwargs, **_fast_widths(model)})
    if pool != "mean":
        if model not in ("commnet", "ic3net"):
            raise ValueError(f"fast_tj_config: pool is for CommNet and IC3Net, got pool={pool!r} for {model!r}")
        spec = TeamModel(model, {**spec.kwargs, "pool": pool})
    if gate == "learned" and model != "ic3net":
        raise ValueError(f"fast_tj_config: only ic3net has a gate, got gate='learned' for {model!r}")
    if not (isinstance(value_scale, (int, float)) and value_scale > 0):
        raise ValueError(f"fast_tj_config: value_scale must be a number > 0, got {value_scale!r}")
    import envs

    env_obj, _ = envs.make(env, **dict(env_kwargs))
    lo, hi = TJ_ADD_RATES[env_obj.difficulty]
    if brake_weight is not None:
        brake_weight = check_positive(brake_weight, "brake_weight", owner="fast_tj_config")
    if learning_rate is not None:
        learning_rate = check_positive(learning_rate, "learning_rate", owner="fast_tj_config")
    if brake_weight is not None and not teacher:
        raise ValueError("fast_tj_config: brake_weight weights the teacher's brakes; it needs teacher=True")
    if fixed_rate and curriculum_steps != FAST_TJ_CURRICULUM_STEPS:
        raise ValueError("fast_tj_config: fixed_rate has no curriculum; curriculum_steps must stay the default")
    # a fixed rate of the env's preset gives way to the curriculum (make_traffic_junction takes one or the
    # other); fixed_rate: the curriculum's end from the start (tj_fixed_rate)
    rates = {"add_rate": hi} if fixed_rate else {"add_rate_min": lo, "add_rate_max": hi}
    kwargs = {**dict(env_kwargs), **rates}
    # at 1.0 these are the trainer's reward_scale default and FAST_TJ's temperature: the unscaled preset
    preset = {
        **FAST_TJ,
        **({} if num_envs is None else {"num_envs": num_envs}),
        "reward_scale": float(value_scale),
        "q_temperature": round(FAST_TJ["q_temperature"] * value_scale, 12),
    }
    if quick:
        kwargs.update(curr_start=0, curr_end=2)
        return sarnet_preset(
            env=env,
            env_kwargs=kwargs,
            model=spec,
            **{**preset, "num_envs": 4, "eval_envs": 4},
            updates_per_epoch=2,
            num_epochs=2,
        )
    if teacher:
        kwargs["route_onehot"] = True
        preset.update(
            teacher="yield_rule",
            imitation_coeff=TJ_IMITATION_COEFF,
            imitation_target=TJ_IMITATION_TARGET,
            imitation_brake_weight=TJ_IMITATION_BRAKE_WEIGHT if brake_weight is None else brake_weight,
        )
    if learning_rate is not None:
        preset["learning_rate"] = learning_rate
    base = sarnet_preset(env=env, env_kwargs=kwargs, model=spec, **preset)
    epoch_steps = _steps_per_update(base) * base.updates_per_epoch
    epochs = _epochs_for(base, budget)
    curriculum = {}
    if not fixed_rate:
        curr_start, curr_end = _curriculum_epochs(curriculum_steps, epoch_steps)
        if epochs < curr_end:
            raise ValueError(
                f"fast_tj_config: budget {budget} gives {epochs} epochs of {epoch_steps} env steps, fewer than "
                f"the curriculum's {curr_end} (at least {curr_end * epoch_steps} env steps)"
            )
        curriculum = {"curr_start": curr_start, "curr_end": curr_end}
    return base.replace(
        env_kwargs={**kwargs, **curriculum},
        num_epochs=epochs,
        epochs_per_segment=_segment_epochs(epochs, 45),
    )


def _curriculum_epochs(curriculum_steps: tuple[int, int], epoch_steps: int) -> tuple[int, int]:
    """``(curr_start, curr_end)`` epochs of an env-step ramp ``(start, end)``, each rounded down to whole
    epochs; rejected unless ``0 <= start`` and the ramp spans at least one epoch."""
    if not (isinstance(curriculum_steps, (tuple, list)) and len(curriculum_steps) == 2):
        raise ValueError(f"fast_tj_config: curriculum_steps must be (start, end) env steps, got {curriculum_steps!r}")
    start, end = (check_int(v, "curriculum_steps", minimum=0, owner="fast_tj_config") for v in curriculum_steps)
    curr_start, curr_end = start // epoch_steps, end // epoch_steps
    if curr_end <= curr_start:
        raise ValueError(
            f"fast_tj_config: curriculum_steps {tuple(curriculum_steps)} span no whole epoch of {epoch_steps} env "
            "steps (the ramp needs end > start, at least one epoch apart)"
        )
    return curr_start, curr_end


#: a junction small enough for a learning test: the easy one at 5×5 (``dim=4``), 2 car slots, 10 steps
SMALL_JUNCTION = {"difficulty": "easy", "num_cars": 2, "dim": 4, "max_steps": 10}
#: epochs of :func:`small_tj_config` (1.28M env steps)
SMALL_TJ_EPOCHS = 100


def small_tj_config(model: str = "commnet", gate: str = "always") -> Config:
    """:func:`fast_tj_config` on :data:`SMALL_JUNCTION`, sized for a test: the
    preset's mechanics unchanged, the sizes (width 32, 128 environments) and the
    schedules scaled down (100 epochs of 10 updates; the curriculum 0.1 → 0.3
    over epochs 10 → 50; ε 0.1 → 0.02 over the first half, as the preset's 1000
    of 2250 updates). About 35 s for CommNet alone on 2 cores."""
    from sarnet_jax.algos.td3 import TeamModel

    base = fast_tj_config("traffic_junction", SMALL_JUNCTION, model, budget=10**9, gate=gate)
    return base.replace(
        env_kwargs={**base.env_kwargs, "curr_start": SMALL_TJ_EPOCHS // 10, "curr_end": SMALL_TJ_EPOCHS // 2},
        model=TeamModel(model, {**base.model.kwargs, "encoder_units": 32, "lstm_units": 32}),
        num_envs=128,
        eval_envs=256,
        num_epochs=SMALL_TJ_EPOCHS,
        epochs_per_segment=SMALL_TJ_EPOCHS // 10,
        explore_anneal_updates=SMALL_TJ_EPOCHS * 5,
    )


def _prey_model(cross_team: bool = False) -> Any:
    """The predator-prey cells' prey: CommNet at the paper's widths, or with
    ``cross_team`` the original code's cross-team CommNet (``foreign_senders``)
    at the fast widths, which the predators' hidden states it sums must match."""
    from sarnet_jax.algos.td3 import TeamModel

    if cross_team:
        return TeamModel("commnet", {**_fast_widths("commnet"), "foreign_senders": True})
    return TeamModel("commnet")


def _cross_team(config: Any) -> Any:
    """``config`` with its predators as the original code builds them next to
    a cross-team prey: a CommNet predator team also sums the prey's states
    (the same bug, both ways); every other model reads only its team."""
    spec = config.model
    if spec.name != "commnet":
        return config
    return config.replace(model=spec.replace(kwargs={**spec.kwargs, "foreign_senders": True}))


#: the fast presets' actor widths (half the paper's 128) (``action_units`` for SARNet only)
FAST_MODEL = {"encoder_units": 64, "lstm_units": 64, "action_units": 64}
#: the quickstart's actor: SARNet at the fast widths, without dropout, its memory bounded (see
#: :func:`fast_ppo_config`)
QUICKSTART_MODEL = {**FAST_MODEL, "memory_keep": 1.0, "read_keep": 1.0, "memory_clip": 10.0}
#: the quickstart's environment: CN N = 3 trained on the benchmark reward (see :func:`quickstart_config`)
QUICKSTART_ENV = {"num_agents": 3, "occupancy_penalty": 0.0}
#: environment steps of ``sarnet-jax train`` with no arguments (PPO, 50 epochs: about 3-4 minutes of
#: training on 2 cores, whose speed varies by about 30 % between sessions)
QUICKSTART_BUDGET = 3_200_000
#: environment shards of the quickstart (``env_shards``: one per core of the 2-core reference machine)
QUICKSTART_ENV_SHARDS = 2
#: environment steps of the TD3 quickstart (``--preset quickstart_td3``, about 5 minutes on 2 cores)
QUICKSTART_TD3_BUDGET = 160_000


def _fast_widths(model: str) -> dict[str, int]:
    """:data:`FAST_MODEL` for ``model`` (``action_units`` is SARNet's only)."""
    return dict(FAST_MODEL) if model == "sarnet" else {k: v for k, v in FAST_MODEL.items() if k != "action_units"}


def fast_td3_config(
    env: str,
    env_kwargs: Mapping[str, Any],
    model: str,
    *,
    budget: int,
    team_models: Mapping[str, Any] | None = None,
    quick: bool = False,
    chunk_len: int = 10,
) -> Config:
    """The fast TD3 preset: the paper's algorithm sized for a 2-core CPU (the
    quickstart is its cooperative-navigation N = 3 instance, see
    :func:`quickstart_config`).

    Deviations from the paper's configuration (``TD3Config`` defaults), each
    for wall-clock speed on a CPU; the algorithm (per-agent actor steps,
    twin critics, delay 2, γ, τ, learning rates, Gumbel exploration) is the
    paper's:

    - every actor at widths 64 (encoder, LSTM; SARNet's action layer too;
      SARNet's and TarMAC's q/k/v widths stay the paper's), critics GRU-64
      instead of 256;
    - 32 environments instead of 200; one update round every vectorised step
      (``update_every=1``) instead of every 5, with 32 chunks per agent instead
      of 256: 10 sampled transitions per environment step per agent, against the
      paper's 2.56 — more updates per environment step, smaller ones;
    - learning starts after 320 chunks (one chunk round of 32 environments)
      instead of 1e4; replay capacity ``budget / 10`` chunks (the whole run, at
      most 1e5) instead of 1e5;
    - cooperative navigation trains on the benchmark reward ``−d − collisions``
      (``occupancy_penalty=0``): the original's extra −1 per step off a landmark
      exactly pays for one collision on it, so agents sharing a landmark score
      as well as an agent alone just off it, and TD3 learns to crowd the
      nearest landmark (measured on the TD3 quickstart: ``experiments/results/quickstart/td3``).
      The evaluation (the benchmark) is unchanged.

    ``chunk_len``: the replayed chunks' length, 10 (the paper's) unless the
    episode length needs another divisor (:func:`spread_v3_td3_config`).
    """
    from sarnet_jax.algos.td3 import TD3Config, TeamModel

    env_kwargs = dict(env_kwargs)
    if env == "cooperative_navigation":
        env_kwargs.setdefault("occupancy_penalty", 0.0)
    widths = _fast_widths(model)
    spec = TeamModel(model, widths)
    if quick:
        return td3_config(
            env,
            env_kwargs,
            model,
            model_kwargs=widths,
            team_models=team_models,
            budget=1,
            quick=True,
            chunk_len=chunk_len,
        )
    num_envs, chunk = 32, chunk_len
    learning_starts = num_envs * chunk
    rounds = budget // (num_envs * chunk)
    warm = math.ceil(learning_starts / num_envs)
    return TD3Config(
        env=env,
        env_kwargs=env_kwargs,
        model=spec,
        team_models=dict(team_models or {}),
        num_envs=num_envs,
        chunk_len=chunk,
        buffer_capacity=max(learning_starts, min(100_000, budget // chunk)),
        learning_starts=learning_starts,
        batch_size=32,
        update_every=1,
        critic_units=64,
        segment_chunks=max(1, (rounds - warm) // 20),
        total_env_steps=budget,
        eval_envs=num_envs,
    )


#: the fast PPO preset's update (found with the project's sweep tool:
#: ``experiments/results/sweeps/ppo_cn3``)
FAST_PPO = {
    "update": "ppo",
    "num_envs": 64,
    "episodes_per_update": 1,
    "updates_per_epoch": 10,
    "detach_gap": 20,
    "ppo_epochs": 4,
    "num_minibatches": 4,
    "normalize_advantages": True,
    "entropy_coeff": 0.01,
    "value_coeff": 0.5,
    "gamma": 0.95,
    "gae_lambda": 0.95,
    "learning_rate": 2e-3,
    "learning_rate_final": 1e-3,
    "max_grad_norm": 0.5,
    "mean_ratio": 0.0,
    "reward_scale": 0.05,
    "value_clip_eps": 1e6,
    "optimizer": "adam",
}


def _fast_ppo_model(model: str) -> Any:
    """The fast PPO preset's actor: :func:`_fast_widths`, and SARNet without
    its memory dropout and with its memory bounded (``memory_keep = read_keep
    = 1``, ``memory_clip = 10``; see :func:`fast_ppo_config`); IC3Net's
    learned gate sampled as an action."""
    from sarnet_jax.algos.td3 import TeamModel

    kwargs = dict(QUICKSTART_MODEL) if model == "sarnet" else _fast_widths(model)
    if model == "ic3net":  # PPO needs the learned gate's log-probability: the gate is sampled
        kwargs["gate_mode"] = "sample"
    return TeamModel(model, kwargs)


def fast_ppo_config(
    env_kwargs: Mapping[str, Any], model: str = "sarnet", *, budget: int, quick: bool = False
) -> Config:
    """The fast on-policy preset for cooperative navigation: PPO (the on-policy
    trainer's ``update="ppo"``) with :data:`FAST_PPO`, the actor at the fast
    widths (:data:`FAST_MODEL`), for about ``budget`` environment steps
    (whole epochs of 10 updates, at least one).

    Not the paper's algorithm for the particle environments (TD3); the paper's
    claim that SARNet works on- and off-policy is what it exercises. Its
    choices, each measured (``experiments/results/sweeps/ppo_cn3``,
    ``experiments/results/ppo_cn_probe``):

    - discrete actions (``discrete_actions=True``: ``Discrete(5)``, the
      original MPE's discrete input) for a categorical policy;
    - the training reward is the benchmark reward ``−d − collisions``
      (``occupancy_penalty=0``, as the fast TD3 preset) plus the shared
      coverage term ``−mean_l min_j d(j, l)`` (``coverage_weight=1``): on the
      benchmark reward alone the agents settle around the landmarks nearest to
      them and leave a far one empty (the episode GIF of
      ``experiments/results/quickstart/benchmark_reward``); the evaluation is
      the paper's benchmark either way;
    - rewards scaled by 0.05 before GAE and no value clipping: unscaled
      returns of −100 and below make the value loss dominate the gradient clip
      and PPO stalls;
    - γ = 0.95 (the ``gamma_lr`` sweep's best of 0.9 / 0.95 / 0.99 at lr 1e-3);
    - the learning rate annealed linearly from 2e-3 to 1e-3 over the whole
      run (``lr_anneal_updates``; the ``lr_anneal`` sweep: 3e-3 annealed to
      1e-3 diverged, 2e-3 and 3e-3 annealed beat a constant 1e-3);
    - 64 environments × one 100-step episode per update, 4 epochs × 4
      minibatches, ε = 0.2, GAE λ = 0.95, entropy 0.01 (the ``entropy_clip``
      sweep's best of 0.003 / 0.01 / 0.03 × ε 0.2 / 0.3), global-norm clip 0.5;
    - SARNet's memory bounded, ``memory_clip = 10`` (``|m| ≤ 10`` elementwise;
      the paper's memory is unbounded): the memory update is multiplicative in
      the previous memory, and without a bound single updates had value losses
      up to 8e27 (segment means; about 0.01 otherwise) in 3 of 6 seed-runs
      without dropout, and a run with dropout turned NaN at segment 20 of 3.2M
      steps (``experiments/results/quickstart/unclipped``, ``with_dropout``);
      with the bound the largest is 0.10. A
      trained quickstart policy's memories stay below 6.2 (256 episodes), so
      the bound only acts on a blow-up;
    - SARNet without its dropout on the memory and the read
      (``memory_keep = read_keep = 1``; the paper's 0.85): dropout rescales the
      kept memory units by 1/0.85 at every step (training-time memories reached
      |m| = 118, 4.2 without); without it seed 0 trained 12 % faster and
      reached −20.1 against −21.1 at 1.6M steps.
    """
    from sarnet_jax.algos.reinforce import ReinforceConfig

    env_kwargs = {"discrete_actions": True, "occupancy_penalty": 0.0, "coverage_weight": 1.0, **dict(env_kwargs)}
    base = ReinforceConfig(
        env="cooperative_navigation",
        env_kwargs=env_kwargs,
        model=_fast_ppo_model(model),
        eval_envs=FAST_PPO["num_envs"],
        **FAST_PPO,
    )
    return _sized_ppo(base, budget, quick)


def _sized_ppo(base: Config, budget: int, quick: bool = False) -> Config:
    """An on-policy PPO preset ``base`` for about ``budget`` environment steps
    (whole epochs, about 20 segments), the learning rate annealed over the
    whole run; ``quick``: smoke-test sizes (4 environments, 2 epochs of 2
    updates), budget ignored."""
    if quick:
        base = base.replace(num_envs=4, eval_envs=4, num_minibatches=2, updates_per_epoch=2)
    epochs = 2 if quick else _epochs_for(base, budget)
    return base.replace(
        num_epochs=epochs, epochs_per_segment=_segment_epochs(epochs), lr_anneal_updates=epochs * base.updates_per_epoch
    )


def _segment_epochs(epochs: int, segments: int = 20) -> int:
    """Epochs per segment for about ``segments`` segments: the largest divisor
    of ``epochs`` not above ``epochs // segments`` (at least 1)."""
    return max(d for d in range(1, max(1, epochs // segments) + 1) if epochs % d == 0)


#: JaxMARL's cooperative navigation (``MPE_simple_spread_v3``: 25-step
#: episodes, shared coverage reward plus each agent's collisions, Discrete(5))
SPREAD_V3_ENV = {"env_id": "MPE_simple_spread_v3"}


def spread_v3_ppo_config(model: str = "sarnet", *, budget: int, quick: bool = False) -> Config:
    """The fast PPO preset (:data:`FAST_PPO`, the actor at :data:`FAST_MODEL`)
    on JaxMARL's ``MPE_simple_spread_v3`` through the adapter
    (``envs.make("jaxmarl", ...)``), for the side-by-side with JaxMARL's MAPPO
    (:mod:`experiments.jaxmarl_spread`). Changed for the 25-step episodes:
    two episodes per environment and update (3,200 env steps per update),
    the recurrent chunks one whole episode (``detach_gap=25``) and γ = 0.99
    (the MAPPO config's). Not tuned on this environment: every other choice,
    the learning-rate anneal (2e-3 → 1e-3 over the run) among them, is the
    cooperative-navigation preset's."""
    from sarnet_jax.algos.reinforce import ReinforceConfig

    base = ReinforceConfig(
        env="jaxmarl",
        env_kwargs=dict(SPREAD_V3_ENV),
        model=_fast_ppo_model(model),
        eval_envs=FAST_PPO["num_envs"],
        **{**FAST_PPO, "episodes_per_update": 2, "detach_gap": 25, "gamma": 0.99},
    )
    return _sized_ppo(base, budget, quick)


#: ``MPE_simple_spread_v3`` for TD3: JaxMARL's continuous action type, whose 5-vector moves an agent by
#: ``(a[2] − a[1], a[4] − a[3])`` as the original particle environments read a soft action vector
SPREAD_V3_TD3_ENV = {**SPREAD_V3_ENV, "action_type": "Continuous"}


def spread_v3_td3_config(model: str = "sarnet", *, budget: int, quick: bool = False) -> Config:
    """The fast TD3 preset (:func:`fast_td3_config`, whose docstring lists its
    deviations from the paper) on JaxMARL's ``MPE_simple_spread_v3`` through
    the adapter, for the side-by-side with JaxMARL's MAPPO
    (:mod:`experiments.jaxmarl_spread`). Changed for this environment:

    - JaxMARL's continuous action type (:data:`SPREAD_V3_TD3_ENV`): TD3's
      actions are Gumbel-softmax vectors, which the discrete type (an action
      index, what MAPPO samples) cannot take; the continuous type reads the
      5-vector as the original particle environments read a soft action;
    - 5-step chunks (``chunk_len``), a divisor of the 25-step episodes (the
      same updates per environment step: one round per vectorised step).

    The reward is JaxMARL's own (its local ratio 0.5); not tuned on this
    environment."""
    return fast_td3_config("jaxmarl", SPREAD_V3_TD3_ENV, model, budget=budget, quick=quick, chunk_len=5)


def quickstart_config(budget: int = QUICKSTART_BUDGET) -> Config:
    """The README's default run: SARNet on cooperative navigation N = 3 (the
    paper's 100-step episodes and benchmark) for ``budget`` environment steps
    with the fast PPO preset (:func:`fast_ppo_config`, whose docstring lists
    its choices), sized to finish within five minutes on two CPU cores,
    compilation, evaluation and rendering included.

    PPO, not the paper's TD3: at equal CPU time it learns the task far
    further (``experiments/results/quickstart``, 3 seeds, with the numbers;
    the TD3 quickstart reaches −42.3 after about five minutes). The TD3 quickstart is
    :func:`quickstart_td3_config` (``--preset quickstart_td3``).

    Its 64 environments are split into :data:`QUICKSTART_ENV_SHARDS` shards
    (``env_shards``, data-parallel PPO: one shard per CPU core, which the
    ``sarnet-jax`` command shows JAX as devices; on one device the shards are
    vmapped with the same numbers): on two cores an update takes about 0.55×
    the time of the unsharded one, so the five minutes hold more steps."""
    return fast_ppo_config(QUICKSTART_ENV, "sarnet", budget=budget).replace(env_shards=QUICKSTART_ENV_SHARDS)


def quickstart_td3_config(budget: int = QUICKSTART_TD3_BUDGET) -> Config:
    """The TD3 quickstart (the paper's algorithm): :func:`fast_td3_config`
    (whose docstring lists every deviation from the paper's configuration, the
    training reward among them) with :data:`QUICKSTART_ENV`, about five
    minutes on two CPU cores."""
    return fast_td3_config("cooperative_navigation", QUICKSTART_ENV, "sarnet", budget=budget)


#: the quickstart presets by name: ``make(budget)``, each with its own default budget
QUICKSTARTS = {"quickstart": quickstart_config, "quickstart_td3": quickstart_td3_config}


__all__ = [
    "CN_COLUMNS",
    "Cell",
    "DEFAULT_BUDGETS",
    "MPE_EVAL",
    "MODELS",
    "PAPER_BUDGET",
    "PAPER_NUMBERS",
    "PAPER_TJ_BUDGET",
    "QUICKSTARTS",
    "QUICKSTART_BUDGET",
    "QUICKSTART_ENV_SHARDS",
    "QUICKSTART_TD3_BUDGET",
    "FAST_PPO",
    "QUICKSTART_MODEL",
    "PD_COLUMNS",
    "PP_COLUMNS",
    "TABLES",
    "TJ_COLUMNS",
    "cells",
    "env_steps_of",
    "fast_ppo_config",
    "fast_td3_config",
    "spread_v3_ppo_config",
    "spread_v3_td3_config",
    "SPREAD_V3_ENV",
    "SPREAD_V3_TD3_ENV",
    "quickstart_config",
    "quickstart_td3_config",
    "reinforce_config",
    "td3_config",
]
