"""``python -m sarnet_jax``: the ``sarnet-jax`` command line (see :mod:`sarnet_jax.cli`)."""

from sarnet_jax.cli import entry

entry()
