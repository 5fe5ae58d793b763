"""Imports every environment module so that each registers its names.

Each environment family appends its own import here."""
from envs import mpe  # noqa: F401,E402
from envs import traffic_junction  # noqa: F401,E402
