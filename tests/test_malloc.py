"""The malloc-arena limit set on ``import sarnet_jax`` (``sarnet_jax/_malloc.py``)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sarnet_jax import _malloc

ROOT = Path(__file__).resolve().parents[1]

# a jitted loop on XLA:CPU's thread pool, then glibc's per-arena report (stderr, one "Arena k:" each)
PROBE = """
import ctypes, sys
import sarnet_jax, jax, jax.numpy as jnp
x = jnp.full((256, 256), 0.01)
jax.jit(lambda x: jax.lax.fori_loop(0, 50, lambda i, y: jnp.tanh(y @ x), x))(x).block_until_ready()
print("applied", sarnet_jax._malloc.applied, flush=True)
sys.stderr.flush()
ctypes.CDLL("libc.so.6").malloc_stats()
"""


def _probe(**env: str) -> tuple[str, int]:
    base = {k: v for k, v in os.environ.items() if k not in ("MALLOC_ARENA_MAX", _malloc.ENV_VAR)}
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
        env={**base, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT), **env},
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    arenas = sum(line.startswith("Arena ") for line in out.stderr.splitlines())
    return out.stdout.strip().splitlines()[-1], arenas


def test_requested_arenas_respects_the_users_choice_and_names_a_bad_value():
    assert _malloc.requested_arenas({}) == _malloc.DEFAULT_ARENAS == 2
    assert _malloc.requested_arenas({_malloc.ENV_VAR: "4"}) == 4
    assert _malloc.requested_arenas({_malloc.ENV_VAR: " "}) == 2
    # 0: glibc's default; the user's MALLOC_ARENA_MAX (read by glibc at start-up) wins over both
    assert _malloc.requested_arenas({_malloc.ENV_VAR: "0"}) is None
    assert _malloc.requested_arenas({"MALLOC_ARENA_MAX": "8", _malloc.ENV_VAR: "4"}) is None
    assert _malloc.limit_malloc_arenas({"MALLOC_ARENA_MAX": "8"}) is None
    for bad in ("two", "-1", "1.5"):
        with pytest.raises(ValueError, match=f"{_malloc.ENV_VAR} must be a whole number >= 0"):
            _malloc.requested_arenas({_malloc.ENV_VAR: bad})


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's arenas")
def test_import_limits_the_arenas_a_jitted_call_spreads_over():
    applied, arenas = _probe()
    assert applied == "applied 2" and 1 <= arenas <= 2
    applied, arenas = _probe(**{_malloc.ENV_VAR: "1"})
    assert applied == "applied 1" and arenas == 1
    # opted out: nothing set (glibc's default, 8 per core, however many the threads create)
    applied, _ = _probe(**{_malloc.ENV_VAR: "0"})
    assert applied == "applied None"


def test_a_bad_variable_fails_the_import_with_its_name():
    out = subprocess.run(
        [sys.executable, "-c", "import sarnet_jax"],
        env={**os.environ, "PYTHONPATH": str(ROOT), _malloc.ENV_VAR: "lots"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0 and f"{_malloc.ENV_VAR} must be a whole number" in out.stderr
