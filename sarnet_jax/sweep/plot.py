"""A sweep's learning curves: the ranking metric of every run against
environment steps (or segments), one colour per point, thin lines per seed and
a thick line for their mean. :meth:`SweepResult.write` draws ``curves.png``
with it; ``python -m sarnet_jax.sweep.plot DIR ...`` redraws it from a
written ``sweep.json`` (sweeps written before the curves were drawn)."""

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
        for x, y in zip(xs, curves):
            ok = np.isfinite(y) & np.isfinite(x)
            ax.plot(x[ok], y[ok], lw=0.7, alpha=0.35 if len(curves) > 1 else 1.0, color=colour)
        with warnings.catch_warnings():  # a segment NaN in every seed stays NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(np.stack(curves), 0)
        ok = np.isfinite(mean) & np.isfinite(xs[0])
        ax.plot(xs[0][ok], mean[ok], lw=2.0, color=colour, label=_label(row["values"], row["mean"]))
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


def main(argv: Sequence[str] | None = None) -> int:
    """Redraw ``curves.png`` in each sweep directory from its ``sweep.json``."""
    parser = argparse.ArgumentParser(prog="python -m sarnet_jax.sweep.plot", description=main.__doc__)
    parser.add_argument("dirs", nargs="+", type=Path, help="sweep output directories (with sweep.json)")
    args = parser.parse_args(argv)
    for d in args.dirs:
        source = d / "sweep.json"
        if not source.is_file():
            raise SystemExit(f"sweep plot: error: {source} does not exist")
        print(plot_sweep(json.loads(source.read_text()), d / "curves.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
