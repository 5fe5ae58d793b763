"""The memory-unit ablation: SARNet with and without its memory on cooperative navigation N = 6.

``python -m experiments.memory --seeds 5 [--budget STEPS] [--quick]``; see
:mod:`experiments.tables` for the outputs and :mod:`experiments.configs` for the presets.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("memory", argv)


if __name__ == "__main__":
    main()
