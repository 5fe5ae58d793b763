"""Table 2: predator-prey 6v2 and 12v4 (prey CommNet) and traffic junction N = 6, 10, 20.

``python -m experiments.table2 --seeds 5 [--budget STEPS] [--quick]``; see
:mod:`experiments.tables` for the outputs and :mod:`experiments.configs` for the presets.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("table2", argv)


if __name__ == "__main__":
    main()
