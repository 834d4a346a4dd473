"""The order-statistic upper bound on the p95: exact against a brute-force binomial sum,
and its coverage by simulation from known distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.options.order_statistics import quantile_upper_bound, upper_rank


def _brute_rank(n: int) -> int | None:
    """Smallest j with P(Binomial(n, 19/20) < j) >= 19/20, in exact integer arithmetic:
    20 * sum_{k < j} C(n, k) 19^k >= 19 * 20^n."""
    target = 19 * 20**n
    total = 0
    for k in range(n + 1):
        total += 20 * math.comb(n, k) * 19**k
        if total >= target:
            return k + 1 if k + 1 <= n else None
    return None  # pragma: no cover - k = n always reaches it


def test_rank_is_exact_against_a_brute_force_binomial_sum() -> None:
    for n in [*range(1, 301), 512, 1000, 1023, 1024, 2048]:
        assert upper_rank(n) == _brute_rank(n), n


@pytest.mark.parametrize(
    ("n", "rank"), [(1, None), (58, None), (59, 59), (64, 64), (100, 99), (1024, 985)]
)
def test_documented_ranks(n: int, rank: int | None) -> None:
    assert upper_rank(n) == rank


def test_too_few_samples_have_no_bound() -> None:
    assert quantile_upper_bound(np.arange(58.0)) is None
    # 59 samples: the bound is the maximum (1 - 0.95^59 = 0.9515 >= 0.95).
    assert quantile_upper_bound(np.arange(59.0)[::-1]) == 58.0


def test_the_bound_is_the_jth_order_statistic() -> None:
    values = np.random.default_rng(0).permutation(1024).astype(float)
    assert quantile_upper_bound(values) == 984.0  # X_(985), 0-based 984


@pytest.mark.parametrize("n", [59, 64, 200, 1024])
def test_coverage_by_simulation(n: int) -> None:
    """4,000 sample sets of n draws from Exp(1) (true p95 = ln 20): the bound covers the
    true p95 in at least 95 % of them, and as often as the binomial says it should
    (P(Binomial(n, 0.95) < j)), within 4 standard errors; the next-lower order statistic
    covers it less than 95 % of the time (the rank is the tightest)."""
    sets = 4000
    draws = np.random.default_rng(n).exponential(size=(sets, n))
    true_p95 = math.log(20.0)
    j = upper_rank(n)
    assert j is not None
    bounds = np.partition(draws, j - 1, axis=1)[:, j - 1]
    assert [quantile_upper_bound(row) for row in draws[:20]] == bounds[:20].tolist()
    coverage = float(np.mean(bounds >= true_p95))
    expected = sum(math.comb(n, k) * 0.95**k * 0.05 ** (n - k) for k in range(j))
    se = math.sqrt(expected * (1 - expected) / sets)
    assert expected >= 0.95
    assert abs(coverage - expected) <= 4 * se + 1e-12
    assert coverage >= 0.95 - 4 * math.sqrt(0.95 * 0.05 / sets)
    if j > 1:
        lower = np.partition(draws, j - 2, axis=1)[:, j - 2]
        below = sum(math.comb(n, k) * 0.95**k * 0.05 ** (n - k) for k in range(j - 1))
        assert below < 0.95
        se_below = math.sqrt(below * (1 - below) / sets)
        assert abs(float(np.mean(lower >= true_p95)) - below) <= 4 * se_below


def test_coverage_holds_with_ties() -> None:
    """A distribution with atoms (Poisson(3), p95 = 6): the bound stays conservative."""
    draws = np.random.default_rng(1).poisson(3.0, size=(4000, 64)).astype(float)
    bounds = np.max(draws, axis=1)  # j = 64 for 64 samples
    assert [quantile_upper_bound(row) for row in draws[:20]] == bounds[:20].tolist()
    assert float(np.mean(bounds >= 6.0)) >= 0.95
