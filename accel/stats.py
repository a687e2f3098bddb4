"""Means with Student-t 95 % confidence intervals (the report tables' and the sweeps'),
exact binomial intervals for success rates, and an exact permutation test of two means.

A figure is the mean of n samples x_1..x_n (episodes pooled over chip instances, one value
per chip instance, or one per sweep seed); its uncertainty is the half-width of the two-sided 95 %
Student-t interval of that mean,

    h = t_{0.975, n−1} · s / √n,   s² = Σ (x_i − x̄)² / (n − 1),

the interval of ``scipy.stats.t.interval(0.95, n − 1, loc=x̄, scale=s/√n)``. With fewer than
two samples the half-width is undefined (NaN); samples equal to within rounding (relative
1e-12) give 0, not the few-ulp spread of their float sum.

Examples
--------
>>> m = mean_ci95([1.0, 2.0, 3.0])
>>> m.mean, round(m.ci95, 4), m.n
(2.0, 2.4841, 3)
>>> mean_ci95([5.0]).n, math.isnan(mean_ci95([5.0]).ci95)
(1, True)
>>> mean_ci95([0.1 + 0.2, 0.3]).ci95
0.0
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
from scipy import stats

#: Confidence level of every interval in the reports [-].
CONFIDENCE = 0.95


class MeanCI(NamedTuple):
    """A sample mean, the half-width of its 95 % Student-t interval, and the sample count."""

    mean: float
    """x̄ (NaN without samples)."""
    ci95: float
    """t_{0.975, n−1}·s/√n (NaN for n < 2)."""
    n: int
    """Finite samples used."""


def mean_ci95(samples: Iterable[float]) -> MeanCI:
    """Mean and 95 % Student-t half-width of ``samples`` (``None`` and non-finite dropped).

    Parameters
    ----------
    samples : iterable of float, shape (n,)
        Independent samples of the quantity.

    Returns
    -------
    MeanCI
        ``mean``, ``ci95`` (half-width, the samples' unit) and ``n``.
    """
    x = np.asarray([float(v) for v in samples if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return MeanCI(math.nan, math.nan, 0)
    mean = float(x.mean())
    if n < 2:
        return MeanCI(mean, math.nan, 1)
    if np.all(x == x[0]) or np.allclose(x, x[0], rtol=1e-12, atol=0.0):
        return MeanCI(mean, 0.0, n)  # identical samples (up to rounding): no spread
    sem = float(x.std(ddof=1)) / math.sqrt(n)
    return MeanCI(mean, float(stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1)) * sem, n)


def binomial_ci95(successes: int, n: int) -> tuple[float, float]:
    """The exact (Clopper–Pearson) two-sided 95 % interval of a success probability after
    ``successes`` of ``n`` independent trials:

        lo = B⁻¹(α/2; k, n − k + 1),   hi = B⁻¹(1 − α/2; k + 1, n − k),   α = 0.05,

    with B⁻¹ the beta distribution's quantile, lo = 0 for k = 0 and hi = 1 for k = n (Clopper
    & Pearson, Biometrika 26, 1934). Unlike a t-interval on 0/1 outcomes it does not collapse
    to zero width when every trial agrees: 8 of 8 bounds the rate only to [0.63, 1].

    >>> [round(v, 3) for v in binomial_ci95(8, 8)]
    [0.631, 1.0]
    >>> [round(v, 3) for v in binomial_ci95(0, 4)]
    [0.0, 0.602]
    """
    if (
        isinstance(successes, bool)
        or isinstance(n, bool)
        or int(n) != n
        or int(successes) != successes
    ):
        raise ValueError(f"successes and n must be integers, got {successes!r}, {n!r}")
    k, n = int(successes), int(n)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= successes <= n and n >= 1, got {k} of {n}")
    alpha = 1.0 - CONFIDENCE
    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def mean_difference_p(a: Iterable[float], b: Iterable[float]) -> float:
    """Exact two-sided permutation p-value of the difference of two sample means.

    Under the null hypothesis that the samples come from one distribution, every split of
    the pooled n_a + n_b values into groups of n_a and n_b is equally likely; the p-value is
    the fraction of the C(n_a + n_b, n_a) splits whose |x̄_a − x̄_b| is at least the observed
    one (Fisher's randomisation test; ``scipy.stats.permutation_test`` enumerating every
    split, so it is exact for any sample size it can enumerate, ties and all-equal groups
    included, where a t interval of zero width bounds nothing). Five seeds at 1.0 against
    five at 0.0 give 2/C(10, 5) = 0.0079; two against two can give no less than 2/C(4, 2) =
    0.33.

    >>> round(mean_difference_p([1.0] * 5, [0.0] * 5), 4)
    0.0079
    >>> round(mean_difference_p([1.0, 1.0], [0.0, 0.0]), 4)
    0.3333

    Parameters
    ----------
    a, b : iterable of float
        The two samples (``None`` and non-finite values dropped), each of at least two
        values, C(n_a + n_b, n_a) ≤ 10⁶.

    Returns
    -------
    float
        The p-value in (0, 1].
    """
    x, y = (np.asarray([float(v) for v in s if v is not None], dtype=float) for s in (a, b))
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size < 2 or y.size < 2:
        raise ValueError(f"each sample needs two finite values, got {x.size} and {y.size}")
    if math.comb(x.size + y.size, x.size) > 1_000_000:
        raise ValueError(f"C({x.size + y.size}, {x.size}) splits are too many to enumerate")

    def spread(u: np.ndarray, v: np.ndarray, axis: int) -> np.ndarray:
        return np.abs(u.mean(axis=axis) - v.mean(axis=axis))

    test = stats.permutation_test(
        (x, y), spread, vectorized=True, n_resamples=np.inf, alternative="greater"
    )
    return float(test.pvalue)
