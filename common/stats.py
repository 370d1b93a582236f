"""Confidence intervals, for the experiment's tables and the benchmarks' figures alike."""

from __future__ import annotations

import math
from collections.abc import Sequence


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its confidence interval (Student's t, n - 1 degrees of freedom)."""
    from scipy import stats

    n = len(values)
    m = sum(values) / n
    if n < 2:
        return m, float("nan")
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
