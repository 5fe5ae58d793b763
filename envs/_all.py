"""Imports every environment module so that each registers its names.

Each environment family appends its own import here."""

from envs import (
    mpe,  # noqa: F401,E402
    traffic_junction,  # noqa: F401,E402
)


def _jaxmarl(**kwargs):
    """``envs.make("jaxmarl", env_id="MPE_simple_spread_v3", ...)``: a homogeneous
    JaxMARL environment through :mod:`envs.jaxmarl_adapter` (needs the extra)."""
    from envs.jaxmarl_adapter import make_from_jaxmarl

    return make_from_jaxmarl(**kwargs)


from envs.registry import register  # noqa: E402

register("jaxmarl", _jaxmarl)
