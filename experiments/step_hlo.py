"""Fingerprints of every environment's compiled step, to show a refactor left it alone.

``python -m experiments.step_hlo --out fingerprints.json`` compiles
``jit(vmap(env.step))`` at 64 environments for each preset below and hashes
XLA's optimised HLO text after removing what names the source (file names,
line numbers, stack frames, the module name). Two checkouts that print the same
hash for an environment run the same program for its step, so its throughput
cannot differ between them except by machine noise; timing runs alone, on
these shared 2-core machines, vary by ±30 % between identical runs.

Run it from each checkout (``PYTHONPATH=<checkout>``) and compare the JSON
files; ``--keep DIR`` also writes the stripped HLO texts for ``diff``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from pathlib import Path

import jax

import envs

#: (registered name, keyword arguments) of the environments fingerprinted
PRESETS: tuple[tuple[str, dict], ...] = (
    ("traffic_junction", {}),
    ("tj6", {}),
    ("tj10", {}),
    ("tj20", {}),
    ("simple_spread", {}),
    ("cooperative_navigation", {"num_agents": 6}),
    ("predator_prey", {"num_predators": 6, "num_prey": 2}),
    ("physical_deception", {"num_agents": 4, "num_adversaries": 2}),
)

# lines of the stack-frame tables (``3 "path/file.py"``, ``3 {file_name_id=...}``)
_FRAME_LINE = re.compile(r"^\d+ (\"|\{).*$\n?", re.M)
_LOCATION = re.compile(r", (metadata=\{[^}]*\}|stack_frame_id=\d+)")
_MODULE = re.compile(r"^HloModule \S+", re.M)


def stripped_hlo(text: str) -> str:
    """Optimised HLO text without anything that names the source code."""
    return _MODULE.sub("HloModule m", _LOCATION.sub("", _FRAME_LINE.sub("", text)))


def compiled_hlo(fn, *args) -> str:
    """The stripped optimised HLO of ``jit(fn)`` at these arguments."""
    return stripped_hlo(jax.jit(fn).lower(*args).compile().as_text())


def step_hlo(name: str, kwargs: dict, num_envs: int = 64) -> str:
    """The stripped optimised HLO of ``jit(vmap(env.step))`` at ``num_envs``."""
    env, params = envs.make(name, **kwargs)
    keys = jax.random.split(jax.random.key(0), num_envs)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    actions = jax.vmap(env.sample_actions)(keys)
    return compiled_hlo(jax.vmap(env.step, in_axes=(0, 0, 0, None)), keys, state, actions, params)


def main(argv: list[str] | None = None) -> dict[str, str]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write {environment: sha256 prefix} here")
    parser.add_argument("--keep", type=Path, help="also write each stripped HLO text into this directory")
    args = parser.parse_args(argv)
    prints = {}
    for name, kwargs in PRESETS:
        text = step_hlo(name, kwargs)
        label = name + "".join(f",{k}={v}" for k, v in kwargs.items())
        prints[label] = hashlib.sha256(text.encode()).hexdigest()[:16]
        print(f"{label}: {prints[label]}", flush=True)
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            (args.keep / f"{label}.hlo").write_text(text)
    if args.out:
        args.out.write_text(json.dumps(prints, indent=2) + "\n")
    return prints


if __name__ == "__main__":
    main()
