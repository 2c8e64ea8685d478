"""Rates with exact confidence intervals, and summaries of results tables.

Clopper–Pearson intervals come from the regularised incomplete beta function, evaluated here by
its continued fraction (Numerical Recipes' betacf) and inverted by bisection, so reports need no
SciPy; the tests check it against SciPy's beta quantiles.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 3e-16
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b), a, b > 0, 0 <= x <= 1."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def beta_quantile(q: float, a: float, b: float) -> float:
    """The q-quantile of Beta(a, b), by bisection on I_x(a, b) (monotone in x)."""
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = (lo + hi) / 2
        if betainc(a, b, mid) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-15:
            break
    return (lo + hi) / 2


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
            f"{self.k}/{self.n} = {100 * self.value:.2f}% "
            f"({pct}% CI {100 * self.low:.2f}–{100 * self.high:.2f}%)"
        )


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> Rate:
    """Exact two-sided interval for a binomial rate; for k = 0 the upper end is
    1 - (alpha/2)^(1/n), about 3.7/n at 95%."""
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return Rate(0, 0, 0.0, 1.0, confidence)
    tail = (1 - confidence) / 2
    low = 0.0 if k == 0 else beta_quantile(tail, k, n - k + 1)
    high = 1.0 if k == n else beta_quantile(1 - tail, k + 1, n - k)
    return Rate(int(k), int(n), low, high, confidence)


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
