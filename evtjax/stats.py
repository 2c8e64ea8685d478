"""Rates with exact confidence intervals, and summaries of results tables.

Clopper–Pearson intervals are SciPy's (`scipy.stats.binomtest(k, n).proportion_ci(method="exact")`,
the beta quantiles); the tests check them against `scipy.stats.beta.ppf` directly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import stats


@dataclasses.dataclass(frozen=True)
class Rate:
    """k events in n trials, with the two-sided Clopper–Pearson interval at `confidence`."""

    k: int
    n: int
    low: float
    high: float
    confidence: float = 0.95

    @property
    def value(self) -> float:
        return self.k / self.n if self.n else math.nan

    def __str__(self) -> str:
        if self.n == 0:
            return "no trials"
        pct = int(round(self.confidence * 100))
        return (
            f"{self.k}/{self.n} = {_percent(self.value)}% "
            f"({pct}% CI {_percent(self.low)}–{_percent(self.high)}%)"
        )


def _percent(x: float) -> str:
    """100 x with two decimals, or two significant digits under 0.1% (a million trials pin rates
    of 0.001%, which two decimals would print as 0.00)."""
    p = 100 * x
    if 0 < p < 0.1:
        return f"{p:.{1 - math.floor(math.log10(p))}f}"  # no exponent: 0.0000051, not 5.1e-06
    return f"{p:.2f}"


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> Rate:
    """Exact two-sided interval for a binomial rate; for k = 0 the upper end is
    1 - (alpha/2)^(1/n), about 3.7/n at 95%."""
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return Rate(0, 0, 0.0, 1.0, confidence)
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return Rate(int(k), int(n), float(ci.low), float(ci.high), confidence)


def rate(events: np.ndarray, confidence: float = 0.95) -> Rate:
    """Clopper–Pearson rate of the True entries of a boolean array."""
    events = np.asarray(events, dtype=bool)
    return clopper_pearson(int(events.sum()), int(events.size), confidence)


def mean_std(values: np.ndarray) -> tuple[float, float, int]:
    """Mean, sample standard deviation and count of the finite entries."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return math.nan, math.nan, 0
    std = float(values.std(ddof=1)) if values.size > 1 else 0.0
    return float(values.mean()), std, int(values.size)
