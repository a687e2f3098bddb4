"""accel.stats: the exact binomial interval against its defining property and bad counts."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from accel.stats import binomial_ci95


@given(st.integers(1, 200).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_clopper_pearson_ends_have_tail_probability_2_5_percent(case):
    """At the lower end P(X >= k) = 2.5 %, at the upper end P(X <= k) = 2.5 % (binomial
    tails, an independent statement of the interval); the point estimate lies inside."""
    k, n = case
    lo, hi = binomial_ci95(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    if k > 0:
        assert stats.binom.sf(k - 1, n, lo) == pytest.approx(0.025, abs=1e-7)
    if k < n:
        assert stats.binom.cdf(k, n, hi) == pytest.approx(0.025, abs=1e-7)


@pytest.mark.parametrize("k, n", [(-1, 4), (5, 4), (0, 0), (1.5, 4), (True, 4)])
def test_bad_counts_are_refused(k, n):
    with pytest.raises(ValueError, match="successes"):
        binomial_ci95(k, n)
