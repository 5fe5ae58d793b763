"""Does Monte-Carlo control learn IC3Net's gate? A probe on the small junction.

The rows, each trained with :func:`experiments.configs.small_tj_config` (the
fast junction preset's mechanics on a 5×5 junction with 2 cars, 1.28M env
steps) for every seed, one after the other:

- ``commnet``: CommNet, always talking;
- ``ic3net-forced``: IC3Net with the gate forced on (IC3Net's junction runs);
- ``ic3net-learned-team``: the learned gate, its values regressed on the
  team-mean λ-return (``gate_target="team"``, the default);
- ``ic3net-learned-own``: the learned gate on the car's own target
  (``gate_target="own"``).

Each run reports, per segment, the training talk rate and the training-time
evaluation, and at the end the greedy crash-free rate over 4,000 episodes at
the final add rate next to always-GAS on the same episodes. Results:
``<out>/results.json`` and ``<out>/README.md``.

Usage::

    python -m experiments.tj_gate_probe --seeds 2 --out experiments/results/tj_gate_probe
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import jax

from experiments.configs import small_tj_config
from sarnet_jax import rundir, runs

ROWS = {
    "commnet": ("commnet", "always", "team"),
    "ic3net-forced": ("ic3net", "always", "team"),
    "ic3net-learned-team": ("ic3net", "learned", "team"),
    "ic3net-learned-own": ("ic3net", "learned", "own"),
}
EVAL_EPISODES = 4000


def run_row(name: str, seeds: int) -> dict:
    """Train one row for ``seeds`` seeds; per-seed curves and final evaluations."""
    model, gate, target = ROWS[name]
    cfg = small_tj_config(model, gate=gate).replace(gate_target=target)
    comp = runs.compiled(cfg)
    trainer = comp.trainer
    final = cfg.num_epochs  # the curriculum's final add rate
    evaluate = jax.jit(lambda p, k: trainer.evaluate(p, k, EVAL_EPISODES, True, final))
    out = []
    for seed in range(seeds):
        start = time.perf_counter()
        state = comp.init(jax.random.key(seed))
        curve = []
        for _ in range(cfg.num_segments):
            state, metrics = comp.train_segment(state)
            curve.append(
                {
                    k: float(metrics[k])
                    for k in ("env_steps", "train/success", "eval/success", "comm_rate")
                    if k in metrics
                }
            )
        learned = evaluate(state.train.params, jax.random.key(9))
        gas = trainer.evaluate_fixed(0, jax.random.key(9), EVAL_EPISODES, final)
        out.append(
            {
                "seed": seed,
                "success": float(learned["success"]),
                "always_gas": float(gas["success"]),
                "curve": curve,
                "wall_s": time.perf_counter() - start,
            }
        )
        print(f"{name} seed {seed}: {out[-1]['success']:.3f} (always-GAS {out[-1]['always_gas']:.3f})", flush=True)
    return {"row": name, "model": model, "gate": gate, "gate_target": target, "seeds": out}


def to_markdown(result: dict) -> str:
    lines = [
        "# Monte-Carlo control and IC3Net's learned gate (small junction)",
        "",
        f"Command: `{result['command']}`  ",
        f"Commit: `{result['commit']}`, date {result['date']}, {result['wall_s'] / 60:.1f} min in all.",
        "",
        "Preset: `experiments.configs.small_tj_config` (the `tj_fast` mechanics on a 5×5 junction with 2 cars, "
        f"1.28M env steps per seed). Crash-free rate, greedy, over {EVAL_EPISODES:,} episodes at the final add rate "
        "0.3; talk rate: the training rollouts' share of alive cars talking, last segment.",
        "",
        "| row | gate | gate target | crash-free per seed | always-GAS | talk rate (last segment) |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        per = " / ".join(f"{s['success']:.3f}" for s in r["seeds"])
        gas = r["seeds"][0]["always_gas"]
        talk = [s["curve"][-1].get("comm_rate") for s in r["seeds"]]
        talk = " / ".join("–" if t is None else f"{t:.2f}" for t in talk)
        target = r["gate_target"] if r["gate"] == "learned" else "–"
        lines.append(f"| {r['row']} | {r['gate']} | {target} | {per} | {gas:.3f} | {talk} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated subset of {','.join(ROWS)}")
    ap.add_argument("--out", default="experiments/results/tj_gate_probe")
    a = ap.parse_args(argv)
    rows = [r for r in a.rows.split(",") if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown or a.seeds < 1:
        ap.error(f"unknown rows {unknown} (choose from {list(ROWS)}) or --seeds < 1")
    start = time.perf_counter()
    result = {
        "command": "python -m experiments.tj_gate_probe " + " ".join(argv if argv is not None else sys.argv[1:]),
        "commit": rundir.git_commit() or "unknown",
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "rows": [run_row(r, a.seeds) for r in rows],
    }
    result["wall_s"] = time.perf_counter() - start
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=1))
    readme = out / "README.md"
    notes = ""
    marker = "<!-- notes below are written by hand -->"
    old = readme.read_text() if readme.exists() else ""
    if marker in old:
        notes = old.split(marker, 1)[1]
    readme.write_text(to_markdown(result) + "\n" + marker + notes)
    return result


if __name__ == "__main__":
    main()
