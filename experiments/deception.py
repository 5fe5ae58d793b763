"""Physical deception, 4 agents v 2 adversaries (adversaries CommNet).

``python -m experiments.deception --seeds 5 [--budget STEPS] [--quick]``; see
:mod:`experiments.tables` for the outputs and :mod:`experiments.configs` for the presets.
"""

from experiments.tables import run_table


def main(argv: list[str] | None = None) -> dict:
    return run_table("deception", argv)


if __name__ == "__main__":
    main()
