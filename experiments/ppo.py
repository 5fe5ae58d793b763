"""Table 1's cells with the fast PPO preset (the quickstart's algorithm, not the paper's TD3).

``python -m experiments.ppo --seeds 3 [--cells cn6/sarnet] [--budget STEPS] [--quick]``; the
preset is :func:`experiments.configs.fast_ppo_config` (its choices, each measured, are listed
there); see :mod:`experiments.tables` for the outputs. Results default to
``experiments/results/ppo/``.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("ppo", argv)


if __name__ == "__main__":
    main()
