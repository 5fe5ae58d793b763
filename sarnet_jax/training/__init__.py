"""Training machinery shared by every trainer (TD3, REINFORCE).

- :mod:`.config`: typed frozen config base and validators (errors name the field).
- :mod:`.checkpoint`: orbax ``CheckpointManager`` wrapper (state + config JSON,
  resume latest, fall back past corrupt checkpoints).
- :mod:`.loop`: the host loop ``run`` (progress bar, CSV log, NaN guard,
  periodic checkpoints) and ``resume``.
- :mod:`.optim`: per-variable gradient-norm clip, Adam and RMSprop with a
  traced learning rate, Polyak averaging.
- :mod:`.actions`: Gumbel-softmax and the soft-vector action modes.
"""

from sarnet_jax.training.actions import (
    ACTION_MODES,
    clipped_gaussian,
    env_action,
    gumbel_softmax,
    policy_action,
)
from sarnet_jax.training.checkpoint import Checkpointer, CheckpointError
from sarnet_jax.training.config import (
    Config,
    ConfigError,
    TeamModel,
    check_choice,
    check_divides,
    check_float,
    check_int,
    check_positive,
    freeze_mapping,
    make_env_checked,
    make_model_checked,
)
from sarnet_jax.training.loop import (
    CSVLogger,
    NonFiniteMetricError,
    RunResult,
    check_finite,
    flatten_metrics,
    prepare_run_dir,
    resume,
    run,
)
from sarnet_jax.training.optim import (
    clip_by_norm_per_variable,
    make_optimizer,
    make_rmsprop,
    optimizer_step,
    polyak,
)

__all__ = [
    "ACTION_MODES",
    "CSVLogger",
    "CheckpointError",
    "Checkpointer",
    "Config",
    "ConfigError",
    "NonFiniteMetricError",
    "RunResult",
    "TeamModel",
    "check_choice",
    "check_divides",
    "check_finite",
    "check_float",
    "check_int",
    "check_positive",
    "clip_by_norm_per_variable",
    "clipped_gaussian",
    "env_action",
    "flatten_metrics",
    "freeze_mapping",
    "gumbel_softmax",
    "make_env_checked",
    "make_model_checked",
    "make_optimizer",
    "make_rmsprop",
    "optimizer_step",
    "policy_action",
    "polyak",
    "prepare_run_dir",
    "resume",
    "run",
]
