"""Statistics over seeds, on the host: the mean, the sample standard deviation
and the Student-t 95 % confidence interval of per-seed results, and their
``mean ± ci95`` text (the tables' and the CLI's)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np


def t_quantile_975(dof: int) -> float:
    """Two-sided 95 % Student-t critical value for ``dof`` degrees of freedom."""
    from scipy import stats

    return float(stats.t.ppf(0.975, dof))


def aggregate_seeds(values: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Mean, sample standard deviation (ddof 1) and the half-width of the
    Student-t 95 % confidence interval of the mean over seeds.

    One seed gives ``std = ci95 = nan`` (no spread can be estimated)."""
    x = np.asarray(values, np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("aggregate_seeds: no values")
    n = int(x.size)
    mean = float(np.mean(x))
    if n == 1:
        return {"mean": mean, "std": math.nan, "ci95": math.nan, "n": n}
    std = float(np.std(x, ddof=1))
    return {"mean": mean, "std": std, "ci95": t_quantile_975(n - 1) * std / math.sqrt(n), "n": n}


def aggregate_metrics(per_seed: Mapping[str, Sequence[float] | np.ndarray]) -> dict[str, dict[str, float]]:
    """:func:`aggregate_seeds` for every metric of ``{name: [S] values}``."""
    return {name: aggregate_seeds(v) for name, v in per_seed.items()}


def format_ci(stats: Mapping[str, float], digits: int = 2) -> str:
    """``"mean ± ci95"`` (or just the mean for a single seed)."""
    if math.isnan(stats.get("ci95", math.nan)):
        return f"{stats['mean']:.{digits}f}"
    return f"{stats['mean']:.{digits}f} ± {stats['ci95']:.{digits}f}"


__all__ = ["aggregate_metrics", "aggregate_seeds", "format_ci", "t_quantile_975"]
