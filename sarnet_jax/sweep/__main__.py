"""``python -m sarnet_jax.sweep ...``: the ``sarnet-jax sweep`` command."""

import sys

from sarnet_jax.sweep.cli import main

sys.exit(main())
