"""One process of the two-process sweep in ``test_multihost.py`` (test-only).

Started with ``SARNET_COORDINATOR`` / ``SARNET_NUM_PROCESSES`` /
``SARNET_PROCESS_ID`` and ``XLA_FLAGS=--xla_force_host_platform_device_count=2``;
argv[1] is a scratch directory. Runs, as every process of a multi-host launch
does, the same sweep (Python API, all-in-one call and split into calls) and the
documented CLI (``sweep --distributed``), then prints ``RESULT<json>``.

Hosts may differ in memory: process 1 pretends its devices have room for
almost nothing (``device_memory_budget`` = 1 byte) in the ``uneven_budget``
sweep, which must still be one program planned identically on both processes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sarnet_jax import sharding

started = sharding.initialize()  # from the SARNET_* variables

import jax  # noqa: E402
from _sweep_toy import ToyConfig  # noqa: E402

import sarnet_jax  # noqa: E402
from sarnet_jax import sweep as sweep_mod  # noqa: E402

SPACE = {"lr": [0.02, 0.05, 0.1]}
SEEDS = [0, 3]


def main() -> None:
    base = Path(sys.argv[1])
    pid = jax.process_index()
    out = {
        "started": started,
        "process_index": pid,
        "process_count": jax.process_count(),
        "device_count": jax.device_count(),
        "local_device_count": jax.local_device_count(),
    }
    run = lambda **kw: sarnet_jax.sweep.sweep(ToyConfig(), SPACE, SEEDS, metric="loss", mode="min", **kw)  # noqa: E731
    # each process is given its own out_dir, so the test can see who wrote
    results = [("one_call", run(out_dir=base / f"api_p{pid}")), ("split", run(max_parallel=1))]
    if pid == 1:
        real_budget = sharding.device_memory_budget
        sharding.device_memory_budget = lambda device, fraction=0.75: 1
    results.append(("uneven_budget", run()))
    if pid == 1:
        sharding.device_memory_budget = real_budget
    try:  # different arguments per process: an error on both, not a hang
        run(max_parallel=1 if pid == 0 else 2)
        out["mismatch_error"] = None
    except ValueError as err:
        out["mismatch_error"] = str(err)
    for name, result in results:
        out[name] = {
            "loss": result.metrics["loss"].tolist(),
            "w_err": result.metrics["w_err"].tolist(),
            "order": result.order,
            "calls": result.plan.num_calls,
            "num_devices": result.plan.num_devices,
            "processes": result.timing["processes"],
            "budget": result.timing["memory_budget_bytes"],
        }
    # the documented launch: the same command, the same --out, on every process
    sweep_mod.main(
        [
            "--distributed",
            "--algo",
            "_sweep_toy:ToyConfig",
            "--grid",
            "lr=0.02,0.05,0.1",
            "--seeds",
            "0,3",
            "--metric",
            "loss",
            "--mode",
            "min",
            "--out",
            str(base / "cli"),
        ]
    )
    print("RESULT" + json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
