"""The suite's XLA optimisation switch (tests/_xla_opt.py, set by conftest.py)."""

from __future__ import annotations

import os

import _xla_opt


def test_the_flag_is_appended_once_and_never_over_a_chosen_level(monkeypatch):
    monkeypatch.delenv("SARNET_TEST_XLA_OPT", raising=False)
    assert _xla_opt.with_flag("") == _xla_opt.FLAG
    count = "--xla_force_host_platform_device_count=4"
    assert _xla_opt.with_flag(count) == f"{count} {_xla_opt.FLAG}"
    assert _xla_opt.with_flag(_xla_opt.with_flag(count)) == f"{count} {_xla_opt.FLAG}"
    assert _xla_opt.with_flag("--xla_backend_optimization_level=2") == "--xla_backend_optimization_level=2"
    monkeypatch.setenv("SARNET_TEST_XLA_OPT", "default")
    assert _xla_opt.with_flag(count) == count and _xla_opt.with_flag("") == ""


def test_this_process_runs_with_the_suites_setting():
    flags = os.environ.get("XLA_FLAGS", "")
    assert (_xla_opt.FLAG in flags) == _xla_opt.enabled() or "xla_backend_optimization_level" in flags
