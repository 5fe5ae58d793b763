import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import _xla_opt  # noqa: E402  (pytest puts tests/, this conftest's folder, on sys.path)

if _flags := _xla_opt.with_flag(os.environ.get("XLA_FLAGS", "")):
    os.environ["XLA_FLAGS"] = _flags  # before JAX starts its backend, which reads it once

# A persistent compilation cache shared by the xdist workers and the tests' own subprocesses. The suite is
# compile-bound; a rerun with a warm cache skips the compiles of unchanged programs (tests/test_rollout.py:
# 11.5 s -> 3.9 s). On a cold cache (CI's clean clone) it gains little: the whole default suite took 1,505 s
# against 1,565 s without it, both beside two training runs on this 2-core machine (within the noise), as
# most repeated programs repeat within one file, on one worker. The key is the HLO, the compile options and
# the jax version, so a code change only misses, never hits a stale entry.
# SARNET_TEST_JAX_CACHE=off disables it; a JAX_COMPILATION_CACHE_DIR already set is kept (and never cleared).
if os.environ.get("SARNET_TEST_JAX_CACHE", "") != "off":
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # the suite's compiles are short
    # Bounded here, not by JAX's jax_compilation_cache_max_size: that LRU mode locks and scans the whole
    # directory on every write (the suite took 2,090 s with it, under the same load as above). The suite's own
    # cache is cleared when a session starts past 2 GiB (the xdist controller's import; the workers find it
    # small).
    _cache = os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache", "jax-compilation"
    )
    if os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache) == _cache and (
        "PYTEST_XDIST_WORKER" not in os.environ and os.path.isdir(_cache)
    ):
        import shutil

        _size = sum(e.stat().st_size for e in os.scandir(_cache) if e.is_file())
        if _size > 2 * 1024**3:
            shutil.rmtree(_cache, ignore_errors=True)

import jax  # noqa: E402

jax.config.update("jax_platforms", "cpu")
