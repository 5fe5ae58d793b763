"""The driver behind ``python -m experiments.<table>`` and ``sarnet-jax table``.

For each cell of a table (:func:`experiments.configs.cells`) it trains all
seeds at once (vmapped; one compiled program per cell), resuming from the
cell's run directory, evaluates every seed with the paper's protocol
(:mod:`sarnet_jax.evaluate`), and writes into ``--out``
(default ``experiments/results/<table>/``; ``--quick`` defaults to
``runs/quick/<table>/`` so smoke numbers never land next to real ones):

- ``results.json``: per cell the config, evaluation protocol, budget (and the
  paper's), wall time, environment steps, every metric per seed and its
  mean / std / 95 % CI, plus the command, git commit and date;
- ``README.md``: a markdown table of mean ± 95 % CI next to the paper's
  numbers (``unknown`` where the reference material does not give them);
- ``curves/<cell>.png``: learning curves (one line per seed);
- ``runs/<cell>/``: the run directories (checkpoints, ``metrics.csv``).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

import envs
from experiments import configs
from sarnet_jax import rundir, runs
from sarnet_jax.evaluate import make_evaluate, protocol_env_params
from sarnet_jax.seed_stats import aggregate_metrics, format_ci

RESULTS = Path(__file__).resolve().parent / "results"


def parser(table: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"python -m experiments.{table}",
        description=f"Train and evaluate every cell of '{table}' (see experiments/configs).",
    )
    p.add_argument("--seeds", type=int, default=5, help="training seeds per cell, run vmapped (default 5)")
    p.add_argument(
        "--budget",
        type=int,
        default=None,
        help=f"environment steps per run (default {configs.DEFAULT_BUDGETS[table]}; the paper: "
        f"{configs.PAPER_BUDGET} for particle envs)",
    )
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny sizes, SARNet only unless --models, 2 seeds")
    p.add_argument("--paper-scale", action="store_true", help="the paper's sizes and budget (days on a CPU)")
    p.add_argument("--models", default=None, help=f"comma-separated subset of {','.join(configs.MODELS)}")
    p.add_argument(
        "--cells",
        default=None,
        help="only these cells: comma-separated cell names, or strings a cell's name contains",
    )
    p.add_argument("--out", type=Path, default=None, help="output directory")
    p.add_argument("--truncated", action="store_true", help="also report the publication-time int()-truncated sums")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--extend",
        type=Path,
        default=None,
        metavar="DIR",
        help="train each cell on from its shorter finished run in the results directory DIR (its checkpoints "
        "and segment size kept: the result is that run trained to --budget); a cell DIR lacks trains from scratch",
    )
    return p


def extended_cell(cell: configs.Cell, source: Path, out: Path) -> configs.Cell:
    """``cell`` trained on from the run of it in the results directory
    ``source`` (``source/runs/<cell>``, checkpoints included): the stored
    config with the cell's length, so :func:`sarnet_jax.runs.train` extends
    that run exactly. The stored run keeps its segment size (where the cell's
    budget would pick another one), and must otherwise be the cell's config.
    Its run directory is copied to ``out/runs/<cell>``, unless ``out`` holds
    that run already (a resumed extension). A cell without a run in
    ``source`` comes back as it is."""
    slug = _slug(cell.name)
    src, dst = source / "runs" / slug, out / "runs" / slug
    if not (src / "config.json").exists():
        return cell
    spec = runs.algo(cell.algo)
    if spec.length_field is None:
        raise SystemExit(f"--extend: {cell.algo} has no length field to extend")
    stored = rundir.read_config(src / "config.json", spec.config_cls)
    try:
        config = runs.continued_config(stored, cell.config)
    except ValueError as err:  # ConfigError: the stored segment size cannot reach the cell's length
        raise SystemExit(f"--extend: {src} cannot be trained to {cell.name}'s budget: {err}") from err
    if config is None:
        other = [
            f for f in runs.differing_fields(stored, cell.config) if f not in (spec.length_field, spec.segment_field)
        ]
        if other:
            raise SystemExit(f"--extend: {src} is not a run of {cell.name}: fields {', '.join(other)} differ")
        config = stored  # the same length (at most the segment size differs): an ordinary resume
    if not (dst / "config.json").exists():
        if not rundir.checkpoint_steps(src):
            raise SystemExit(f"--extend: {src} holds no checkpoint to train on from")
        shutil.copytree(src, dst)
    return dataclasses.replace(cell, config=config)


def select_cells(table_cells: Sequence[configs.Cell], wanted: Sequence[str]) -> list[configs.Cell]:
    """The cells ``--cells`` names: a string that is a cell's whole name selects
    that cell alone (``tj6/ic3net``, not also ``tj6/ic3net-learned-gate``); any
    other string selects every cell whose name contains it (``cn6``, ``/sarnet``)."""
    names = {c.name for c in table_cells}
    exact = [w for w in wanted if w in names]
    partial = [w for w in wanted if w not in names]
    return [c for c in table_cells if c.name in exact or any(w in c.name for w in partial)]


def run_table(table: str, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Parse ``argv``, run the table, write its outputs; returns the results dict."""
    args = parser(table).parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"--seeds must be >= 1, got {args.seeds}")
    seeds = 2 if args.quick and args.seeds == 5 else args.seeds
    models = tuple(args.models.split(",")) if args.models else (("sarnet",) if args.quick else None)
    try:
        table_cells = configs.cells(
            table, budget=args.budget, quick=args.quick, paper_scale=args.paper_scale, models=models
        )
    except ValueError as err:
        raise SystemExit(str(err)) from err
    if args.cells:
        table_cells = select_cells(table_cells, args.cells.split(","))
        if not table_cells:
            raise SystemExit(f"--cells {args.cells!r} matches no cell of {table}")
    out = args.out or (Path("runs") / "quick" / table if args.quick else RESULTS / table)
    out.mkdir(parents=True, exist_ok=True)
    if args.extend is not None:
        if args.extend.resolve() == out.resolve():
            raise SystemExit("--extend: DIR must not be the output directory (the shorter run is kept as it is)")
        table_cells = [extended_cell(c, args.extend, out) for c in table_cells]
    results: dict[str, Any] = {
        "table": table,
        "command": rundir.command_line(f"python -m experiments.{table}", argv),
        "git_commit": rundir.git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "seeds": list(range(seeds)),
        "quick": bool(args.quick),
        "cells": {},
    }
    results["parts"] = [_provenance(results) | {"cells": [c.name for c in table_cells]}]
    path = out / "results.json"
    for cell in table_cells:
        results["cells"][cell.name] = run_cell(
            cell, seeds, out, truncated=args.truncated, progress=not args.no_progress
        )
        rundir.write_json(path, results)  # after every cell: a long table survives an interruption
    (out / "README.md").write_text(markdown(results, table_cells))
    print(f"wrote {path} and {out / 'README.md'}")
    return results


def run_cell(
    cell: configs.Cell, num_seeds: int, out: Path, *, truncated: bool = False, progress: bool = True
) -> dict[str, Any]:
    """Train ``num_seeds`` seeds of ``cell`` (vmapped), evaluate each, plot curves."""
    slug = _slug(cell.name)
    seeds = tuple(range(num_seeds))
    print(f"[{cell.table}] {cell.name}: {num_seeds} seed(s), {cell.budget} env steps each")
    meta_path = out / "runs" / slug / "run.json"
    # a resumed or extended run: its earlier calls' training time counts too
    prior = rundir.read_run_json(meta_path) if meta_path.exists() else {}
    t0 = time.time()
    outcome = runs.train(
        cell.config,
        out / "runs" / slug,
        seeds=seeds,
        progress=progress,
        checkpoint_every=max(1, cell.config.num_segments // 4),
    )
    # the cells' own clock (setup and compilation included, which run.json's wall_time_s leaves out),
    # summed over the calls that trained this run directory; older run.json files have only wall_time_s
    train_wall = prior.get("cell_wall_time_s", prior.get("wall_time_s", 0.0)) + time.time() - t0
    meta = rundir.read_run_json(meta_path)
    rundir.write_json(meta_path, {**meta, "cell_wall_time_s": train_wall})
    length_changes = meta.get("length_changes", [])
    a = runs.algo(cell.algo)
    params = a.actor_params(cell.config, outcome.runner_state)
    protocol = cell.eval.replace(truncate=truncated) if truncated else cell.eval
    t1 = time.time()
    per_seed = evaluate_seeds(cell.config, a.policy(cell.config), params, seeds, protocol)
    eval_wall = time.time() - t1
    _plot_cell(out, cell.name, cell.label, cell.algo, cell.config)
    env_steps = np.asarray(jax.device_get(outcome.runner_state.env_steps)).reshape(-1)
    return {
        "label": cell.label,
        "algo": cell.algo,
        "config": cell.config.to_dict(),
        "eval": protocol.to_dict(),
        "budget_env_steps": cell.budget,
        "paper_budget_env_steps": cell.paper_budget,
        "env_steps_per_seed": env_steps.tolist(),
        "train_wall_time_s": train_wall,
        "eval_wall_time_s": eval_wall,
        "columns": [list(c) for c in cell.columns],
        "paper": dict(cell.paper),
        "note": cell.note,
        **({"length_changes": length_changes} if length_changes else {}),
        "per_seed": per_seed,
        "aggregate": aggregate_metrics(per_seed),
    }


def evaluate_seeds(
    config: Any, policy: Any, params: Any, seeds: Sequence[int], protocol: Any
) -> dict[str, list[float]]:
    """``protocol`` on ``config``'s environment for each training seed's
    ``params`` (stacked over seeds when there are several; evaluation key
    ``10_000 + seed``): ``{metric: [per-seed value]}``."""
    env, env_params = envs.make(config.env, **dict(config.env_kwargs))
    # a curriculum is evaluated at its final stage (e.g. the junction's final add rate)
    evaluate = make_evaluate(env, protocol_env_params(env_params), policy, protocol, seeds=len(seeds) > 1)
    metrics = jax.device_get(evaluate(params, runs.seed_keys([10_000 + s for s in seeds])))
    return {k: np.atleast_1d(np.asarray(v, np.float64)).tolist() for k, v in sorted(metrics.items())}


def _plot_cell(out: Path, name: str, label: str, algo: str, config: Any) -> None:
    """``out/curves/<cell>.png`` from ``out/runs/<cell>/metrics.csv``."""
    from sarnet_jax.render import plot_curves

    slug = _slug(name)
    rows = rundir.read_metrics(out / "runs" / slug)
    try:
        plot_curves(rows, runs.algo(algo).curve_keys(config), out / "curves" / f"{slug}.png", title=label)
    except ValueError as err:
        print(f"  no learning curve for {name}: {err}")


def replot(out: Path) -> None:
    """Redraw every cell's learning curves of the table at ``out`` from its
    committed ``runs/<cell>/metrics.csv`` (e.g. after a plotting fix)."""
    if not (out / "results.json").exists():
        raise FileNotFoundError(f"replot: {out / 'results.json'} does not exist (not a table's results directory)")
    results = json.loads((out / "results.json").read_text())
    for name, res in results["cells"].items():
        config = runs.algo(res["algo"]).config_cls.from_dict(res["config"])
        _plot_cell(out, name, res["label"], res["algo"], config)


#: the files of a run directory that a results directory keeps (checkpoints stay out)
RUN_FILES = ("metrics.csv", "config.json", "run.json", "eval.csv")


def _fmt(stats: dict[str, float] | None) -> str:
    if stats is None:
        return "n/a"
    return format_ci(stats)


def markdown(results: dict[str, Any], table_cells: Sequence[configs.Cell]) -> str:
    """The results table: mean ± 95 % CI over seeds next to the paper's numbers."""
    table = results["table"]
    lines = [f"# {table}", ""]
    if results.get("quick"):
        lines += ["**Smoke run (`--quick`): tiny sizes, numbers are meaningless.**", ""]
    parts = _parts(results)
    for part in parts:
        where = "" if len(parts) < 2 else f" (cells {', '.join(part['cells'])})"
        lines += [
            f"Command{where}: `{part['command']}`  ",
            f"Commit: `{part['git_commit']}`, date {part['date']}, seeds {part['seeds']}.",
            "",
        ]
    lines += [
        "Each entry: mean ± 95 % CI (Student t) over seeds of the per-seed evaluation mean; "
        "`paper` is the published number where `shared/reference` gives it, else `unknown`.",
        "",
    ]
    by_columns: dict[tuple, list[configs.Cell]] = {}
    for cell in table_cells:
        by_columns.setdefault(cell.columns, []).append(cell)
    for columns, group in by_columns.items():
        shown = [c for c in group if c.name in results["cells"]]
        if not shown:  # a column group none of whose cells ran (e.g. a partial table): no empty table
            continue
        # int-truncated sums (the paper's numbers) first where the cells have them
        has_int = {key: any(f"{key}@int" in results["cells"][c.name]["aggregate"] for c in shown) for _, key in columns}
        header = ["cell", "budget (env steps; paper)"]
        for label, key in columns:
            header += [f"{label} (int)", f"{label} (paper)", label] if has_int[key] else [label, f"{label} (paper)"]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
        for cell in shown:
            res = results["cells"][cell.name]
            paper_budget = "unknown" if cell.paper_budget is None else f"{cell.paper_budget:.3g}"
            row = [cell.label, f"{res.get('budget_env_steps', cell.budget):.3g} ({paper_budget})"]
            for label, key in columns:
                paper = cell.paper.get(label)
                paper_text = "unknown" if paper is None else f"{paper:g}"
                if has_int[key]:
                    row += [_fmt(res["aggregate"].get(f"{key}@int")), paper_text, _fmt(res["aggregate"].get(key))]
                else:
                    row += [_fmt(res["aggregate"].get(key)), paper_text]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    lines += [
        "Notes:",
        "- Paper numbers: `shared/reference/paper_results.md` (the paper's Tables 1 and 2; its `±` is undefined, "
        "so only the means are listed; `unknown` where the paper gives none). The particle-environment numbers "
        "are the publication-time int()-truncated per-step sums: compare them with the `(int)` columns; the "
        "untruncated sums follow each. Traffic-junction rates are fractions; the paper's success definition is "
        "ambiguous, so its number stands next to both.",
        "- Budgets are far below the paper's (see the budget column) unless the budget column says otherwise.",
    ]
    notes = sorted({c.note for c in table_cells if c.note and c.name in results["cells"]})
    lines += [f"- {n}." for n in notes]
    for name, res in results["cells"].items():
        for change in res.get("length_changes", []):
            lines.append(
                f"- `{name}` was trained on from a shorter run: {change['field']} {change['from']} → "
                f"{change['to']} at segment {change['at_segment']} (`--extend`; the run the longer budget "
                "trains, at the shorter run's segment size, bit for bit)."
            )
    walls = [r["train_wall_time_s"] for r in results["cells"].values()]
    if walls:
        lines.append(f"- Training wall time: {sum(walls) / 60:.1f} min over {len(walls)} cells.")
    lines += ["", GENERATED_END, ""]
    return "\n".join(lines)


#: the line that ends the generated part of a table's README; text after it is
#: hand-written and kept by :func:`render`
GENERATED_END = "<!-- end of the generated table; notes below are kept by `experiments.tables render` -->"


def render(out: Path, table: str | None = None) -> None:
    """Rewrite ``out/README.md``'s generated table from ``out/results.json``,
    keeping the hand-written notes after it (after :data:`GENERATED_END`, or,
    in a README written before the marker existed, from the first paragraph
    after the generated notes list)."""
    path = out / "results.json"
    if not path.exists():
        raise FileNotFoundError(f"render: {path} does not exist (not a table's results directory)")
    results = json.loads(path.read_text())
    table = table or results["table"]
    write_keeping_notes(out / "README.md", markdown(results, configs.cells(table)), _notes_before_marker)


def _notes_before_marker(text: str) -> str:
    """The hand-written notes of a README written before :data:`GENERATED_END`
    existed: from the first paragraph after the generated notes list ("" if none)."""
    lines = text.splitlines()
    if "Notes:" not in lines:
        return ""
    i = lines.index("Notes:") + 1
    while i < len(lines) and lines[i].startswith("- "):
        i += 1
    return "\n".join(lines[i:]).lstrip("\n")


def write_keeping_notes(
    readme: Path, generated: str, notes_without_marker: Callable[[str], str] = lambda text: ""
) -> None:
    """Write ``generated`` (which ends with :data:`GENERATED_END`) to ``readme``,
    followed by the hand-written notes after the marker in the file already
    there (``notes_without_marker(text)`` where the file has no marker)."""
    tail = ""
    if readme.exists():
        text = readme.read_text()
        tail = text.split(GENERATED_END, 1)[1].lstrip("\n") if GENERATED_END in text else notes_without_marker(text)
    readme.write_text(generated + (tail + ("\n" if tail and not tail.endswith("\n") else "")))


def _provenance(results: dict[str, Any]) -> dict[str, Any]:
    return {k: results[k] for k in ("command", "git_commit", "date", "seeds")}


def _parts(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The runs a results dict was made from: its ``parts``, or (a single run
    written before parts were recorded) its own provenance over all its cells."""
    return results.get("parts") or [_provenance(results) | {"cells": sorted(results["cells"])}]


def _slug(name: str) -> str:
    """A cell's file-name form: ``"cn6/sarnet"`` → ``"cn6_sarnet"``."""
    return name.replace("/", "_")


def merge(out: Path, sources: Sequence[Path], table: str | None = None) -> dict[str, Any]:
    """Combine the ``results.json`` of several runs into one table at ``out``.

    A table can be run in parts (``--cells``, separate sessions or machines);
    this writes one ``results.json`` and ``README.md`` over all of them, keeping
    each part's command, commit, date and seeds, and copies the parts' learning
    curves and the small files of their run directories (:data:`RUN_FILES`:
    logs and configs, no checkpoints). A cell present in several sources is
    taken from the last one.

    ``table`` defaults to the sources' table. A source from another table
    contributes only the cells that ``table`` defines with exactly the same
    name and trainer config (e.g. ``memory``'s SARNet cell is ``table1``'s
    ``cn6/sarnet``), so a shared cell is trained once. Raises ``ValueError``
    for mixed tables without ``table``, or a smoke (``--quick``) source."""
    if not sources:
        raise ValueError("merge needs at least one source directory")
    missing = [str(src) for src in sources if not (Path(src) / "results.json").exists()]
    if missing:
        raise FileNotFoundError(f"merge: no results.json in {missing}")
    parts = [json.loads((Path(src) / "results.json").read_text()) for src in sources]
    if table is None:
        tables = {p["table"] for p in parts}
        if len(tables) != 1:
            raise ValueError(f"sources hold different tables {sorted(tables)}; name the target table")
        table = tables.pop()
    if any(p.get("quick") for p in parts):
        raise ValueError("cannot merge a --quick smoke run with real results")
    defined = {c.name: c for c in configs.cells(table)}
    merged: dict[str, Any] = {"table": table, "quick": False, "cells": {}, "parts": []}
    for src, part in zip(sources, parts):
        taken = {
            name: res
            for name, res in part["cells"].items()
            if part["table"] == table or (name in defined and _same_config(table, name, res))
        }
        if not taken:
            raise ValueError(f"{src}: no cell of {part['table']!r} is a cell of {table!r} with the same config")
        # the paper's numbers are the current table's (a source may predate a fix to the lookup)
        merged["cells"].update(
            {n: r | {"paper": dict(defined[n].paper)} if n in defined else r for n, r in taken.items()}
        )
        for sub in _parts(part):
            cells = [c for c in sub["cells"] if c in taken]
            if cells:
                merged["parts"].append(sub | {"cells": cells, "table": part["table"]})
        for name in taken:
            slug = _slug(name)
            files = [(Path(src) / "curves" / f"{slug}.png", out / "curves" / f"{slug}.png")]
            files += [(Path(src) / "runs" / slug / f, out / "runs" / slug / f) for f in RUN_FILES]
            for a, b in files:
                if a.exists() and a.resolve() != b.resolve():
                    b.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(a, b)
    # a cell taken again from a later source no longer belongs to the earlier part
    for i, part in enumerate(merged["parts"]):
        later = {c for p in merged["parts"][i + 1 :] for c in p["cells"]}
        part["cells"] = [c for c in part["cells"] if c not in later]
    merged["parts"] = [p for p in merged["parts"] if p["cells"]]
    merged |= _provenance(merged["parts"][-1])
    merged["seeds"] = sorted({s for p in merged["parts"] for s in p["seeds"]})
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_json(out / "results.json", merged)
    (out / "README.md").write_text(markdown(merged, configs.cells(table)))
    return merged


def _same_config(table: str, name: str, res: dict[str, Any]) -> bool:
    """Whether ``res`` (a cell result of another table) trained ``table``'s cell ``name``."""
    cell = next(c for c in configs.cells(table, budget=res["budget_env_steps"]) if c.name == name)
    return json.loads(json.dumps(cell.config.to_dict())) == json.loads(json.dumps(res["config"]))


def main(table: str) -> None:
    run_table(table)


if __name__ == "__main__":  # pragma: no cover
    ap = argparse.ArgumentParser(
        prog="python -m experiments.tables",
        description="merge: combine runs of one table (each a directory with results.json) into OUT; "
        "replot: redraw OUT's learning curves from its runs/*/metrics.csv; "
        "render: rewrite OUT/README.md's table from OUT/results.json (hand-written notes kept); "
        "tables themselves run as python -m experiments.table1 (or table2, deception, memory, attention)",
    )
    ap.add_argument("command", choices=["merge", "replot", "render"])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--table", default=None, help="merge: target table (default: the sources' table)")
    ap.add_argument("sources", type=Path, nargs="*")
    a = ap.parse_intermixed_args()
    if a.command == "replot":
        replot(a.out)
        print(f"redrew {a.out / 'curves'}")
    elif a.command == "render":
        render(a.out, a.table)
        print(f"rewrote {a.out / 'README.md'}")
    else:
        merge(a.out, a.sources, a.table)
        print(f"wrote {a.out / 'results.json'} and {a.out / 'README.md'}")
