"""A sweep's result: every run's metrics, the scores and ranking, and the
files it writes."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sarnet_jax.sweep.plan import Plan
from sarnet_jax.training.config import Config


@dataclasses.dataclass
class SweepResult:
    """All runs of a sweep.

    - ``points[p]``: the swept values of point p; ``configs[p]``: its full
      config; ``seeds[s]``: seed s (key ``jax.random.key(seeds[s])``).
    - ``metrics[name]: [P, S, ...]`` every metric the trainer returned
      (per segment: ``[P, S, num_segments]``).
    - ``scores: [P, S]`` the ranking metric per run; ``order``: point indices
      best first (NaN scores last).
    - ``plan``: the device layout of the one compiled program; ``None`` for a
      sweep over static fields, whose ``static_groups`` hold each group's
      values, points, plan and timing (one compiled program each).
    """

    points: list[dict[str, Any]]
    configs: list[Config]
    seeds: list[int]
    metrics: dict[str, np.ndarray]
    metric: str
    mode: str
    last: int
    scores: np.ndarray
    order: list[int]
    timing: dict[str, Any]
    plan: Plan | None
    static_groups: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def plan_dict(self) -> dict[str, Any] | None:
        """The plan as JSON (with its derived call count and padding)."""
        if self.plan is None:
            return None
        return {**dataclasses.asdict(self.plan), "num_calls": self.plan.num_calls, "padding": self.plan.padding}

    @property
    def mean(self) -> np.ndarray:
        """``[P]`` mean score over seeds (NaN seeds ignored)."""
        return nan_reduce(np.nanmean, self.scores)

    @property
    def std(self) -> np.ndarray:
        """``[P]`` standard deviation over seeds (NaN seeds ignored)."""
        return nan_reduce(np.nanstd, self.scores)

    @property
    def has_curves(self) -> bool:
        """The ranking metric has one value per segment (``[P, S, num_segments]``),
        so ``curves.png`` can be drawn."""
        return np.ndim(self.metrics[self.metric]) == 3

    @property
    def best(self) -> tuple[dict[str, Any], Config]:
        """The best point's values and its config."""
        return self.points[self.order[0]], self.configs[self.order[0]]

    def rows(self) -> list[dict[str, Any]]:
        """Ranked table rows: rank, point, values, mean, std, per-seed scores."""
        mean, std = self.mean, self.std
        return [
            {
                "rank": rank + 1,
                "point": p,
                "values": self.points[p],
                "mean": _jsonable(mean[p]),
                "std": _jsonable(std[p]),
                "per_seed": {str(s): _jsonable(v) for s, v in zip(self.seeds, self.scores[p])},
            }
            for rank, p in enumerate(self.order)
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary: ranking, per-seed scores, every metric's final
        value per run, the ranking metric's curve per run (and the trainer's
        ``env_steps`` curve, the x axis of ``curves.png``, when it reports one
        per segment), configs, timing."""
        finals = {name: _last_value(v) for name, v in self.metrics.items()}
        curves = self.metrics[self.metric]
        steps = self.metrics.get("env_steps")
        if steps is not None and np.ndim(steps) != 3:
            steps = None
        return {
            "metric": self.metric,
            "mode": self.mode,
            "last_segments": self.last,
            "seeds": self.seeds,
            "config_class": f"{type(self.configs[0]).__module__}.{type(self.configs[0]).__qualname__}",
            "plan": self.plan_dict(),
            **({"static_groups": _plain(self.static_groups)} if self.static_groups else {}),
            "timing": self.timing,
            "ranking": [
                {
                    **_plain(row),
                    "config": self.configs[row["point"]].to_dict(),
                    "final": {
                        name: {str(s): _jsonable(v) for s, v in zip(self.seeds, vals[row["point"]])}
                        for name, vals in finals.items()
                    },
                    "curve": {str(s): _jsonable(c) for s, c in zip(self.seeds, curves[row["point"]])},
                    **(
                        {}
                        if steps is None
                        else {"env_steps": {str(s): _jsonable(c) for s, c in zip(self.seeds, steps[row["point"]])}}
                    ),
                }
                for row in self.rows()
            ],
        }

    def to_markdown(self) -> str:
        names = list(self.points[0])
        if self.plan is not None:
            layout = (
                f"{self.plan.num_calls} call(s) of {self.plan.groups_per_call} group(s) × "
                f"{self.plan.seeds_per_group} seed(s) over {self.plan.num_devices} device(s)"
            )
        else:
            layout = f"{len(self.static_groups)} static groups, one compiled program each, one after another"
        lines = [
            f"# Sweep: {type(self.configs[0]).__name__}, ranked by `{self.metric}` ({self.mode}, "
            f"mean of the last {self.last} segment(s), then over seeds)",
            "",
            f"{len(self.points)} points × {len(self.seeds)} seeds (seeds {self.seeds}); {layout}; "
            f"compile {self.timing['compile_s']:.1f} s, run {self.timing['run_s']:.1f} s"
            + (
                f", peak resident memory {self.timing['peak_rss_gib']:.2f} GiB."
                if self.timing.get("peak_rss_gib") is not None
                else "."
            ),
            "",
            "| rank | point | "
            + " | ".join(names)
            + " | mean | std | "
            + " | ".join(f"seed {s}" for s in self.seeds)
            + " |",
            "|" + "---|" * (4 + len(names) + len(self.seeds)),
        ]
        for row in self.rows():
            cells = [str(row["rank"]), str(row["point"])]
            cells += [_fmt(row["values"][n]) for n in names]
            cells += [_fmt(row["mean"]), _fmt(row["std"])]
            cells += [_fmt(v) for v in row["per_seed"].values()]
            lines.append("| " + " | ".join(cells) + " |")
        if self.static_groups:
            lines += ["", "| static group | values | points | compile s | run s |", "|---|---|---|---:|---:|"]
            for g, group in enumerate(self.static_groups):
                values = ", ".join(f"{k}={_fmt(v)}" for k, v in group["values"].items())
                points = ", ".join(str(p) for p in group["points"])
                lines.append(f"| {g} | {values} | {points} | {group['compile_s']:.1f} | {group['run_s']:.1f} |")
            if self.timing.get("unmerged_metrics"):
                lines += [
                    "",
                    "Metrics whose shapes differ between the groups (not merged): "
                    + ", ".join(f"`{m}`" for m in self.timing["unmerged_metrics"])
                    + ".",
                ]
        lines += [
            "",
            "Reproduce point `p`, seed `s`: `configs/point_<p>.json` holds its full config; run it with "
            "`make_trainer(Config.from_json(...)).train(jax.random.key(s), HParams.from_config(config))`.",
            "",
        ]
        if self.has_curves:
            lines += [
                f"Curves: `curves.png` (`{self.metric}` of every run per segment; "
                "redraw with `python -m sarnet_jax.sweep.plot <dir>`). Every metric of every run per "
                "segment: `runs/point_<p>/metrics.csv` (a run directory's format; column `name[i]` is the "
                "i-th seed of the list above).",
                "",
            ]
        return "\n".join(lines)

    def segment_rows(self, point: int) -> list[dict[str, float]]:
        """Point ``point``'s per-segment metrics as the rows of a run
        directory's ``metrics.csv`` (``segment`` from 1, then every metric
        with one value per segment; a run's extra axes and the seed axis
        flattened as a multi-seed run's are: ``name[i]`` is the i-th seed of
        :attr:`seeds` (C order over the trailing axes after it). Empty when the
        ranking metric has no per-segment curve (a trainer that reports finals
        only)."""
        if not self.has_curves:
            return []
        segments = np.shape(self.metrics[self.metric])[2]
        return point_rows(
            {
                name: np.asarray(v)[point]
                for name, v in self.metrics.items()
                if np.ndim(v) >= 3 and v.shape[2] == segments
            }
        )

    def write(self, out_dir: str | Path) -> Path:
        """Write ``sweep.json``, ``sweep.md``, ``configs/point_<p>.json`` and,
        when the ranking metric has a per-segment curve, ``curves.png``
        (:func:`~sarnet_jax.sweep.plot.plot_sweep`) and every point's
        per-segment metrics, ``runs/point_<p>/metrics.csv`` (:meth:`segment_rows`;
        read with :func:`sarnet_jax.rundir.read_metrics`, drawn with
        :func:`sarnet_jax.render.plot_curves`) under ``out_dir`` (process 0
        only on multi-host); return the directory."""
        from sarnet_jax.sharding import is_main_process

        out = Path(out_dir)
        if not is_main_process():
            return out
        (out / "configs").mkdir(parents=True, exist_ok=True)
        summary = self.to_dict()
        (out / "sweep.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
        (out / "sweep.md").write_text(self.to_markdown())
        for p, cfg in enumerate(self.configs):
            (out / "configs" / f"point_{p}.json").write_text(cfg.to_json() + "\n")
        if self.has_curves:
            from sarnet_jax.sweep.plot import plot_sweep

            plot_sweep(summary, out / "curves.png")
            for p in range(len(self.points)):
                write_point_csv(out, p, self.segment_rows(p))
        return out


def point_rows(per_seed: dict[str, np.ndarray]) -> list[dict[str, float]]:
    """``{name: [S, T, ...]}`` (one point's runs, every metric per segment) →
    one ``metrics.csv`` row per segment: ``segment`` from 1, then the
    metrics flattened as a multi-seed run's are (``name[i]``: seed i, C order
    over the trailing axes after it)."""
    from sarnet_jax.training.loop import flatten_metrics

    segments = min(np.shape(v)[1] for v in per_seed.values())
    moved = {name: np.moveaxis(np.asarray(v), 1, 0) for name, v in sorted(per_seed.items())}  # [T, S, ...]
    return [{"segment": t + 1, **flatten_metrics({name: v[t] for name, v in moved.items()})} for t in range(segments)]


def write_point_csv(out: Path, point: int, rows: list[dict[str, float]]) -> None:
    """``rows`` (:func:`point_rows`) as ``out/runs/point_<point>/metrics.csv``, replacing it."""
    from sarnet_jax.training.loop import CSVLogger

    log = CSVLogger(out / "runs" / f"point_{point}" / "metrics.csv")
    for row in rows:
        log.log(row)
    log.close()


def nan_reduce(fn: Callable, x: np.ndarray) -> np.ndarray:
    out = np.full(x.shape[0], np.nan)
    finite = np.any(np.isfinite(x), axis=1)
    if finite.any():
        out[finite] = fn(x[finite], axis=1)
    return out


def _last_value(x: np.ndarray) -> np.ndarray:
    """``[P, S, T, ...]`` → ``[P, S]``: the last segment (mean over trailing axes)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim > 2:
        x = x[:, :, -1]
    return x.reshape(x.shape[0], x.shape[1], -1).mean(-1)


def _plain(x: Any) -> Any:
    """Plain JSON values from a structure of Python and numpy values (a nested
    config, e.g. a swept ``TeamModel``, as its ``to_dict()``)."""
    return json.loads(json.dumps(x, default=_plain_default))


def _plain_default(o: Any) -> Any:
    from sarnet_jax.training.config import Config

    if isinstance(o, Config):
        return o.to_dict()
    return o.item() if hasattr(o, "item") else repr(o)


def _jsonable(x: Any) -> Any:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim:
        return [_jsonable(v) for v in x]
    return float(x) if np.isfinite(x) else None


def _fmt(x: Any) -> str:
    if x is None:
        return "nan"
    if isinstance(x, float):
        return f"{x:.4g}"
    from sarnet_jax.training.config import Config

    if isinstance(x, (dict, list, Config)):
        # mappings and nested configs (a swept ``team_models``) as compact JSON: short, and what --grid takes
        return f"`{json.dumps(_plain(x), sort_keys=True, separators=(',', ':'))}`"
    return str(x)


def run_scores(values: np.ndarray, last: int) -> np.ndarray:
    """``[P, S, num_segments]`` (or ``[P, S]``) → ``[P, S]``: NaN-aware mean
    over the last ``last`` segments (NaN only if all of them are NaN, e.g. no
    episode finished)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 2:
        return values
    if values.ndim != 3:
        raise ValueError(f"sweep: the ranking metric must be [num_segments] per run, got shape {values.shape[2:]}")
    tail = values[:, :, -last:]
    finite = np.isfinite(tail)
    count = finite.sum(-1)
    total = np.where(finite, tail, 0.0).sum(-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def rank(mean: np.ndarray, mode: str) -> list[int]:
    """Point indices best first; NaN means rank last; ties keep point order."""
    if mode not in ("max", "min"):
        raise ValueError(f"sweep: mode must be 'max' or 'min', got {mode!r}")
    key = np.where(np.isnan(mean), np.inf, -mean if mode == "max" else mean)
    return [int(i) for i in np.argsort(key, kind="stable")]
