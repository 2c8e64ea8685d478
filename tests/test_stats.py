"""Clopper–Pearson intervals against SciPy's beta quantiles (an independent implementation)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import special, stats

from evtjax.stats import clopper_pearson, mean_std, rate

CASES = [
    (0, 10),
    (0, 1000),
    (1, 10),
    (3, 50),
    (25, 50),
    (49, 50),
    (50, 50),
    (7, 12345),
    (500, 1000),
]


@pytest.mark.parametrize(("k", "n"), CASES)
def test_clopper_pearson_matches_scipy(k, n):
    r = clopper_pearson(k, n)
    low = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
    high = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
    assert r.low == pytest.approx(low, abs=1e-10)
    assert r.high == pytest.approx(high, abs=1e-10)
    assert r.low <= r.value <= r.high


def test_zero_failures_upper_end_is_about_3_7_over_n():
    for n in (100, 1000, 10000):
        r = clopper_pearson(0, n)
        assert r.high == pytest.approx(1 - 0.025 ** (1 / n), rel=1e-9)
        assert 3.6 / n < r.high < 3.75 / n
        assert "0/" in str(r) and "CI 0.00–" in str(r)  # never a bare "0%"


def test_small_rates_keep_their_digits():
    """A million trials pin rates far under 0.01%: the text keeps two significant digits there
    (the interval's ends from the beta quantiles), and two decimals elsewhere."""
    for k, n in ((8, 1_000_000), (1, 494_947)):
        text = str(clopper_pearson(k, n))
        match = re.fullmatch(rf"{k}/{n} = ([0-9.]+)% \(95% CI ([0-9.]+)–([0-9.]+)%\)", text)
        assert match, text
        value, low, high = (float(x) for x in match.groups())
        assert value == pytest.approx(100 * k / n, rel=0.05), text
        assert low == pytest.approx(100 * stats.beta.ppf(0.025, k, n - k + 1), rel=0.05), text
        assert high == pytest.approx(100 * stats.beta.ppf(0.975, k + 1, n - k), rel=0.05), text
    assert str(clopper_pearson(3, 5)).startswith("3/5 = 60.00% (95% CI 14.66–")


def test_interval_ends_are_the_beta_quantiles_over_a_grid():
    """The defining property, through the regularised incomplete beta: I_low(k, n - k + 1) is
    alpha/2 and I_high(k + 1, n - k) is 1 - alpha/2 (the ends' own tails)."""
    rng = np.random.default_rng(0)
    for n in rng.integers(1, 3000, 100):
        k = int(rng.integers(1, n)) if n > 1 else 0
        r = clopper_pearson(k, int(n))
        if k > 0:
            assert special.betainc(k, n - k + 1, r.low) == pytest.approx(0.025, abs=1e-8)
        if k < n:
            assert special.betainc(k + 1, n - k, r.high) == pytest.approx(0.975, abs=1e-8)


def test_rate_and_mean_std():
    r = rate(np.array([True, False, False, True]))
    assert (r.k, r.n) == (2, 4)
    mean, std, n = mean_std(np.array([1.0, 2.0, 3.0, math.nan]))
    assert (mean, n) == (2.0, 3) and std == pytest.approx(1.0)
    with pytest.raises(ValueError):
        clopper_pearson(5, 3)
