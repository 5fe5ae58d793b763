"""Particle-environment throughput: env-steps per second of the pure-JAX
environments at 1 … 16384 parallel environments, side by side (same run, same
machine) with JaxMARL's ``MPE_simple_spread_v3`` and with mpe2's
``simple_spread_v3`` on identical work.

Work per env-step (every implementation): draw uniform random actions for every
agent (discrete indices for ``simple_spread``/JaxMARL/mpe2, soft 5-vectors for
the SARNet scenarios), take one step with observations and rewards, and reset
when the episode ends (JAX: auto-reset inside ``env.step``; mpe2:
``reset()`` once every agent is truncated after ``max_cycles`` steps). The JAX
sides run ``steps`` steps per jitted call as a ``lax.scan`` of ``vmap(env.step)``
and carry the observations through the scan so that they are materialised
every step; compilation is excluded (``lower().compile()`` and one warm-up call
before timing). mpe2 is a serial Python environment: its rate does not depend
on how many copies one would run, so it is measured once and compared with
every batch size.

Usage::

    python -m experiments.bench_envs --quick   # < 1 minute: a smoke run
    python -m experiments.bench_envs           # the committed results

Writes ``experiments/results/bench_envs.json`` and ``bench_envs.md`` (the
``--quick`` run writes ``bench_envs_quick.*`` so it never overwrites them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax

import envs
from experiments._timing import time_calls

RESULTS = Path(__file__).resolve().parent / "results"
FULL_BATCHES = (1, 64, 1024, 4096, 16384)
FULL_ENVS = (
    ("simple_spread", ()),
    ("cooperative_navigation", (("num_agents", 6),)),
    ("predator_prey", (("num_predators", 6), ("num_prey", 2))),
    ("physical_deception", (("num_agents", 4), ("num_adversaries", 2))),
)


@dataclass(frozen=True)
class BenchConfig:
    """What to measure.

    - ``envs``: ``(registered name, kwargs as (key, value) pairs)`` of ours.
    - ``batch_sizes``: numbers of parallel environments.
    - ``steps``: env steps per jitted call (one ``lax.scan``).
    - ``min_time``: seconds of timed calls per point (at least ``min_reps`` calls).
    - ``max_env_steps``: cap on the env-steps timed per point (keeps the
      largest batches feasible on 2 cores); at least ``min_reps`` calls run.
    - ``jaxmarl``, ``mpe2``: run the side-by-side references.
    - ``mpe2_time``: seconds of serial mpe2 stepping.
    """

    envs: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = FULL_ENVS
    batch_sizes: tuple[int, ...] = FULL_BATCHES
    steps: int = 25
    min_time: float = 1.0
    min_reps: int = 2
    max_env_steps: int = 20_000_000
    jaxmarl: bool = True
    mpe2: bool = True
    mpe2_time: float = 5.0

    def __post_init__(self):
        registered = envs.registered()
        for name, _ in self.envs:
            if name not in registered:
                raise ValueError(f"envs: {name!r} is not registered; registered: {registered}")
        if not self.batch_sizes or min(self.batch_sizes) < 1:
            raise ValueError(f"batch_sizes must be positive integers, got {self.batch_sizes}")
        if self.steps < 1 or self.min_reps < 1:
            raise ValueError(f"steps and min_reps must be >= 1, got {self.steps}, {self.min_reps}")
        if self.min_time <= 0 or self.mpe2_time <= 0:
            raise ValueError("min_time and mpe2_time must be > 0")


QUICK = BenchConfig(
    envs=(("simple_spread", ()), ("cooperative_navigation", (("num_agents", 6),))),
    batch_sizes=(1024,),
    steps=25,
    min_time=0.2,
    min_reps=1,
    mpe2_time=1.0,
)


# ------------------------------------------------------------------ JAX sides
def ours_runner(env, params, batch: int, steps: int):
    """A jitted ``(key, states, obs) -> (key, states, obs)`` running ``steps``
    auto-resetting steps of ``batch`` environments with random actions."""
    sample = jax.vmap(env.sample_actions)
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def body(carry, _):
        key, states, _ = carry
        key, k_act, k_step = jax.random.split(key, 3)
        actions = sample(jax.random.split(k_act, batch))
        obs, states, _, _, _, _ = step(jax.random.split(k_step, batch), states, actions, params)
        return (key, states, obs), None

    def run(key, states, obs):
        return jax.lax.scan(body, (key, states, obs), None, length=steps)[0]

    def init(key):
        obs, states = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, batch), params)
        return key, states, obs

    return jax.jit(run, donate_argnums=(1, 2)), jax.jit(init)


def jaxmarl_runner(batch: int, steps: int):
    """The same work with JaxMARL's ``MPE_simple_spread_v3`` (discrete actions)."""
    import jaxmarl

    env = jaxmarl.make("MPE_simple_spread_v3")
    agents = list(env.agents)
    spaces = [env.action_space(a) for a in agents]
    step = jax.vmap(env.step)

    def sample(key):
        ks = jax.random.split(key, len(agents))
        return {a: s.sample(k) for a, s, k in zip(agents, spaces, ks)}

    def body(carry, _):
        key, states, _ = carry
        key, k_act, k_step = jax.random.split(key, 3)
        actions = jax.vmap(sample)(jax.random.split(k_act, batch))
        obs, states, _, _, _ = step(jax.random.split(k_step, batch), states, actions)
        return (key, states, obs), None

    def run(key, states, obs):
        return jax.lax.scan(body, (key, states, obs), None, length=steps)[0]

    def init(key):
        obs, states = jax.vmap(env.reset)(jax.random.split(key, batch))
        return key, states, obs

    return jax.jit(run, donate_argnums=(1, 2)), jax.jit(init)


def time_runner(run, init, batch: int, cfg: BenchConfig) -> dict[str, float]:
    """Compile, warm up, then time calls; returns env-steps/s and the timings."""
    carry = init(jax.random.key(0))
    t0 = time.perf_counter()
    compiled = run.lower(*carry).compile()
    compile_s = time.perf_counter() - t0
    per_call = batch * cfg.steps
    max_reps = max(cfg.min_reps, cfg.max_env_steps // per_call)
    # the first call is the warm-up; each call continues from the previous one's carry
    t = time_calls(
        compiled, *carry, repeats=cfg.min_reps, min_time=cfg.min_time, max_repeats=max_reps, chain=lambda out: out
    )
    reps, elapsed, cpu = t.calls, t.total_wall, t.total_cpu
    # wall-clock rate, plus the rate per CPU-second of this process (all its
    # threads), which is less distorted when other jobs share the machine
    return dict(
        env_steps_per_s=reps * per_call / elapsed,
        env_steps_per_cpu_s=reps * per_call / cpu,
        seconds=elapsed,
        cpu_seconds=cpu,
        calls=reps,
        env_steps=reps * per_call,
        compile_s=compile_s,
    )


def mpe2_rate(seconds: float) -> dict[str, float]:
    """Serial mpe2 ``simple_spread_v3`` (parallel API, discrete actions, 25-step
    episodes with proper resets): env-steps per second."""
    from mpe2 import simple_spread_v3

    penv = simple_spread_v3.parallel_env(max_cycles=25, continuous_actions=False)
    penv.reset(seed=0)
    spaces = {a: penv.action_space(a) for a in penv.possible_agents}
    for i, s in enumerate(spaces.values()):
        s.seed(i)
    n, episodes = 0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        if not penv.agents:
            penv.reset()
            episodes += 1
        penv.step({a: spaces[a].sample() for a in penv.agents})
        n += 1
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    penv.close()
    return dict(
        env_steps_per_s=n / elapsed,
        env_steps_per_cpu_s=n / cpu,
        seconds=elapsed,
        cpu_seconds=cpu,
        env_steps=n,
        episodes=episodes,
    )


# ------------------------------------------------------------------ driver
def machine_info() -> dict[str, Any]:
    return dict(
        platform=platform.platform(),
        processor=platform.processor(),
        cpu_count=os.cpu_count(),
        python=platform.python_version(),
        jax=jax.__version__,
        backend=jax.default_backend(),
        devices=[str(d) for d in jax.devices()],
        load_avg=os.getloadavg() if hasattr(os, "getloadavg") else None,
    )


def label(name: str, kwargs: tuple) -> str:
    return name + ("(" + ", ".join(f"{k}={v}" for k, v in kwargs) + ")" if kwargs else "")


def run_bench(cfg: BenchConfig, log=print) -> dict[str, Any]:
    result: dict[str, Any] = dict(machine=machine_info(), config=asdict(cfg), rows=[])
    if cfg.mpe2:
        result["mpe2"] = mpe2_rate(cfg.mpe2_time)
        log(f"mpe2 simple_spread_v3 (serial): {result['mpe2']['env_steps_per_s']:,.0f} env-steps/s")
    for batch in cfg.batch_sizes:
        row: dict[str, Any] = dict(batch=batch)
        if cfg.jaxmarl:
            row["jaxmarl_simple_spread"] = time_runner(*jaxmarl_runner(batch, cfg.steps), batch, cfg)
            log(f"B={batch:6d} jaxmarl MPE_simple_spread_v3: {row['jaxmarl_simple_spread']['env_steps_per_s']:,.0f}")
        for name, kwargs in cfg.envs:
            env, params = envs.make(name, **dict(kwargs))
            r = time_runner(*ours_runner(env, params, batch, cfg.steps), batch, cfg)
            row[label(name, kwargs)] = r
            log(f"B={batch:6d} {label(name, kwargs)}: {r['env_steps_per_s']:,.0f}")
        result["rows"].append(row)
    result["machine"]["load_avg_end"] = os.getloadavg() if hasattr(os, "getloadavg") else None
    return result


def markdown(result: dict[str, Any]) -> str:
    cfg = result["config"]
    m = result["machine"]
    names = [label(n, tuple(map(tuple, kw))) for n, kw in cfg["envs"]]
    lines = [
        "# Particle-environment throughput (env-steps/s, random actions, compile excluded)",
        "",
        f"Machine: {m['platform']}, {m['cpu_count']} CPUs, JAX {m['jax']} ({m['backend']}); "
        f"load average at start {m.get('load_avg')}, at end {m.get('load_avg_end')} "
        "(the machine was shared with other jobs, so absolute numbers are pessimistic; "
        "the side-by-side columns ran interleaved in the same process).",
        f"Each JAX point: `lax.scan` of {cfg['steps']} steps of `vmap(env.step)` per call, "
        f">= {cfg['min_reps']} calls and >= {cfg['min_time']} s (capped at {cfg['max_env_steps']:,} env-steps).",
        "",
    ]
    head = ["parallel envs"] + (["JaxMARL simple_spread_v3"] if cfg["jaxmarl"] else []) + names
    if cfg["jaxmarl"] and "simple_spread" in names:
        head += ["simple_spread / JaxMARL"]
    if "mpe2" in result and "simple_spread" in names:
        head += ["simple_spread / mpe2"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in result["rows"]:
        cells = [str(row["batch"])]
        if cfg["jaxmarl"]:
            cells.append(f"{row['jaxmarl_simple_spread']['env_steps_per_s']:,.0f}")
        cells += [f"{row[n]['env_steps_per_s']:,.0f}" for n in names]
        if cfg["jaxmarl"] and "simple_spread" in names:
            cells.append(
                f"{row['simple_spread']['env_steps_per_s'] / row['jaxmarl_simple_spread']['env_steps_per_s']:.2f}x"
            )
        if "mpe2" in result and "simple_spread" in names:
            cells.append(f"{row['simple_spread']['env_steps_per_s'] / result['mpe2']['env_steps_per_s']:,.0f}x")
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Per CPU-second of the benchmark process (same runs; less sensitive to other jobs on the machine):",
        "",
        "| " + " | ".join(head[: 1 + int(cfg["jaxmarl"]) + len(names)]) + " |",
        "|" + "---|" * (1 + int(cfg["jaxmarl"]) + len(names)),
    ]
    for row in result["rows"]:
        cells = [str(row["batch"])]
        if cfg["jaxmarl"]:
            cells.append(f"{row['jaxmarl_simple_spread']['env_steps_per_cpu_s']:,.0f}")
        cells += [f"{row[n]['env_steps_per_cpu_s']:,.0f}" for n in names]
        lines.append("| " + " | ".join(cells) + " |")
    if "mpe2" in result:
        r = result["mpe2"]
        lines += [
            "",
            f"mpe2 `simple_spread_v3` (serial, parallel API, discrete, resets every 25 steps): "
            f"{r['env_steps_per_s']:,.0f} env-steps/s ({r['env_steps_per_cpu_s']:,.0f} per CPU-second) "
            f"over {r['env_steps']:,} steps / {r['episodes']} episodes.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="a < 1 minute smoke run (2 envs at 1024 parallel envs, JaxMARL and mpe2)"
    )
    ap.add_argument("--batch-sizes", nargs="+", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--min-time", type=float, default=None)
    ap.add_argument("--no-jaxmarl", action="store_true")
    ap.add_argument("--no-mpe2", action="store_true")
    ap.add_argument("--out", default=None, help="output path without extension")
    a = ap.parse_args(argv)
    cfg = QUICK if a.quick else BenchConfig()
    overrides = {
        k: v
        for k, v in dict(
            batch_sizes=tuple(a.batch_sizes) if a.batch_sizes else None,
            steps=a.steps,
            min_time=a.min_time,
        ).items()
        if v is not None
    }
    if a.no_jaxmarl:
        overrides["jaxmarl"] = False
    if a.no_mpe2:
        overrides["mpe2"] = False
    cfg = BenchConfig(**{**asdict(cfg), **overrides})
    out = Path(a.out) if a.out else RESULTS / ("bench_envs_quick" if a.quick else "bench_envs")
    result = run_bench(cfg)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    return result


if __name__ == "__main__":
    main()
