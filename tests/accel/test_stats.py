"""accel.stats: the exact binomial interval against its defining property and bad counts;
the permutation test against scipy's and its closed form."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from accel.stats import binomial_ci95, mean_difference_p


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


@pytest.mark.parametrize(
    "a, b",
    [
        ([1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]),
        ([0.2, 0.5, 0.9, 0.9], [0.1, 0.4]),
        ([3.0, 2.0], [1.0, 4.0, 0.5]),
    ],
)
def test_permutation_p_equals_the_fraction_of_splits_enumerated_by_hand(a, b):
    """Every split of the pooled values into groups of len(a) and len(b), counted here:
    the fraction whose |x̄_a − x̄_b| reaches the observed one."""
    pooled, k = np.array(a + b), len(a)
    observed = abs(np.mean(a) - np.mean(b))
    hits = splits = 0
    for chosen in itertools.combinations(range(len(pooled)), k):
        rest = np.delete(pooled, chosen)
        hits += abs(pooled[list(chosen)].mean() - rest.mean()) >= observed - 1e-12
        splits += 1
    assert mean_difference_p(a, b) == pytest.approx(hits / splits, abs=1e-12)


def test_permutation_p_of_complete_separation_is_two_over_the_splits():
    """k seeds at 1 against k at 0: only the observed split and its mirror are as extreme."""
    for k in (2, 3, 5):
        assert mean_difference_p([1.0] * k, [0.0] * k) == pytest.approx(2 / math.comb(2 * k, k))
    assert mean_difference_p([0.5] * 4, [0.5] * 3) == 1.0  # no difference at all


def test_permutation_p_refuses_empty_samples():
    with pytest.raises(ValueError, match="each sample needs two finite values"):
        mean_difference_p([float("nan"), 1.0], [1.0, 2.0])
