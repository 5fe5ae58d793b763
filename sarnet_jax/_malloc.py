"""Fewer glibc malloc arenas for long CPU runs, set when ``sarnet_jax`` is imported.

glibc gives each thread that contends for the heap its own arena, up to 8 per
core. While one long jitted call runs on 2 XLA:CPU devices (the ``sarnet-jax``
command's one device per core), the process's resident memory grows for as
long as the call runs: about 0.25 GB/min on a 2-run TJ10 sweep at glibc's 16
arenas, until the kernel's OOM killer ends the process. Two arenas halve that
slope; on one device the same sweep does not grow at all
(``experiments/results/cpu_memory_growth/``, which also times the limit's cost:
segment-time ratios of 0.95–1.19 on one device, too noisy to say more).

The limit only takes effect for arenas not yet created, so it is set here,
on import, before JAX starts its backend (importing ``jax`` starts nothing;
the first computation does). Nothing is changed where the user chose
already: ``MALLOC_ARENA_MAX`` in the environment (glibc read it at start-up)
or ``SARNET_JAX_MALLOC_ARENAS`` (a count; ``0`` leaves glibc's default), nor
outside glibc (macOS, musl).
"""

from __future__ import annotations

import ctypes
import os
import sys

#: the environment variable that overrides :data:`DEFAULT_ARENAS` (``0``: leave glibc's default)
ENV_VAR = "SARNET_JAX_MALLOC_ARENAS"
#: the arena count set on import
DEFAULT_ARENAS = 2
# glibc's <malloc.h>: mallopt's parameter for the arena limit
_M_ARENA_MAX = -8

#: the limit this process set (None: none was set); see :func:`limit_malloc_arenas`
applied: int | None = None


def requested_arenas(environ: dict[str, str] | os._Environ = os.environ) -> int | None:
    """The arena count to set for ``environ``: None where ``MALLOC_ARENA_MAX`` is
    set (the user's own limit, already in force) or ``SARNET_JAX_MALLOC_ARENAS``
    is ``0``; that variable's count where given; otherwise :data:`DEFAULT_ARENAS`.

    Raises ValueError naming the variable when it is not a whole number ≥ 0."""
    if "MALLOC_ARENA_MAX" in environ:
        return None
    raw = environ.get(ENV_VAR)
    if raw is None or raw.strip() == "":
        return DEFAULT_ARENAS
    try:
        n = int(raw)
    except ValueError:
        n = -1
    if n < 0:
        raise ValueError(f"{ENV_VAR} must be a whole number >= 0 (0: glibc's default arenas), got {raw!r}")
    return n or None


def limit_malloc_arenas(environ: dict[str, str] | os._Environ = os.environ) -> int | None:
    """Set glibc's arena limit to :func:`requested_arenas`; returns the limit set,
    or None where none was (nothing requested, or not glibc)."""
    global applied
    n = requested_arenas(environ)
    if n is None or not sys.platform.startswith("linux"):
        return None
    try:
        # the process's own symbols: libc is loaded already (find_library would run ldconfig at import)
        ok = ctypes.CDLL(None).mallopt(_M_ARENA_MAX, n) == 1
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return None
    applied = n if ok else None
    return applied
