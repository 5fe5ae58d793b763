"""The test suite's XLA backend optimisation level, for ``conftest.py`` and for
the tests that start their own Python processes.

The suite is compile-bound: its programs are tiny, so XLA's backend (LLVM)
optimisation buys nothing at run time and costs about 40 % of the suite's
time on 2 cores (1,632 s → 974 s for the default suite on this machine,
everything else equal). ``SARNET_TEST_XLA_OPT=default`` compiles as users'
runs do; the CI's 4-device pass runs that way."""

from __future__ import annotations

import os

#: the flag the suite adds to ``XLA_FLAGS``
FLAG = "--xla_backend_optimization_level=0"
#: the flag's name, to find a level the caller already chose
_NAME = FLAG.split("=", 1)[0]


def enabled() -> bool:
    """Whether the suite lowers XLA's backend optimisation (unless ``SARNET_TEST_XLA_OPT=default``)."""
    return os.environ.get("SARNET_TEST_XLA_OPT", "") != "default"


def with_flag(flags: str) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with the suite's optimisation level
    appended, unless disabled or ``flags`` already sets a level."""
    if not enabled() or _NAME in flags:
        return flags
    return f"{flags} {FLAG}".strip()
