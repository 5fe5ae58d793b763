"""The fast TD3 presets: Table 1 and Table 2's predator-prey cells with the CPU-sized configuration.

``python -m experiments.fast --seeds 3 [--cells cn6/sarnet] [--budget STEPS] [--quick]``; the preset
is :func:`experiments.configs.fast_td3_config` (its deviations from the paper are listed there); see
:mod:`experiments.tables` for the outputs. Results default to ``experiments/results/fast/``.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("fast", argv)


if __name__ == "__main__":
    main()
