"""The benchmark suite: every figure of the project, measured in one run.

``python -m experiments.bench_suite [--quick]`` (or ``sarnet-jax bench suite``)
writes ``experiments/results/bench.md`` and ``bench.json``. Sections:

- **machine**: CPU model and cores, memory, accelerators, library versions,
  git commit, host load before and after (the figures are only comparable on
  an otherwise idle machine).
- **envs / tj / models / train / reinforce**: the per-component benchmark
  scripts (``experiments/bench_<name>.py``: environment throughput against
  JaxMARL and mpe2, traffic junction against the original, model unrolls,
  TD3 training throughput with its matmul roofline fraction, REINFORCE
  throughput), called in this process one after the other, each writing its
  own JSON / markdown under ``experiments/results/suite/<backend>/``; their
  results are folded into the suite's files. A script that is missing or
  fails is reported as such, and the suite goes on.
- **sweep scaling**: wall time of one TD3 ``train_segment`` for 1, 2, 4, 8
  and 16 vmapped seeds (warm runner states; target: 8 seeds ≤ 4× one seed).
- **first compile**: lowering + compiling the whole ``train`` jit (warm-up,
  every segment) of the paper's TD3 configuration and of REINFORCE on tj10
  (target ≤ 60 s).

When an accelerator is visible, every section runs once on the CPU and once
on it (``jax.default_device``), and the tables get one column per backend.
``--quick`` shrinks every workload (sizes are in the report) and leaves out
the ``train`` / ``reinforce`` component scripts: it is a smoke run of every
figure, aimed at a few minutes on an idle CPU, dominated by the TD3 compiles.
The full mode uses the paper's sizes and takes much longer.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import importlib.metadata
import inspect
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import jax
import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parent.parent
SEED_COUNTS = (1, 2, 4, 8, 16)
SEED_COUNTS_QUICK = (1, 8)
COMPILE_TARGET_S = 60.0
SCALING_TARGET = 4.0  # 8 seeds in at most this many times one seed's wall time

# Arguments of the component scripts: (quick, full). Each script writes OUT.json
# (and OUT.md where it renders one) for --out OUT.
COMPONENTS: dict[str, tuple[list[str], list[str]]] = {
    "envs": (["--quick"], []),
    "tj": (["--presets", "tj10", "--batch-sizes", "1", "1024", "--min-time", "0.2"], []),
    "models": (["--models", "sarnet", "--repeats", "3"], []),
    "train": (["--num-agents", "3", "--capacity", "10000", "--segment-chunks", "1"], []),
    "reinforce": (["--envs", "tj6", "--models", "sarnet", "--updates", "2", "--repeats", "1"], []),
}


# ================================================================== machine
def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict[str, Any]:
    """The machine, its accelerators and the library versions."""
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        memory = None
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "memory_gib": None if memory is None else round(memory / 2**30, 1),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "devices": {b: [f"{d.device_kind} ({d})" for d in devs] for b, devs in _backends().items()},
        "versions": {
            name: _version(name)
            for name in ("sarnet-jax", "jax", "jaxlib", "flax", "optax", "numpy", "jaxmarl", "mpe2", "pettingzoo")
        },
        "git_commit": _git_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def _backends() -> dict[str, list[Any]]:
    """``{"cpu": [...], "gpu"/"tpu": [...]}`` for every backend JAX can use."""
    out = {}
    for backend in ("cpu", "gpu", "tpu"):
        try:
            devices = jax.devices(backend)
        except RuntimeError:
            continue
        if devices:
            out[backend] = devices
    return out


# ============================================================ TD3 workloads
def _td3_config(quick: bool, **overrides: Any):
    """The paper's TD3 setting (SARNet, cooperative navigation N = 6, 200
    environments, batch 256) with a shorter warm-up; ``quick``: R-MADDPG
    (no communication: the fastest compile), N = 3, 16 environments, batch 32,
    narrow networks."""
    from sarnet_jax.algos.td3 import TD3Config, TeamModel

    if quick:
        base = dict(
            env="cooperative_navigation",
            env_kwargs={"num_agents": 3},
            model=TeamModel("rmaddpg", {"encoder_units": 64, "lstm_units": 64}),
            num_envs=16,
            buffer_capacity=2_000,
            learning_starts=256,
            batch_size=32,
            critic_units=64,
            segment_chunks=2,
            total_env_steps=16 * 10 * (16 + 2),
        )
    else:
        base = dict(
            env="cooperative_navigation",
            env_kwargs={"num_agents": 6},
            model=TeamModel("sarnet"),
            buffer_capacity=20_000,
            learning_starts=1_024,
            segment_chunks=5,
        )
    base.update(overrides)
    return TD3Config(**base)


def _describe(config: Any) -> str:
    fields = (
        "env",
        "env_kwargs",
        "num_envs",
        "chunk_len",
        "batch_size",
        "buffer_capacity",
        "critic_units",
        "segment_chunks",
        "total_env_steps",
    )
    d = config.to_dict()
    return ", ".join(f"{f}={d[f]}" for f in fields if f in d) + (
        f", model={d['model']['name']}" if "model" in d else ""
    )


def sweep_scaling(quick: bool, counts: Sequence[int]) -> dict[str, Any]:
    """Wall time of one ``train_segment`` of ``n`` vmapped seeds, for each n,
    as ``sarnet-jax train --seeds n`` compiles it (:func:`sarnet_jax.runs.compiled`):
    all on one device, and, where JAX sees several, split over as many as
    divide ``n`` (:func:`sarnet_jax.runs.seed_devices`; on a CPU the
    ``sarnet-jax`` command shows each core as a device).

    Each layout compiles its own program; runners are initialised and warmed
    up (buffer filled to ``learning_starts``) first, then the median of a few
    segment calls is timed."""
    from sarnet_jax import runs

    config = _td3_config(quick)
    repeats = 7  # warm calls are short (0.1-1 s): the median of several steadies the ratio
    rows = []
    for n in counts:
        for devices in sorted({1, runs.seed_devices(n)}):
            comp = runs.compiled(config, n, devices)
            keys = runs.seed_keys(range(n))
            runner = comp.warmup(comp.init(keys))
            start = time.perf_counter()
            runner, metrics = comp.train_segment(runner)
            jax.block_until_ready(metrics)
            first = time.perf_counter() - start
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                runner, metrics = comp.train_segment(runner)
                jax.block_until_ready(metrics)
                times.append(time.perf_counter() - start)
            seg_s = statistics.median(times)
            steps = n * config.segment_chunks * config.steps_per_round
            rows.append(
                {
                    "seeds": n,
                    "devices": devices,
                    "segment_s": seg_s,
                    "first_call_s": first,
                    "env_steps_per_s": steps / seg_s,
                }
            )
            print(
                f"  sweep scaling: {n:>2} seeds on {devices} device(s)  {seg_s:.3f} s/segment  "
                f"{steps / seg_s:,.0f} env steps/s",
                flush=True,
            )
            del runner, metrics
    one = next((r["segment_s"] for r in rows if r["seeds"] == 1), None)
    for r in rows:
        r["vs_one_seed"] = None if one is None else r["segment_s"] / one
    # the layout `sarnet-jax train --seeds 8` uses: the most devices measured
    eight = max((r for r in rows if r["seeds"] == 8), key=lambda r: r["devices"], default=None)
    eight_ratio = None if eight is None else eight["vs_one_seed"]
    return {
        "config": _describe(config),
        "segment_env_steps_per_seed": config.segment_chunks * config.steps_per_round,
        "devices_seen": jax.local_device_count(),
        "rows": rows,
        "eight_vs_one": eight_ratio,
        "target": f"8 seeds <= {SCALING_TARGET:g}x one seed",
        "meets_target": None if eight_ratio is None else bool(eight_ratio <= SCALING_TARGET),
    }


def first_compile(quick: bool) -> dict[str, Any]:
    """Seconds to lower and compile the whole ``train`` jit (one seed) of the
    TD3 paper configuration and of REINFORCE (tj10), each freshly built."""
    from sarnet_jax.algos.td3 import make_trainer

    rows = []
    td3_config = _td3_config(
        quick, **({} if quick else {"buffer_capacity": 100_000, "learning_starts": 10_000, "segment_chunks": 50})
    )
    rows.append(_compile_row("td3", td3_config, make_trainer))
    if quick:  # one compile is the point of the quick figure
        return {"rows": rows, "target_s": COMPILE_TARGET_S}
    try:
        from sarnet_jax.algos.reinforce import make_trainer as make_reinforce
        from sarnet_jax.algos.reinforce import sarnet_preset

        reinforce_config = sarnet_preset(env="tj10")
        rows.append(_compile_row("reinforce", reinforce_config, make_reinforce))
    except ImportError as err:
        rows.append({"trainer": "reinforce", "error": f"not available: {err}"})
    return {"rows": rows, "target_s": COMPILE_TARGET_S}


def _compile_row(name: str, config: Any, make_trainer: Callable[[Any], Any]) -> dict[str, Any]:
    trainer = make_trainer(config)
    start, cpu_start = time.perf_counter(), time.process_time()
    lowered = jax.jit(trainer.train).lower(jax.random.key(0))
    lower_s = time.perf_counter() - start
    start = time.perf_counter()
    lowered.compile()
    compile_s = time.perf_counter() - start
    total = lower_s + compile_s
    # CPU seconds of this process: less sensitive than wall time to other load
    cpu_s = time.process_time() - cpu_start
    print(
        f"  first compile {name}: trace+lower {lower_s:.1f} s, compile {compile_s:.1f} s ({cpu_s:.1f} CPU s)",
        flush=True,
    )
    return {
        "trainer": name,
        "config": _describe(config),
        "lower_s": lower_s,
        "compile_s": compile_s,
        "total_s": total,
        "process_cpu_s": cpu_s,
        "meets_target": bool(total <= COMPILE_TARGET_S),
    }


# ======================================================= component scripts
@contextlib.contextmanager
def _argv(argv: list[str]):
    saved = sys.argv
    sys.argv = [saved[0], *argv]
    try:
        yield
    finally:
        sys.argv = saved


def run_component(name: str, extra: list[str], out: Path) -> dict[str, Any]:
    """Call ``experiments/bench_<name>.py``'s ``main`` in this process with
    ``--out out`` and read back what it wrote."""
    path = ROOT / "experiments" / f"bench_{name}.py"
    if not path.exists():
        return {"status": "missing", "detail": f"{path.relative_to(ROOT)} does not exist"}
    module = importlib.import_module(f"experiments.bench_{name}")
    main = getattr(module, "main", None)
    if main is None:
        return {"status": "missing", "detail": f"{path.relative_to(ROOT)} has no main()"}
    out.parent.mkdir(parents=True, exist_ok=True)
    argv = [*extra, "--out", str(out.with_suffix(".json") if name == "train" else out)]
    start = time.perf_counter()
    try:
        if inspect.signature(main).parameters:
            main(argv)
        else:  # argparse on sys.argv
            with _argv(argv):
                main()
    except SystemExit as err:
        if err.code not in (0, None):
            return {"status": "failed", "detail": f"exited with {err.code}", "argv": argv}
    except Exception as err:  # a failing component must not take the suite down
        return {
            "status": "failed",
            "detail": _summary_line(err),
            "traceback": traceback.format_exc(limit=8),
            "argv": argv,
        }
    result: dict[str, Any] = {"status": "ok", "argv": argv, "wall_s": time.perf_counter() - start}
    json_path = out.with_suffix(".json")
    if json_path.exists():
        result["json"] = json.loads(json_path.read_text())
    md_path = out.with_suffix(".md")
    if md_path.exists():
        result["markdown"] = md_path.read_text()
    return result


def _summary_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}"


# ================================================================= report
def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        if not math.isfinite(x):
            return "–"
        return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.{digits}g}"
    return str(x)


def to_markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    backends = list(report["backends"])
    lines = [
        "# sarnet-jax benchmarks",
        "",
        f"`python -m experiments.bench_suite{' --quick' if report['quick'] else ''}`, {m['date']}, "
        f"commit `{m['git_commit']}`, {report['wall_s']:.0f} s in all.",
        "",
        f"- Machine: {m['cpu']} ({m['cpu_count']} cores), {m['memory_gib']} GiB; {m['platform']}.",
        "- Devices: "
        + "; ".join(
            f"{b}: {', '.join(d[:1])}{f' (+{len(d) - 1})' if len(d) > 1 else ''}" for b, d in m["devices"].items()
        )
        + ".",
        "- Versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items() if v) + ".",
        f"- Host load average (1/5/15 min) before: {', '.join(f'{x:.1f}' for x in report['load_before'])}; "
        f"after: {', '.join(f'{x:.1f}' for x in report['load_after'])}. Above the core count, timings are "
        "inflated by other work.",
        "",
    ]
    # ---- sweep scaling: one column per backend
    scaling = {b: report["backends"][b].get("sweep_scaling") for b in backends}
    if any(s and "rows" in s for s in scaling.values()):
        first = next(s for s in scaling.values() if s and "rows" in s)
        lines += [
            "## Sweep scaling (vmapped seeds)",
            "",
            f"One TD3 `train_segment` ({first['segment_env_steps_per_seed']:,} env steps per seed) for n seeds "
            f"under one `vmap`, on one device and split over several (as `sarnet-jax train --seeds n` lays "
            f"them out; devices seen: {first.get('devices_seen', 1)}); median wall time of warm calls. "
            f"Config: {first['config']}. Target: {first['target']}.",
            "",
            "| seeds | devices | "
            + " | ".join(f"{b}: s/segment | {b}: × one seed | {b}: env steps/s" for b in backends)
            + " |",
            "|---:|---:|" + "---:|" * (3 * len(backends)),
        ]
        layouts = sorted(
            {(r["seeds"], r.get("devices", 1)) for s in scaling.values() if s and "rows" in s for r in s["rows"]}
        )
        for n, d in layouts:
            cells = [str(n), str(d)]
            for b in backends:
                row = next(
                    (r for r in (scaling[b] or {}).get("rows", []) if (r["seeds"], r.get("devices", 1)) == (n, d)), None
                )
                cells += (
                    ["–"] * 3
                    if row is None
                    else [_fmt(row["segment_s"]), _fmt(row["vs_one_seed"]), _fmt(row["env_steps_per_s"])]
                )
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "Meets the target: "
            + ", ".join(
                f"{b}: {_fmt((scaling[b] or {}).get('meets_target'))} ({_fmt((scaling[b] or {}).get('eight_vs_one'))}×)"
                for b in backends
            )
            + ".",
            "",
        ]
    for b in backends:
        err = (report["backends"][b].get("sweep_scaling") or {}).get("error")
        if err:
            lines += [f"Sweep scaling on {b} failed: `{err}`", ""]
    # ---- first compile
    compiles = {b: report["backends"][b].get("first_compile") for b in backends}
    if any(c and "rows" in c for c in compiles.values()):
        lines += [
            "## First compile of the full training jit",
            "",
            f"Trace + lower + XLA compile of `jax.jit(trainer.train)` for one seed (warm-up and every segment), "
            f"a freshly built trainer. Target ≤ {COMPILE_TARGET_S:.0f} s.",
            "",
            "| trainer | config | "
            + " | ".join(f"{b}: lower s | {b}: compile s | {b}: total s | {b}: CPU s" for b in backends)
            + " |",
            "|---|---|" + "---:|" * (4 * len(backends)),
        ]
        first = next(c for c in compiles.values() if c and "rows" in c)
        for row0 in first["rows"]:
            cells = [row0["trainer"], row0.get("config", "–")]
            for b in backends:
                row = next((r for r in (compiles[b] or {}).get("rows", []) if r["trainer"] == row0["trainer"]), {})
                cells += [_fmt(row.get(k)) for k in ("lower_s", "compile_s", "total_s", "process_cpu_s")]
                if row.get("error"):
                    cells[-1] = row["error"].splitlines()[-1]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    # ---- component scripts, per backend
    for name in COMPONENTS:
        for b in backends:
            comp = report["backends"][b].get("components", {}).get(name)
            if comp is None:
                continue
            title = f"## `bench_{name}` ({b})"
            if comp["status"] != "ok":
                lines += [title, "", f"Not measured: {comp['status']}: {comp.get('detail', '')}", ""]
                continue
            lines += [title, "", f"`{' '.join(comp['argv'])}` ({comp['wall_s']:.0f} s)", ""]
            if comp.get("markdown"):
                body = comp["markdown"].strip().splitlines()
                body = [("##" + ln if ln.startswith("#") else ln) for ln in body]  # nest under ours
                lines += [*body, ""]
            elif comp.get("json"):
                lines += ["```json", json.dumps(_summary(comp["json"]), indent=1)[:4000], "```", ""]
    return "\n".join(lines)


def _summary(data: Any) -> Any:
    """The scalar parts of a component's JSON (for scripts without markdown)."""
    if isinstance(data, dict):
        return {k: _summary(v) for k, v in data.items() if k not in ("config",) and not isinstance(v, list)}
    return data


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(dataclasses.asdict(x))
    return x if isinstance(x, (str, int, bool)) or x is None else str(x)


# =================================================================== main
def run_suite(quick: bool, sections: Sequence[str], out_dir: Path, tj_original: str | None) -> dict[str, Any]:
    start = time.perf_counter()
    report: dict[str, Any] = {
        "quick": quick,
        "machine": machine_info(),
        "load_before": list(os.getloadavg()),
        "backends": {},
    }
    for backend, devices in _backends().items():
        print(f"== backend {backend}: {devices[0]}", flush=True)
        results: dict[str, Any] = {"device": str(devices[0]), "components": {}}
        with jax.default_device(devices[0]):
            for name in COMPONENTS:
                if name not in sections:
                    continue
                extra = list(COMPONENTS[name][0 if quick else 1])
                if name == "tj" and tj_original:
                    extra += ["--ic3net-envs", tj_original]
                print(f"-- bench_{name}", flush=True)
                results["components"][name] = run_component(name, extra, out_dir / "suite" / backend / f"bench_{name}")
            for name, fn in (
                ("sweep_scaling", lambda: sweep_scaling(quick, SEED_COUNTS_QUICK if quick else SEED_COUNTS)),
                ("first_compile", lambda: first_compile(quick)),
            ):
                if name not in sections:
                    continue
                print(f"-- {name}", flush=True)
                try:
                    results[name] = fn()
                except Exception as err:
                    results[name] = {"error": _summary_line(err), "traceback": traceback.format_exc(limit=8)}
        report["backends"][backend] = results
    report["load_after"] = list(os.getloadavg())
    report["wall_s"] = time.perf_counter() - start
    return report


ALL_SECTIONS = (*COMPONENTS, "sweep_scaling", "first_compile")
#: --quick leaves out the TD3 / REINFORCE component benchmarks (several full-size
#: compiles each); sweep_scaling's one-seed row still gives a TD3 throughput
QUICK_SECTIONS = ("envs", "tj", "models", "sweep_scaling", "first_compile")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small workloads (a few minutes on a CPU)")
    parser.add_argument(
        "--only",
        default=None,
        help=f"comma-separated sections to run (default: all of {','.join(ALL_SECTIONS)}; "
        f"with --quick: {','.join(QUICK_SECTIONS)})",
    )
    parser.add_argument("--skip", default="", help="comma-separated sections to leave out")
    parser.add_argument(
        "--ic3net-envs",
        default=None,
        help="path to IC3Net's ic3net-envs folder: also time the original traffic junction",
    )
    parser.add_argument("--out", type=Path, default=RESULTS, help="directory of bench.md / bench.json")
    args = parser.parse_args(argv)
    # as the `sarnet-jax` command does: each CPU core a device, so the sweep-scaling
    # section can measure seeds split over them (single programs run on the first)
    from sarnet_jax.sharding import use_cpu_cores

    use_cpu_cores()
    only = args.only.split(",") if args.only else list(QUICK_SECTIONS if args.quick else ALL_SECTIONS)
    only = [s for s in only if s]
    skip = {s for s in args.skip.split(",") if s}
    unknown = sorted((set(only) | skip) - set(ALL_SECTIONS))
    if unknown:
        parser.error(f"unknown section(s) {unknown}; known: {list(ALL_SECTIONS)}")
    sections = [s for s in only if s not in skip]
    report = run_suite(args.quick, sections, args.out, args.ic3net_envs)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(_jsonable(report), indent=1) + "\n")
    (args.out / "bench.md").write_text(to_markdown(report))
    print(f"wrote {args.out / 'bench.md'} and {args.out / 'bench.json'} ({report['wall_s']:.0f} s)")
    return report


if __name__ == "__main__":
    main()
