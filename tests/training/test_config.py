"""Config base: validation messages name the field; JSON round trip."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import pytest

from sarnet_jax.training import Config, ConfigError, check_divides, check_float, check_int


@dataclasses.dataclass(frozen=True)
class Inner(Config):
    name: str = "a"
    kwargs: Mapping[str, int] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Outer(Config):
    size: int = 4
    rate: float = 0.5
    chunk: int = 2
    inner: Inner = Inner()
    teams: Mapping[str, Inner] = dataclasses.field(default_factory=dict)
    shape: tuple[int, ...] = (1, 2)

    def validate(self) -> None:
        check_int(self.size, "size", owner="Outer")
        check_float(self.rate, "rate", low=0.0, high=1.0, owner="Outer")
        check_divides(self.chunk, "chunk", self.size, "size", owner="Outer")


def test_round_trip_nested():
    cfg = Outer(size=6, chunk=3, inner=Inner("b", {"x": 1}), teams={"t": Inner("c")}, shape=(3,))
    back = Outer.from_json(cfg.to_json())
    assert back == cfg
    assert isinstance(back.teams["t"], Inner) and back.shape == (3,)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"size": 0}, "Outer.size must be >= 1, got 0"),
        ({"size": 2.0}, "Outer.size must be an int"),
        ({"size": True}, "Outer.size must be an int"),
        ({"rate": 1.5}, "Outer.rate must be in [0.0, 1.0], got 1.5"),
        ({"rate": float("nan")}, "Outer.rate must be finite"),
        ({"size": 5, "chunk": 2}, "Outer.chunk=2 must divide Outer.size=5"),
    ],
)
def test_invalid_values_name_the_field(kwargs, needle):
    with pytest.raises(ConfigError) as err:
        Outer(**kwargs)
    assert needle in str(err.value)


def test_replace_validates_and_rejects_unknown_fields():
    with pytest.raises(ConfigError, match="Outer.size"):
        Outer().replace(size=-1)
    with pytest.raises(ConfigError, match="no field"):
        Outer().replace(sizee=1)
    with pytest.raises(ConfigError, match="unknown field"):
        Outer.from_dict({"sizee": 1})
