"""Multi-host sweeps, for real: two processes on this machine.

``jax.distributed`` with the coordinator on 127.0.0.1 (a free port), CPU
collectives (gloo), two forced host devices per process, so one global mesh of
four devices over two processes. Both run the same small sweep
(``_multihost_worker.py``); the all-gathered result must equal the
single-process sweep, and only process 0 may write. A hard timeout kills both
processes (and only them) if the pair hangs.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import _xla_opt
import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
TIMEOUT_S = 300
NUM_PROCESSES = 2


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(scratch: Path) -> list[tuple[int, str, str]]:
    """Start both processes, wait (bounded), return ``(rc, stdout, stderr)`` each."""
    port = _free_port()
    base = dict(os.environ)
    base.pop("XLA_FLAGS", None)  # exactly two devices per process, whatever the suite runs with
    base.update(
        {
            "JAX_PLATFORMS": "cpu",
            "XLA_FLAGS": _xla_opt.with_flag("--xla_force_host_platform_device_count=2"),
            "JAX_CPU_COLLECTIVES_IMPLEMENTATION": "gloo",
            "SARNET_COORDINATOR": f"127.0.0.1:{port}",
            "SARNET_NUM_PROCESSES": str(NUM_PROCESSES),
            "PYTHONPATH": os.pathsep.join([str(TESTS), str(TESTS.parent), base.get("PYTHONPATH", "")]),
        }
    )
    procs = []
    try:
        for pid in range(NUM_PROCESSES):
            env = dict(base, SARNET_PROCESS_ID=str(pid))
            procs.append(
                subprocess.Popen(
                    [sys.executable, str(TESTS / "_multihost_worker.py"), str(scratch)],
                    env=env,
                    cwd=scratch,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                    start_new_session=True,  # its own process group: a timeout kills it and its children only
                )
            )
        deadline = time.monotonic() + TIMEOUT_S
        results = []
        for p in procs:
            try:
                stdout, stderr = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pytest.fail(f"multi-host sweep did not finish within {TIMEOUT_S} s")
            results.append((p.returncode, stdout, stderr))
        return results
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory):
    scratch = tmp_path_factory.mktemp("multihost")
    results = _launch(scratch)
    for pid, (rc, stdout, stderr) in enumerate(results):
        assert rc == 0, f"process {pid} exited {rc}:\n{stdout[-2000:]}\n{stderr[-6000:]}"
    parsed = []
    for _, stdout, _ in results:
        line = next(ln for ln in stdout.splitlines() if ln.startswith("RESULT"))
        parsed.append(json.loads(line[len("RESULT") :]))
    return scratch, results, parsed


@pytest.fixture(scope="module")
def single_process():
    """The same sweep in this (single) process, on one device."""
    import jax
    from _multihost_worker import SEEDS, SPACE
    from _sweep_toy import ToyConfig

    import sarnet_jax

    return sarnet_jax.sweep.sweep(ToyConfig(), SPACE, SEEDS, metric="loss", mode="min", devices=jax.devices()[:1])


def test_both_processes_see_one_global_mesh(two_processes):
    _, _, parsed = two_processes
    assert [r["process_index"] for r in parsed] == [0, 1]
    for r in parsed:
        assert r["started"] is True and r["process_count"] == 2
        assert (r["device_count"], r["local_device_count"]) == (4, 2)
        for name in ("one_call", "split", "uneven_budget"):
            assert r[name]["num_devices"] == 4 and r[name]["processes"] == 2
    assert parsed[0]["one_call"]["calls"] == 1 and parsed[0]["split"]["calls"] > 1


def test_hosts_with_different_memory_agree_on_one_plan(two_processes):
    _, results, parsed = two_processes
    # process 1 has (pretends to have) 1 byte: both plan with the smallest budget
    assert parsed[0]["uneven_budget"]["budget"] == parsed[1]["uneven_budget"]["budget"] == 1
    assert parsed[0]["uneven_budget"]["calls"] == parsed[1]["uneven_budget"]["calls"] == parsed[0]["split"]["calls"]
    # its warning is printed once (process 0), in real units
    warned = [ln for _, _, err in results for ln in err.splitlines() if "over the budget" in ln]
    assert len(warned) == 1 and "over the budget 1 B;" in warned[0], warned


def test_different_arguments_per_process_are_an_error_not_a_hang(two_processes):
    _, _, parsed = two_processes
    for r in parsed:
        assert r["mismatch_error"] is not None
        assert (
            r["mismatch_error"].startswith("sweep: the plan (") and "differs between processes" in r["mismatch_error"]
        )
        assert "same arguments on every process" in r["mismatch_error"]


def test_gathered_result_equals_the_single_process_sweep(two_processes, single_process):
    _, _, parsed = two_processes
    for r in parsed:  # every process holds the whole result
        for name in ("one_call", "split", "uneven_budget"):
            for metric in ("loss", "w_err"):
                np.testing.assert_allclose(
                    r[name][metric],
                    single_process.metrics[metric],
                    rtol=1e-6,
                    atol=1e-7,
                    err_msg=f"process {r['process_index']} {name} {metric}",
                )
            assert r[name]["order"] == single_process.order


def test_only_process_zero_writes(two_processes, single_process):
    scratch, results, _ = two_processes
    assert (scratch / "api_p0" / "sweep.json").is_file()
    assert not (scratch / "api_p1").exists()
    data = json.loads((scratch / "cli" / "sweep.json").read_text())
    assert data["timing"]["processes"] == 2 and len(data["timing"]["devices"]) == 4
    assert [r["point"] for r in data["ranking"]] == single_process.order
    assert sorted(p.name for p in (scratch / "cli" / "configs").iterdir()) == [f"point_{p}.json" for p in range(3)]
    # the CLI's table and "wrote ..." are printed by process 0 only
    assert "wrote " in results[0][1] and "wrote " not in results[1][1]
    assert "| rank |" in results[0][1] and "| rank |" not in results[1][1]
