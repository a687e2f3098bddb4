"""The counter-based normals of the read noise (accel.normals): Philox4x32-10 against its
published known answers, the Box–Muller pieces against numpy's float64 functions, and the
normals' moments and correlations against N(0, 1) white noise.

Statistical checks: every statistic is a z-score under the null hypothesis (independent
N(0, 1) values), rejected at |z| > 5: a false-alarm rate of 5.7e-7 per statistic, under 2e-5
for all of this file's checks together (Bonferroni); the keys are fixed, so a run is
deterministic and that rate is the chance that a fixed key is unlucky.
"""

import numba
import numpy as np
import pytest
from scipy import stats

from accel.normals import (
    WIDE_GROUPS,
    block_normals,
    block_rows,
    block_scratch,
    fill_normals,
    philox4x32,
    radius,
    turn,
)

Z_MAX = 5.0  # two-sided false-alarm rate 5.7e-7 per statistic
MASK = 0xFFFFFFFF


# Random123's known-answer vectors (kat_vectors: philox4x32 10): counter, key, output.
PHILOX_KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((MASK,) * 4, (MASK, MASK), (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]


@pytest.mark.parametrize(("counter", "key", "expected"), PHILOX_KAT)
def test_philox_matches_the_published_known_answers(counter, key, expected):
    words = philox4x32(*map(np.uint64, counter), *map(np.uint64, key))
    assert [int(w) for w in words] == list(expected)


@numba.njit
def _radii(words, out):
    for i in range(words.size):
        out[i] = radius(words[i])


@numba.njit
def _turns(words, cos, sin):
    for i in range(words.size):
        cos[i], sin[i] = turn(words[i])


def edge_words():
    """Random 32-bit words and the edges: 0, 1, the quarter-turn boundaries, 2³² − 1."""
    words = np.random.default_rng(0).integers(0, 2**32, 200_000, dtype=np.uint64)
    edges = [0, 1, 2, 2**30 - 1, 2**30, 2**31 - 1, 2**31, 3 * 2**30, 2**32 - 2, 2**32 - 1]
    return np.concatenate([np.array(edges, dtype=np.uint64), words])


def test_box_muller_pieces_equal_numpys_functions():
    """ρ = √(−2 ln u) and (cos θ, sin θ) against float64 numpy: the radius within 6e-5
    absolute (float32's grid of u near 1, where ρ is small) and 4e-6 relative for ρ > 0.1,
    the angle's cosine and sine within 3e-7; the tail ends at √(2·32·ln 2)."""
    words = edge_words()
    rho = np.empty(words.size, np.float32)
    _radii(words, rho)
    u = ((words >> 1).astype(float) + 0.5) * 2.0**-31
    expected = np.sqrt(-2 * np.log(u))
    assert np.abs(rho - expected).max() < 6e-5
    away = expected > 0.1
    assert np.max(np.abs(rho[away] - expected[away]) / expected[away]) < 4e-6
    assert rho[0] == pytest.approx(np.sqrt(2 * 32 * np.log(2)), rel=1e-6)
    cos, sin = np.empty(words.size, np.float32), np.empty(words.size, np.float32)
    _turns(words, cos, sin)
    theta = 2 * np.pi * (words.astype(float) + 0.5) * 2.0**-32
    assert np.abs(cos - np.cos(theta)).max() < 3e-7
    assert np.abs(sin - np.sin(theta)).max() < 3e-7


@numba.njit
def _reference_row(n_out, key0, key1, row, stream):
    """The module docstring's normals of flat row ``row``, group by group, each group's
    Philox words transformed as they are drawn (n_out,)."""
    groups = (n_out + 3) // 4
    z = np.empty(4 * groups, np.float32)
    k0, k1 = np.uint64(key0), np.uint64(key1)
    for g in range(groups):
        w = philox4x32(np.uint64(g), np.uint64(row), np.uint64(stream), np.uint64(0), k0, k1)
        rho0, rho2 = radius(w[0]), radius(w[2])
        cos1, sin1 = turn(w[1])
        cos3, sin3 = turn(w[3])
        z[g], z[groups + g] = rho0 * cos1, rho0 * sin1
        z[2 * groups + g], z[3 * groups + g] = rho2 * cos3, rho2 * sin3
    return z[:n_out]


# Rows narrower and wider than WIDE_GROUPS groups (drawn across rows and across groups), at
# the threshold, with spare draws in the last group or none.
WIDTHS = (1, 6, 9, 4 * WIDE_GROUPS - 1, 4 * WIDE_GROUPS, 4 * WIDE_GROUPS + 1, 128)


@pytest.mark.parametrize("n_out", WIDTHS)
def test_a_rows_normals_depend_only_on_key_row_and_stream(n_out):
    """fill_normals and block_normals (from any first row) give the docstring's values
    bit for bit, row by row across blocks of block_rows rows; rows of n_out columns are the
    first n_out of their groups' draws; other streams and keys give other values."""
    rows = block_rows(n_out) + 3  # two blocks, the second short
    z = np.empty((2, rows, n_out), np.float32)
    fill_normals(z, 11, 12, 1)
    for n in range(2):
        for r in range(rows):
            assert z[n, r].tobytes() == _reference_row(n_out, 11, 12, n * rows + r, 1).tobytes()
    block = np.empty((3, n_out), np.float32)
    block_normals(block, *block_scratch(n_out, 3), 11, 12, rows + 5, 1)
    assert block.tobytes() == z[1, 5:8].tobytes()
    again = np.empty_like(z)
    fill_normals(again, 11, 12, 1)
    assert again.tobytes() == z.tobytes()
    for key0, key1, stream in ((11, 12, 0), (12, 12, 1), (11, 13, 1)):
        fill_normals(again, key0, key1, stream)
        assert not np.any(again == z)


def z_scores(v):
    """Z-scores of the mean, variance, skewness and excess kurtosis of v (n,) under i.i.d.
    N(0, 1) (asymptotic standard errors √(1/n), √(2/n), √(6/n), √(24/n)), and the
    Kolmogorov–Smirnov p-value."""
    n = v.size
    scores = np.array(
        [
            v.mean() * np.sqrt(n),
            (v.var() - 1.0) / np.sqrt(2.0 / n),
            stats.skew(v) / np.sqrt(6.0 / n),
            stats.kurtosis(v) / np.sqrt(24.0 / n),
        ]
    )
    return scores, stats.kstest(v, "norm").pvalue


def correlation_score(a, b):
    """√n·r of the Pearson correlation of a and b (n,): ~N(0, 1) for independent values."""
    return np.corrcoef(a, b)[0, 1] * np.sqrt(a.size)


def draws(key0, key1, stream, shape=(2, 1024, 128)):
    z = np.empty(shape, np.float32)
    fill_normals(z, key0, key1, stream)
    return z


def test_normals_have_the_moments_of_n01():
    """Mean 0, variance 1, skewness 0, excess kurtosis 0 and a standard normal
    distribution (KS) over 262,144 draws per key, for three keys; the same statistics reject
    draws 1.5 % too wide and draws from a distribution with heavier tails."""
    for key0, key1 in ((0, 0), (0x9E3779B9, 7), (MASK, MASK >> 1)):
        v = draws(key0, key1, 0).ravel().astype(float)
        scores, p_value = z_scores(v)
        assert np.all(np.abs(scores) < Z_MAX), scores
        assert p_value > 5.7e-7
    v = draws(3, 4, 0).ravel().astype(float)
    assert np.abs(z_scores(1.015 * v)[0][1]) > Z_MAX  # the checks can fail
    heavy = v * np.sqrt(np.random.default_rng(1).uniform(0.7, 1.3, v.size))
    assert np.abs(z_scores(heavy)[0][3]) > Z_MAX


def test_normals_are_uncorrelated_across_columns_rows_streams_and_keys():
    """√n·r below 5 between neighbouring values of a row (lags 1 to 4, and the two normals of
    one Box–Muller pair, columns g and G + g), of neighbouring rows, of the two streams of
    a read, and of reads whose keys differ by one; squares too (dependence beyond linear);
    the check flags an autocorrelation of 0.02."""
    z = draws(5, 6, 0)
    flat = z.ravel().astype(float)
    columns = z.reshape(-1, z.shape[2]).astype(float)
    groups = z.shape[2] // 4
    pairs = [(flat[:-lag], flat[lag:]) for lag in (1, 2, 3, 4)]
    pairs.append((columns[:, :groups].ravel(), columns[:, groups : 2 * groups].ravel()))
    pairs.append((columns[:-1].ravel(), columns[1:].ravel()))  # neighbouring rows
    pairs.append((flat, draws(5, 6, 1).ravel().astype(float)))  # streams of one read
    pairs.append((flat, draws(6, 6, 0).ravel().astype(float)))  # keys one apart
    pairs.append((flat, draws(5, 7, 0).ravel().astype(float)))
    for a, b in pairs:
        assert abs(correlation_score(a, b)) < Z_MAX
        assert abs(correlation_score(a * a, b * b)) < Z_MAX
    correlated = flat[1:] + 0.02 * flat[:-1]
    assert abs(correlation_score(correlated[1:], correlated[:-1])) > Z_MAX  # it can fail
