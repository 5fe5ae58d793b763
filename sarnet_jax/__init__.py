"""sarnet-jax: SARNet and its communication baselines in JAX/Flax."""

__version__ = "0.1.0"

# before any JAX computation starts XLA:CPU's threads: fewer malloc arenas, so the resident memory
# of a long multi-device jitted call grows half as fast (sarnet_jax/_malloc.py); a bad SARNET_JAX_MALLOC_ARENAS is
# reported here, at import, with the variable named
from sarnet_jax import _malloc

_malloc.limit_malloc_arenas()


def __getattr__(name: str):
    # ``sarnet_jax.sweep`` (the sweep package): imported on first use so that
    # ``import sarnet_jax`` stays light (no jax import).
    if name == "sweep":
        import importlib

        return importlib.import_module("sarnet_jax.sweep")
    raise AttributeError(f"module 'sarnet_jax' has no attribute {name!r}")
