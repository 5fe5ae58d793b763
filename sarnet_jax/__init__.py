"""sarnet-jax: SARNet and its communication baselines in JAX/Flax."""

__version__ = "0.1.0"
