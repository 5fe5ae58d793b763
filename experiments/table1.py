"""Table 1: cooperative navigation N = 6, 10 x SARNet, TarMAC, CommNet, IC3Net, MADDPG.

``python -m experiments.table1 --seeds 5 [--budget STEPS] [--quick]``; see
:mod:`experiments.tables` for the outputs and :mod:`experiments.configs` for the presets.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("table1", argv)


if __name__ == "__main__":
    main()
