"""``python -m sarnet_jax``: the ``sarnet-jax`` command line (see :mod:`sarnet_jax.cli`)."""

import sys

from sarnet_jax.cli import main

sys.exit(main())
