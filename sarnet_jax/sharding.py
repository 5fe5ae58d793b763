"""Spreading independent runs over every device and host JAX can see.

A sweep (or a batch of seeds) is a set of independent training runs laid out
on one leading *run* axis. This module shards that axis over a 1-D device
mesh, so one command uses 1 CPU, 8 GPUs or a TPU slice, on one host or many:

- :func:`initialize` starts ``jax.distributed`` when the launch asks for it
  (explicit arguments, the ``SARNET_*`` environment variables, or the cluster
  auto-detection of SLURM / Open MPI / Cloud TPU); a no-op on one process.
- :func:`run_mesh` builds the ``Mesh(devices, ("runs",))``;
  :func:`run_sharding` the ``NamedSharding`` that splits a leading axis over it.
- :func:`put_global` turns a host array that every process holds identically
  into a global ``jax.Array`` laid out with that sharding (each process only
  materialises its addressable shards).
- :func:`gather` brings a (possibly multi-host) result back to every host as
  numpy.
- :func:`pad_to_multiple` pads a leading axis (by repeating its last row) so
  it divides evenly over the devices.
- :func:`min_over_processes` makes every process agree on a host-dependent
  integer (e.g. a memory budget), so all of them plan the same program;
  :func:`check_same_on_all_processes` turns a disagreement that is left (e.g.
  different arguments per process) into an error instead of a hang.

Launch commands are in ``docs/scaling.md``.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import os
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

#: name of the mesh axis that independent runs are spread over
RUN_AXIS = "runs"
#: mesh axis over the environment shards of one data-parallel PPO run (``env_shards``)
ENV_SHARD_AXIS = "env_shards"

#: ``SARNET_CPU_DEVICES``: how many devices :func:`use_cpu_cores` asks for (``1`` turns it off)
ENV_CPU_DEVICES = "SARNET_CPU_DEVICES"
_HOST_COUNT_FLAG = "--xla_force_host_platform_device_count"

_ENV_COORDINATOR = "SARNET_COORDINATOR"
_ENV_NUM_PROCESSES = "SARNET_NUM_PROCESSES"
_ENV_PROCESS_ID = "SARNET_PROCESS_ID"


def initialize(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    auto: bool = False,
) -> bool:
    """Start multi-host JAX if this launch is multi-process; return whether it did.

    Precedence: explicit arguments, then ``SARNET_COORDINATOR`` (``host:port``
    of process 0), ``SARNET_NUM_PROCESSES`` and ``SARNET_PROCESS_ID``; with
    ``auto=True`` and none of those, ``jax.distributed.initialize()`` is
    called bare so JAX auto-detects SLURM, Open MPI or a Cloud TPU slice.
    Without any of these it does nothing (one process). Must run before the
    first computation touches a device. Calling it again after a successful
    start is a no-op.
    """
    coordinator_address = coordinator_address or os.environ.get(_ENV_COORDINATOR)
    if num_processes is None and os.environ.get(_ENV_NUM_PROCESSES):
        num_processes = _env_int(_ENV_NUM_PROCESSES)
    if process_id is None and os.environ.get(_ENV_PROCESS_ID):
        process_id = _env_int(_ENV_PROCESS_ID)
    if _distributed_started():
        return True
    if coordinator_address is None and num_processes is None and process_id is None:
        if not auto:
            return False
        jax.distributed.initialize()
        return True
    missing = [
        name
        for name, value in (
            ("coordinator_address", coordinator_address),
            ("num_processes", num_processes),
            ("process_id", process_id),
        )
        if value is None
    ]
    if missing:
        raise ValueError(
            f"initialize: multi-host launch needs coordinator_address, num_processes and process_id "
            f"(or {_ENV_COORDINATOR}, {_ENV_NUM_PROCESSES}, {_ENV_PROCESS_ID}); missing {missing}"
        )
    if not 0 <= process_id < num_processes:
        raise ValueError(f"initialize: process_id={process_id} must be in [0, num_processes={num_processes})")
    jax.distributed.initialize(
        coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id
    )
    return True


def use_cpu_cores(count: int | None = None) -> int | None:
    """Let JAX's CPU backend show ``count`` devices (default
    ``SARNET_CPU_DEVICES``, else the cores this process may use), so that
    independent runs (vmapped seeds, sweep points) are split over the cores:
    XLA runs one program's small operations on one core, and a vmapped batch
    of runs is still one program. Measured on 2 cores
    (``experiments/results/bench_sweep_scaling``): 8 seeds of a small TD3
    config took 4.2× one seed's time split over 2 devices, 7.9× on one. One
    run is not split (it runs on the first device as before), and other
    backends (GPU, TPU) are unaffected.

    Appends ``--xla_force_host_platform_device_count=<count>`` to
    ``XLA_FLAGS``. Does nothing (returns None) when ``XLA_FLAGS`` already
    sets that count, when ``count <= 1``, or when JAX's backends are already
    initialised (the flag is read once, at initialisation); otherwise returns
    the count. The ``sarnet-jax`` command calls it before anything touches a
    device; call it first thing in a script for the same effect."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _HOST_COUNT_FLAG in flags:
        return None
    if count is None:
        count = _env_int(ENV_CPU_DEVICES) if os.environ.get(ENV_CPU_DEVICES) else _usable_cores()
    if count <= 1 or _backends_initialized():
        return None
    os.environ["XLA_FLAGS"] = f"{flags} {_HOST_COUNT_FLAG}={count}".strip()
    return count


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _backends_initialized() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # private module moved: assume the worst, change nothing
        return True
    check = getattr(xla_bridge, "backends_are_initialized", None)
    return True if check is None else bool(check())


def _env_int(name: str) -> int:
    raw = os.environ[name]
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"environment variable {name} must be an int, got {raw!r}") from None


def _distributed_started() -> bool:
    return bool(jax.distributed.is_initialized())


def is_main_process() -> bool:
    """True on the process that writes files (process 0)."""
    return jax.process_index() == 0


def run_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh named ``"runs"`` over ``devices`` (default: every device of
    every process, ``jax.devices()``)."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("run_mesh: devices must not be empty")
    if len({d.id for d in devices}) != len(devices):
        raise ValueError(f"run_mesh: devices must be distinct, got ids {[d.id for d in devices]}")
    return Mesh(np.array(devices, dtype=object), (RUN_AXIS,))


_ENV_SHARDS_ON_DEVICES: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "sarnet_jax_env_shards_on_devices", default=True
)


@contextlib.contextmanager
def env_shards_vmapped():
    """Within this context :func:`env_shard_mesh` is None: programs traced here
    vmap their environment shards on one device. The sweep traces in it, since
    it already splits its runs over the devices."""
    token = _ENV_SHARDS_ON_DEVICES.set(False)
    try:
        yield
    finally:
        _ENV_SHARDS_ON_DEVICES.reset(token)


def env_shard_mesh(num_shards: int) -> Mesh | None:
    """A 1-D mesh (axis :data:`ENV_SHARD_AXIS`) of this process's first
    ``num_shards`` devices, one environment shard of a data-parallel PPO run
    each, or None when there is one shard, the process has fewer devices, or
    inside :func:`env_shards_vmapped` (the shards are then vmapped on one
    device)."""
    devices = jax.local_devices()
    if num_shards <= 1 or len(devices) < num_shards or not _ENV_SHARDS_ON_DEVICES.get():
        return None
    return Mesh(np.array(devices[:num_shards], dtype=object), (ENV_SHARD_AXIS,))


def run_sharding(mesh: Mesh) -> NamedSharding:
    """Split the leading axis over the mesh's ``"runs"`` axis; replicate the rest."""
    return NamedSharding(mesh, PartitionSpec(RUN_AXIS))


def pad_to_multiple(tree: Any, multiple: int) -> tuple[Any, int]:
    """Pad every leaf's leading axis to a multiple of ``multiple`` by repeating
    its last row; returns ``(padded, original_length)``.

    Repeating a real row (not zeros) keeps padded runs numerically ordinary
    (no NaN from zero learning rates or keys); their results are dropped."""
    if multiple < 1:
        raise ValueError(f"pad_to_multiple: multiple must be >= 1, got {multiple}")
    leaves = jax.tree.leaves(tree)
    if not leaves:
        raise ValueError("pad_to_multiple: tree has no leaves")
    length = int(np.shape(leaves[0])[0])
    if any(int(np.shape(x)[0]) != length for x in leaves):
        raise ValueError(f"pad_to_multiple: leading axes differ: {[np.shape(x) for x in leaves]}")
    if length == 0:
        raise ValueError("pad_to_multiple: leading axis is empty")
    target = math.ceil(length / multiple) * multiple
    if target == length:
        return tree, length

    def pad(x):
        x = np.asarray(x)
        return np.concatenate([x, np.repeat(x[-1:], target - length, axis=0)], axis=0)

    return jax.tree.map(pad, tree), length


def put_global(tree: Any, sharding: NamedSharding) -> Any:
    """Host numpy leaves (identical on every process) → global ``jax.Array``
    leaves laid out with ``sharding``; each process builds only the shards on
    its own devices, so this works unchanged on one host or many."""

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def gather(tree: Any) -> Any:
    """Global arrays → numpy on every process (an all-gather across hosts when
    there are several; a device-to-host copy otherwise)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, jax.device_get(tree))


def min_over_processes(value: int) -> int:
    """The smallest of ``value`` over all processes (``value`` itself on one).

    Every process of a multi-host launch must compile the same program, so
    anything a plan depends on that can differ between hosts (a memory budget
    read from the local device or RAM) is agreed on first. Exact for any
    non-negative int below 2**62 (sent as two int32 halves, since jax's default
    int32 would truncate byte counts)."""
    value = int(value)
    if jax.process_count() == 1:
        return value
    if not 0 <= value < 2**62:
        raise ValueError(f"min_over_processes: value must be in [0, 2**62), got {value}")
    from jax.experimental import multihost_utils

    halves = np.array([value >> 31, value & (2**31 - 1)], np.int32)
    gathered = np.asarray(multihost_utils.process_allgather(halves)).reshape(-1, 2)
    return min((int(hi) << 31) | int(lo) for hi, lo in gathered)


def check_same_on_all_processes(what: str, values: Sequence[int]) -> None:
    """Raise ``ValueError`` (on every process) unless every process passes the
    same int32 ``values``: a multi-host launch whose processes planned
    different programs would otherwise wait forever in the first collective."""
    if jax.process_count() == 1:
        return
    from jax.experimental import multihost_utils

    mine = np.asarray(values, np.int32).reshape(-1)
    gathered = np.asarray(multihost_utils.process_allgather(mine)).reshape(jax.process_count(), -1)
    if not np.all(gathered == gathered[0]):
        shown = "; ".join(f"process {i}: {tuple(int(v) for v in row)}" for i, row in enumerate(gathered))
        raise ValueError(
            f"{what} differs between processes ({shown}); run the same command with the same arguments on every process"
        )


def local_device(devices: Sequence[jax.Device]) -> jax.Device:
    """The first of ``devices`` that belongs to this process (memory stats are
    only readable there); the first device when none does."""
    devices = list(devices)
    here = jax.process_index()
    return next((d for d in devices if d.process_index == here), devices[0])


def device_memory_budget(device: jax.Device, fraction: float = 0.75) -> int:
    """Bytes one device can give a sweep: ``fraction`` of its memory limit
    (accelerators), or of physical RAM shared by the host's CPU devices."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"device_memory_budget: fraction must be in (0, 1], got {fraction}")
    stats = None
    try:
        stats = device.memory_stats()
    except (RuntimeError, NotImplementedError):
        stats = None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"] * fraction)
    try:
        physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        physical = 8 * 2**30  # no sysconf (non-POSIX): assume a modest 8 GiB host
    local_cpus = max(1, sum(d.platform == device.platform for d in jax.local_devices()))
    return int(physical * fraction / local_cpus)


__all__ = [
    "ENV_SHARD_AXIS",
    "RUN_AXIS",
    "device_memory_budget",
    "env_shard_mesh",
    "env_shards_vmapped",
    "gather",
    "initialize",
    "is_main_process",
    "check_same_on_all_processes",
    "local_device",
    "min_over_processes",
    "pad_to_multiple",
    "put_global",
    "run_mesh",
    "run_sharding",
]
