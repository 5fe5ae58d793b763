"""sarnet-jax: SARNet and its communication baselines in JAX/Flax."""

__version__ = "0.1.0"


def __getattr__(name: str):
    # ``sarnet_jax.sweep`` (the sweep package): imported on first use so that
    # ``import sarnet_jax`` stays light (no jax import).
    if name == "sweep":
        import importlib

        return importlib.import_module("sarnet_jax.sweep")
    raise AttributeError(f"module 'sarnet_jax' has no attribute {name!r}")
