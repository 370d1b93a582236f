"""Confidence intervals, for the experiment's tables and the benchmarks' figures alike."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its confidence interval (Student's t, n - 1 degrees of freedom)."""
    from scipy import stats

    n = len(values)
    m = sum(values) / n
    if n < 2:
        return m, float("nan")
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (rliable's aggregate; scipy's 25 % trimmed mean)."""
    from scipy import stats

    return float(stats.trim_mean(values, 0.25))


def stratified_bootstrap(groups: Sequence[Sequence[float]], statistic: Callable[[Sequence[float]], float],
                         n_boot: int = 2000, level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """`statistic` over the pooled values of `groups` (each group a seed's test days) and its percentile
    interval (low, high) from resampling the groups with replacement and, within each drawn group,
    its values with replacement: the two levels of variation a few-seed study has (rliable's
    stratified bootstrap, with the seeds as strata resampled too)."""
    import numpy as np

    arrays = [np.asarray(g, dtype=np.float64) for g in groups]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError("every group needs at least one value")
    rng = np.random.default_rng(seed)
    point = statistic(np.concatenate(arrays))
    draws = np.empty(n_boot)
    for b in range(n_boot):
        picked = rng.integers(len(arrays), size=len(arrays))
        draws[b] = statistic(np.concatenate([arrays[i][rng.integers(arrays[i].size, size=arrays[i].size)]
                                             for i in picked]))
    tail = (1.0 - level) / 2 * 100
    low, high = np.percentile(draws, [tail, 100 - tail])
    return float(point), float(low), float(high)
