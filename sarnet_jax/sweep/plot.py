"""A sweep's learning curves: the ranking metric of every run against
environment steps (or segments), one colour per point, thin lines per seed and
a thick line for their mean. :meth:`SweepResult.write` draws ``curves.png``
with it; ``python -m sarnet_jax.sweep.plot DIR ...`` redraws it from a
written ``sweep.json`` (sweeps written before the curves were drawn).

:func:`plot_compare` (``python -m sarnet_jax.sweep.plot --compare OUT.png
[--metric M] [LABEL=]DIR ...``) draws several sweeps, or run directories, on
one figure from their ``metrics.csv``, which a sweep writes per segment: a
stopped sweep, which has no ``sweep.json``, compares too."""

from __future__ import annotations

import argparse
import json
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _series(per_seed: Mapping[str, Any]) -> list[np.ndarray]:
    """``{seed: [values, None for NaN]}`` (as ``sweep.json`` stores them) → float arrays."""
    return [np.array([np.nan if v is None else v for v in c], float) for c in per_seed.values()]


def _label(values: Mapping[str, Any], mean: Any) -> str:
    point = ", ".join(f"{k}={v}" for k, v in values.items())
    return f"{point} ({'nan' if mean is None else f'{mean:.3g}'})"


def _draw_seeds(ax: Any, xs: Sequence[np.ndarray], ys: Sequence[np.ndarray], colour: Any, label: str) -> None:
    """One run's seeds on ``ax``: a thin line per seed (``ys[i]`` against
    ``xs[i]``, NaN entries left out) and a thick, labelled line for their mean
    against the first seed's ``xs``."""
    for x, y in zip(xs, ys):
        ok = np.isfinite(y) & np.isfinite(x)
        ax.plot(x[ok], y[ok], lw=0.7, alpha=0.35 if len(ys) > 1 else 1.0, color=colour)
    with warnings.catch_warnings():  # a segment NaN in every seed stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(np.stack(ys), 0)
    ok = np.isfinite(mean) & np.isfinite(xs[0])
    ax.plot(xs[0][ok], mean[ok], lw=2.0, color=colour, label=label)


def plot_sweep(summary: Mapping[str, Any], path: str | os.PathLike, *, title: str = "") -> Path:
    """Draw ``summary`` (:meth:`SweepResult.to_dict`, or a loaded ``sweep.json``)
    to ``path``: per point (legend: its values and mean score), each seed's
    ranking-metric curve ``[num_segments]`` against its ``env_steps`` curve when
    the trainer reports one, else against the segment number. NaN entries (no
    episode ended in that segment) are left out. A ``ValueError`` names a sweep
    whose metric has no per-segment curve (a scalar per run)."""
    from sarnet_jax.render import _plt, _save_figure

    ranking = summary["ranking"]
    if not ranking or any(not isinstance(c, list) for r in ranking for c in r["curve"].values()):
        raise ValueError(f"plot_sweep: metric {summary.get('metric')!r} has no per-segment curve to draw")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=100)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    steps_known = all("env_steps" in r for r in ranking)
    for i, row in enumerate(ranking):
        colour = colours[i % len(colours)]
        curves = _series(row["curve"])
        if steps_known:
            xs = _series(row["env_steps"])
        else:
            xs = [np.arange(1, len(c) + 1, dtype=float) for c in curves]
        _draw_seeds(ax, xs, curves, colour, _label(row["values"], row["mean"]))
    if steps_known:
        ax.set_xlabel("environment steps")
    else:  # an older sweep.json: only the last segment's env steps are known
        final = ranking[0].get("final", {}).get("env_steps", {})
        last = next(iter(final.values()), None) if final else None
        ax.set_xlabel("segment" + ("" if last is None else f" (env steps at the last: {last:.4g})"))
    ax.set_ylabel(summary["metric"])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, title=f"point (score: mean of the last {summary['last_segments']})", title_fontsize=7)
    seeds = summary.get("seeds", [])
    return _save_figure(plt, fig, path, title or f"sweep: {summary['metric']}, seeds {seeds}, best first")


def _metrics_dirs(source: Path) -> list[Path]:
    """The directories holding ``metrics.csv`` under ``source``: itself (a run
    directory, or one sweep point's ``runs/point_<p>``), else a sweep's points."""
    if (source / "metrics.csv").is_file():
        return [source]
    points = sorted((source / "runs").glob("point_*/metrics.csv"), key=lambda f: int(f.parent.name[6:]))
    if not points:
        raise ValueError(f"plot_compare: {source} holds no metrics.csv (nor runs/point_*/metrics.csv)")
    return [f.parent for f in points]


def _seed_columns(rows: Sequence[Mapping[str, float]], name: str, where: Path) -> list[np.ndarray]:
    """``name``'s per-seed columns of ``rows`` in seed order (:func:`~sarnet_jax.render.curve_series`:
    ``name[i]``, or the one column ``name``); a ``ValueError`` names ``where`` if there is none."""
    from sarnet_jax.render import curve_series

    series = curve_series(rows, name)
    if not series:
        raise ValueError(f"plot_compare: {where}/metrics.csv has no column {name!r} (nor {name}[i])")
    return list(series.values())


def plot_compare(
    sources: Mapping[str, str | os.PathLike],
    path: str | os.PathLike,
    *,
    metric: str,
    title: str = "",
) -> Path:
    """Draw ``metric`` of every run under each of ``sources`` (``{label:
    directory}``; a sweep's output directory, one point's ``runs/point_<p>``, or a
    run directory) to ``path``: one colour per source (per point of a sweep of
    several), thin lines per seed and a thick line for their mean over the
    segments all its seeds reached, against ``env_steps`` where ``metrics.csv``
    has it, else against the segment. Reads only ``metrics.csv``, so a sweep
    stopped before its ``sweep.json`` was written compares as well.
    A ``ValueError`` names a directory without ``metrics.csv`` or without the
    metric."""
    from sarnet_jax.render import _plt, _save_figure, curve_series
    from sarnet_jax.rundir import read_metrics

    if not sources:
        raise ValueError("plot_compare: no sources to draw")
    lines = []  # (label, x per seed or None, y per seed)
    for label, source in sources.items():
        dirs = _metrics_dirs(Path(source))
        for d in dirs:
            rows = read_metrics(d)
            if not rows:
                raise ValueError(f"plot_compare: {d}/metrics.csv holds no segment")
            ys = _seed_columns(rows, metric, d)
            steps = curve_series(rows, "env_steps")
            xs = list(steps.values()) if steps else None
            lines.append((label if len(dirs) == 1 else f"{label} {d.name}", xs, ys))
    steps_known = all(xs is not None for _, xs, _ in lines)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=100)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, xs, ys) in enumerate(lines):
        colour = colours[i % len(colours)]
        if not steps_known:
            xs = [np.arange(1, len(y) + 1, dtype=float) for y in ys]
        elif len(xs) == 1:  # one env-steps column for all seeds
            xs = xs * len(ys)
        _draw_seeds(ax, xs, ys, colour, f"{label} ({len(ys)} seed{'s' * (len(ys) > 1)})")
    ax.set_xlabel("environment steps" if steps_known else "segment")
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save_figure(plt, fig, path, title or f"{metric}: thin lines per seed, thick their mean")


def _label_and_dir(text: str) -> tuple[str, Path]:
    label, sep, directory = text.partition("=")
    return (label, Path(directory)) if sep else (Path(text).name, Path(text))


def main(argv: Sequence[str] | None = None) -> int:
    """Redraw ``curves.png`` in each sweep directory from its ``sweep.json``; with
    ``--compare OUT``, draw the sweeps' (or run directories') ``metrics.csv``
    curves on one figure instead."""
    parser = argparse.ArgumentParser(prog="python -m sarnet_jax.sweep.plot", description=main.__doc__)
    parser.add_argument(
        "dirs", nargs="+", help="sweep output directories (with sweep.json); with --compare, [LABEL=]DIR each"
    )
    parser.add_argument("--compare", type=Path, default=None, help="draw every DIR's metrics.csv on one figure here")
    parser.add_argument("--metric", default="eval/success", help="with --compare: the column to draw")
    args = parser.parse_args(argv)
    if args.compare is not None:
        sources = dict(_label_and_dir(t) for t in args.dirs)
        if len(sources) < len(args.dirs):
            raise SystemExit("sweep plot: error: two sources share a label; name them LABEL=DIR")
        try:
            print(plot_compare(sources, args.compare, metric=args.metric))
        except ValueError as e:
            raise SystemExit(f"sweep plot: error: {e}") from None
        return 0
    for d in map(Path, args.dirs):
        source = d / "sweep.json"
        if not source.is_file():
            raise SystemExit(f"sweep plot: error: {source} does not exist")
        print(plot_sweep(json.loads(source.read_text()), d / "curves.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
