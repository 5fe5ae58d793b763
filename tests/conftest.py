import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import _xla_opt  # noqa: E402  (pytest puts tests/, this conftest's folder, on sys.path)

if _flags := _xla_opt.with_flag(os.environ.get("XLA_FLAGS", "")):
    os.environ["XLA_FLAGS"] = _flags  # before JAX starts its backend, which reads it once

# A persistent compilation cache shared by the xdist workers and the tests' own subprocesses. The suite is
# compile-bound and many tests compile the same tiny programs (the same probe config under new closures,
# which jit's in-memory cache keys apart, but whose HLO is identical): on a cold cache that alone took 23 %
# off three TD3/REINFORCE test files (525 s -> 406 s, side by side on this 2-core machine), and a warm
# cache (a developer's rerun) skips the compiles of unchanged programs. The key is the HLO, the compile
# options and the jax version, so a code change only misses, never hits a stale entry.
# SARNET_TEST_JAX_CACHE=off disables it; a JAX_COMPILATION_CACHE_DIR already set is kept.
if os.environ.get("SARNET_TEST_JAX_CACHE", "") != "off":
    _root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(_root, ".pytest_cache", "jax-compilation"))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # the suite's compiles are short
    try:  # JAX's size bound needs filelock (the test extra pins it); without it the cache is unbounded
        import filelock  # noqa: F401

        os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2 * 1024**3))  # LRU eviction past 2 GiB
    except ImportError:
        pass

import jax  # noqa: E402

jax.config.update("jax_platforms", "cpu")
