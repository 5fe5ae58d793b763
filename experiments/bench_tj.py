"""Traffic-junction throughput: env-steps per second of the pure-JAX
environment at 1 … 16384 parallel environments, for ``tj6`` / ``tj10`` /
``tj20``, against the original numpy environment (IC3Net's ``ic3net-envs``) on
the same work.

Work per env-step (both sides): draw uniform random actions for every slot,
take one step with the full observation, and reset when the episode ends
(JAX: auto-reset inside ``env.step``; original: ``reset()`` every
``max_steps`` steps). The JAX side runs ``--steps`` steps per jitted call as a
``lax.scan`` of ``vmap(env.step)`` and carries the observation through the scan
so it is materialised every step. The original runs one environment serially
(its throughput does not depend on how many copies one would run) and builds
the ``[N, obs_dim]`` float observation array from the env's nested tuples, as
IC3Net's ``GymWrapper`` does before every forward pass.

Observation bytes per second = env-steps/s × N × obs_dim × 4 (float32 written
by the JAX env; the original's float64 array would be twice that).

``--layouts onehot compact`` also measures the JAX env with
``compact_obs=True`` (each car's window as cell labels and car counts,
``2 + 2K`` numbers instead of ``2 + K·vocab``; exactly the same information,
see ``TrafficJunction.expand_observation``), next to IC3Net's one-hot layout in
the same run.

The original is not part of this project: fetch IC3Net/IC3Net yourself and
pass ``--ic3net-envs /path/to/IC3Net/ic3net-envs``; the script stubs ``gym``
(the env only uses ``gym.Env`` and ``gym.spaces``) and applies, at run time,
the two numpy-2 compatibility fixes of ``traffic_junction.md`` §1.13 to the
loaded module (no behaviour change). Without that flag the original is skipped.

Usage::

    python experiments/bench_tj.py --ic3net-envs /tmp/ic3/ic3net-envs
    python experiments/bench_tj.py --batch-sizes 1 64 4096 --min-time 0.5
    python experiments/bench_tj.py --layouts onehot compact --batch-sizes 1024 4096

Writes ``experiments/results/bench_tj.json`` and ``bench_tj.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import types
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

import envs
from experiments._timing import time_calls

PRESETS = ("tj6", "tj10", "tj20")
LAYOUTS = ("onehot", "compact")
DEFAULT_BATCHES = (1, 4, 16, 64, 256, 1024, 4096, 16384)
RESULTS = Path(__file__).resolve().parent / "results"


@dataclass(frozen=True)
class BenchConfig:
    """What to measure.

    - ``presets``: registered traffic-junction names.
    - ``batch_sizes``: numbers of parallel environments.
    - ``steps``: env steps per jitted call (one ``lax.scan``).
    - ``min_time``: seconds of timed calls per point (at least ``min_reps``).
    - ``ic3net_envs``: path to the original ``ic3net-envs`` folder, or None.
    - ``original_time``: seconds of original-env stepping per preset.
    - ``layouts``: observation layouts of the JAX env (``onehot``, ``compact``).
    """

    presets: tuple[str, ...] = PRESETS
    batch_sizes: tuple[int, ...] = DEFAULT_BATCHES
    steps: int = 20
    min_time: float = 1.0
    min_reps: int = 2
    ic3net_envs: str | None = None
    original_time: float = 3.0
    layouts: tuple[str, ...] = ("onehot",)

    def __post_init__(self):
        for layout in self.layouts:
            if layout not in LAYOUTS:
                raise ValueError(f"layouts: {layout!r} is not one of {LAYOUTS}")
        for name in self.presets:
            if name not in PRESETS:
                raise ValueError(f"presets: {name!r} is not one of {PRESETS}")
        if not self.batch_sizes or min(self.batch_sizes) < 1:
            raise ValueError(f"batch_sizes must be positive integers, got {self.batch_sizes}")
        if self.steps < 1 or self.min_time <= 0 or self.min_reps < 1:
            raise ValueError("steps, min_time and min_reps must be positive")


# --------------------------------------------------------------------------- #
# JAX side
# --------------------------------------------------------------------------- #
def make_rollout(env, params, num_envs: int, steps: int):
    """Jitted ``(key, obs, state) -> (key, obs, state)`` running ``steps``
    steps of ``num_envs`` environments with uniform random actions."""
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    sample = jax.vmap(env.sample_actions)

    def body(carry, _):
        key, _, state = carry
        key, key_act, key_step = jax.random.split(key, 3)
        actions = sample(jax.random.split(key_act, num_envs))
        obs, state, _, _, _, _ = step(jax.random.split(key_step, num_envs), state, actions, params)
        return (key, obs["agents"], state), None

    @jax.jit
    def rollout(key, obs, state):
        carry, _ = jax.lax.scan(body, (key, obs, state), None, length=steps)
        return carry

    return rollout


def bench_jax(name: str, num_envs: int, cfg: BenchConfig, layout: str = "onehot") -> dict:
    env, params = envs.make(name, compact_obs=layout == "compact")
    key = jax.random.key(0)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(key, num_envs), params)
    rollout = make_rollout(env, params, num_envs, cfg.steps)
    t = time_calls(
        rollout, key, obs["agents"], state, repeats=cfg.min_reps, min_time=cfg.min_time, chain=lambda out: out
    )
    reps, elapsed, cpu, compile_s = t.calls, t.total_wall, t.total_cpu, t.first_call_s
    sps = num_envs * cfg.steps * reps / elapsed
    obs_bytes = env.num_cars * env.obs_dim * 4
    return dict(
        preset=name,
        layout=layout,
        num_envs=num_envs,
        steps_per_call=cfg.steps,
        reps=reps,
        seconds=elapsed,
        cpu_seconds=cpu,
        first_call_seconds=compile_s,
        env_steps_per_s=sps,
        env_steps_per_cpu_s=num_envs * cfg.steps * reps / cpu,
        obs_bytes_per_env_step=obs_bytes,
        obs_bytes_per_s=sps * obs_bytes,
    )


# --------------------------------------------------------------------------- #
# Original numpy environment
# --------------------------------------------------------------------------- #
def load_original(path: str):
    """Import IC3Net's ``TrafficJunctionEnv`` from ``path`` (the ``ic3net-envs``
    folder) with a stub ``gym`` and the two numpy-2 fixes applied."""
    if "gym" not in sys.modules:
        gym = types.ModuleType("gym")
        spaces = types.ModuleType("gym.spaces")

        class _Space:
            def __init__(self, *args, **kwargs):
                self.args = args

        for cls in ("Discrete", "Tuple", "MultiBinary", "MultiDiscrete", "Box"):
            setattr(spaces, cls, _Space)
        gym.Env = object
        gym.spaces = spaces
        sys.modules["gym"] = gym
        sys.modules["gym.spaces"] = spaces
    if not hasattr(np, "row_stack"):
        np.row_stack = np.vstack  # removed in numpy 2 (used only by a route check)
    sys.path.insert(0, str(Path(path).resolve()))
    # the package __init__ registers with gym; import the modules directly
    pkg = types.ModuleType("ic3net_envs")
    pkg.__path__ = [str(Path(path).resolve() / "ic3net_envs")]
    sys.modules.setdefault("ic3net_envs", pkg)
    from ic3net_envs import traffic_junction_env as tje

    def _all_idx(self, idx, axis):
        # numpy >= 2: np.ogrid returns a tuple; the original inserts into it
        grid = list(np.ogrid[tuple(map(slice, idx.shape))])
        grid.insert(axis, idx)
        return tuple(grid)

    tje.TrafficJunctionEnv._all_idx = _all_idx
    return tje.TrafficJunctionEnv


def flatten_obs(obs) -> np.ndarray:
    """``[N, obs_dim]`` float64 array from the env's per-car tuples."""
    return np.stack([np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in o]) for o in obs])


def bench_original(env_cls, name: str, cfg: BenchConfig) -> dict:
    env_jax, params = envs.make(name)
    rate = float(params.add_rate())
    args = types.SimpleNamespace(
        dim=env_jax.dim,
        vision=env_jax.vision,
        add_rate_min=rate,
        add_rate_max=rate,
        curr_start=0,
        curr_end=0,
        difficulty=env_jax.difficulty,
        vocab_type="bool",
        nagents=env_jax.num_cars,
    )
    env = env_cls()
    env.multi_agent_init(args)
    n, T = env_jax.num_cars, int(params.max_steps)
    assert flatten_obs(env.reset(0)).shape == (n, env_jax.obs_dim)

    def run(build_obs: bool) -> tuple[int, float, float]:
        rng = np.random.RandomState(0)
        np.random.seed(0)
        steps, t0, c0 = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < cfg.original_time:
            raw = env.reset(0)
            for _ in range(T):
                raw, _, _, _ = env.step(rng.randint(0, 2, size=n))
                if build_obs:
                    flatten_obs(raw)
                steps += 1
        return steps, time.perf_counter() - t0, time.process_time() - c0

    steps, elapsed, cpu = run(build_obs=True)
    raw_steps, raw_elapsed, raw_cpu = run(build_obs=False)
    return dict(
        preset=name,
        env_steps=steps,
        seconds=elapsed,
        cpu_seconds=cpu,
        env_steps_per_s=steps / elapsed,
        env_steps_per_cpu_s=steps / cpu,
        step_only_env_steps_per_s=raw_steps / raw_elapsed,
        step_only_env_steps_per_cpu_s=raw_steps / raw_cpu,
    )


# --------------------------------------------------------------------------- #
def machine_info() -> dict:
    dev = jax.devices()[0]
    return dict(
        jax=jax.__version__,
        backend=jax.default_backend(),
        device=str(dev.device_kind),
        cpu_count=os.cpu_count(),
        platform=platform.platform(),
        python=platform.python_version(),
        load_average=os.getloadavg(),
        time=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    )


def to_markdown(result: dict) -> str:
    m = result["machine"]
    lines = [
        "# Traffic junction throughput",
        "",
        f"Machine: {m['backend']} ({m['device']}), {m['cpu_count']} CPUs, jax {m['jax']}, "
        f"load average at start {m['load_average'][0]:.1f}, at end "
        f"{result['load_average_end'][0]:.1f}; {m['time']}.",
        f"Work per env-step: uniform random actions, one step with the full observation, "
        f"auto-reset; {result['config']['steps']} steps per jitted call.",
        "",
    ]
    orig = {r["preset"]: r for r in result["original"]}
    lines += [
        "Throughput is given per wall-clock second and per process CPU second (user + system, all "
        "threads). On a shared machine the CPU-second figures are the fairer comparison: other "
        "processes inflate wall time but not this process's CPU time. Ratios use the original's "
        "figure of the same kind (with the obs array).",
        "",
    ]
    if orig:
        lines += ["Original numpy env (IC3Net `ic3net-envs`, one env, serial):", ""]
        lines += ["| preset | with obs array, env-steps/s (wall / CPU) | `step` only |", "|---|---|---|"]
        for p, r in orig.items():
            lines.append(
                f"| {p} | {r['env_steps_per_s']:,.0f} / {r['env_steps_per_cpu_s']:,.0f} | "
                f"{r['step_only_env_steps_per_s']:,.0f} / "
                f"{r['step_only_env_steps_per_cpu_s']:,.0f} |"
            )
        lines += [""]
    lines += [
        "| preset | obs layout | envs | env-steps/s (wall) | env-steps per CPU-s | obs MB/s (wall) | "
        "vs original (wall) | vs original (CPU) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["jax"]:
        o = orig.get(r["preset"])
        if o:
            wall = r["env_steps_per_s"] / o["env_steps_per_s"]
            cpu = r["env_steps_per_cpu_s"] / o["env_steps_per_cpu_s"]
            ratio = f"{wall:,.1f}× | {cpu:,.1f}×"
        else:
            ratio = "– | –"
        lines.append(
            f"| {r['preset']} | {r.get('layout', 'onehot')} | {r['num_envs']} | {r['env_steps_per_s']:,.0f} | "
            f"{r['env_steps_per_cpu_s']:,.0f} | {r['obs_bytes_per_s'] / 1e6:,.1f} | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--batch-sizes", nargs="+", type=int, default=list(DEFAULT_BATCHES))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--min-time", type=float, default=1.0)
    ap.add_argument("--ic3net-envs", default=None)
    ap.add_argument("--original-time", type=float, default=3.0)
    ap.add_argument("--layouts", nargs="+", default=["onehot"], choices=LAYOUTS)
    ap.add_argument("--out", default=str(RESULTS / "bench_tj"))
    a = ap.parse_args(argv)
    cfg = BenchConfig(
        presets=tuple(a.presets),
        batch_sizes=tuple(a.batch_sizes),
        steps=a.steps,
        min_time=a.min_time,
        ic3net_envs=a.ic3net_envs,
        original_time=a.original_time,
        layouts=tuple(a.layouts),
    )
    result = dict(machine=machine_info(), config=cfg.__dict__, original=[], jax=[])
    if cfg.ic3net_envs:
        env_cls = load_original(cfg.ic3net_envs)
        for name in cfg.presets:
            r = bench_original(env_cls, name, cfg)
            print(
                f"original {name}: {r['env_steps_per_s']:,.0f} env-steps/s "
                f"({r['step_only_env_steps_per_s']:,.0f} step only)",
                flush=True,
            )
            result["original"].append(r)
    for name in cfg.presets:
        for b in cfg.batch_sizes:
            for layout in cfg.layouts:  # side by side at each point
                r = bench_jax(name, b, cfg, layout)
                print(
                    f"jax {name} {layout} B={b}: {r['env_steps_per_s']:,.0f} env-steps/s, "
                    f"{r['obs_bytes_per_s'] / 1e6:,.1f} MB/s obs",
                    flush=True,
                )
                result["jax"].append(r)
    result["load_average_end"] = os.getloadavg()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1, default=list))
    out.with_suffix(".md").write_text(to_markdown(result))
    return result


if __name__ == "__main__":
    main()
