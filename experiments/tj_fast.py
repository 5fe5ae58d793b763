"""The traffic junction with the fast Monte-Carlo control preset (not the paper's REINFORCE).

``python -m experiments.tj_fast --seeds 3 [--cells easy/commnet] [--budget STEPS] [--quick]``;
the preset is :func:`experiments.configs.fast_tj_config` (its deviations from the paper, each
measured in ``experiments/results/tj_diagnosis/``, are listed there); see
:mod:`experiments.tables` for the outputs. Results default to ``experiments/results/tj_fast/``.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("tj_fast", argv)


if __name__ == "__main__":
    main()
