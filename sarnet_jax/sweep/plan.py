"""How a sweep's runs are laid out on the devices and in calls, and what a
compiled call needs in memory."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from sarnet_jax.validation import check_int


@dataclasses.dataclass(frozen=True)
class Plan:
    """How ``num_points × num_seeds`` runs are laid out on the devices.

    A group is one point with ``seeds_per_group`` consecutive seeds; groups are
    ordered point-major. Each call runs ``groups_per_call`` groups (a multiple
    of ``num_devices``, ``groups_per_call / num_devices`` per device) as one
    nested vmap; ``num_calls`` calls of the same compiled program cover all
    groups, the last padded with ``padding`` copies of a real group."""

    num_points: int
    num_seeds: int
    num_devices: int
    seeds_per_group: int
    groups_per_call: int

    @property
    def num_groups(self) -> int:
        return self.num_points * (self.num_seeds // self.seeds_per_group)

    @property
    def num_calls(self) -> int:
        return math.ceil(self.num_groups / self.groups_per_call)

    @property
    def padding(self) -> int:
        return self.num_calls * self.groups_per_call - self.num_groups

    @property
    def runs_per_device(self) -> int:
        """Runs vmapped together on one device in one call."""
        return self.groups_per_call // self.num_devices * self.seeds_per_group

    def group(self, index: int) -> tuple[int, int]:
        """``(point, first seed index)`` of group ``index``."""
        blocks = self.num_seeds // self.seeds_per_group
        return index // blocks, (index % blocks) * self.seeds_per_group


def make_plan(num_points: int, num_seeds: int, num_devices: int, capacity: int | None = None) -> Plan:
    """The layout with the fewest calls, then the least padding, then the
    largest seed blocks, such that at most ``capacity`` runs share one device
    in one call (``None``: unlimited)."""
    for name, value in (("num_points", num_points), ("num_seeds", num_seeds), ("num_devices", num_devices)):
        check_int(value, name, maximum=None, owner="make_plan")
    if capacity is not None:
        check_int(capacity, "capacity", maximum=None, owner="make_plan")
    total = num_points * num_seeds
    # no device needs more than its even share of all runs
    cap = math.ceil(total / num_devices) if capacity is None else min(capacity, math.ceil(total / num_devices))
    best, best_key = None, None
    for block in (d for d in range(1, num_seeds + 1) if num_seeds % d == 0 and d <= cap):
        groups = num_points * (num_seeds // block)
        per_device = max(1, min(cap // block, math.ceil(groups / num_devices)))
        plan = Plan(num_points, num_seeds, num_devices, block, per_device * num_devices)
        key = (plan.num_calls, plan.padding * block, -block)
        if best_key is None or key < best_key:
            best, best_key = plan, key
    assert best is not None  # block 1 always qualifies (cap >= 1)
    return best


def memory_bytes(compiled: Any) -> int | None:
    """Per-device bytes a compiled program needs (arguments + outputs +
    temporaries − aliased), or None where the backend does not say."""
    try:
        stats = compiled.memory_analysis()
    except (NotImplementedError, RuntimeError, AttributeError):
        return None
    if stats is None:
        return None
    total = (
        stats.argument_size_in_bytes
        + stats.output_size_in_bytes
        + stats.temp_size_in_bytes
        + stats.generated_code_size_in_bytes
        - stats.alias_size_in_bytes
    )
    return int(total)


def format_bytes(num_bytes: float) -> str:
    """``num_bytes`` in the largest binary unit that keeps it >= 1 (B, KiB,
    MiB, GiB, TiB), three significant figures: ``"6.18 KiB"``, ``"512 B"``."""
    value = float(num_bytes)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(value) < 1024:
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.3g} {unit}"
        value /= 1024
    return f"{value:.3g} TiB"
