"""``python -m sarnet_jax.cli``: the ``sarnet-jax`` command line."""

import sys

from sarnet_jax.cli.main import main

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
