"""Distribution-free upper confidence bounds on a quantile, from order statistics.

Of ``n`` independent draws ``X_1..X_n`` of any continuous distribution with
``p``-quantile ``x_p``, the number below ``x_p`` is ``Binomial(n, p)``. The ``j``-th
smallest draw ``X_(j)`` lies at or above ``x_p`` exactly when fewer than ``j`` draws lie
below it, so

    P(X_(j) >= x_p) = P(Binomial(n, p) < j) = F(j - 1),

with ``F`` the binomial CDF. The smallest ``j`` with ``F(j - 1) >= c`` is the tightest
order statistic that covers ``x_p`` with confidence at least ``c``: ``j - 1`` is the
``c``-quantile of ``Binomial(n, p)`` (:func:`upper_rank`). When even ``j = n`` does not
reach ``c`` (``1 - p^n < c``: for p = c = 0.95, ``n < 59``), no order statistic is an
upper bound at that confidence and there is none (:func:`quantile_upper_bound` returns
None). With ties (a distribution with atoms) fewer draws lie strictly below ``x_p`` and
the bound only gets more conservative.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.stats import binom

__all__ = ["CONFIDENCE", "QUANTILE", "quantile_upper_bound", "upper_rank"]

QUANTILE = 0.95
"""The quantile the robustness study bounds (its p95)."""
CONFIDENCE = 0.95
"""Confidence of the bound: it covers the true quantile in at least 95 % of sample sets."""


def upper_rank(n: int, *, quantile: float = QUANTILE, confidence: float = CONFIDENCE) -> int | None:
    """The 1-based rank ``j`` of the order statistic bounding the ``quantile`` from above.

    The smallest ``j`` with ``P(Binomial(n, quantile) < j) >= confidence`` (see the
    module), or None when ``j`` would exceed ``n`` (too few samples for a bound).

    Parameters
    ----------
    n : int
        Number of samples (>= 1).
    quantile, confidence : float
        In (0, 1).

    Returns
    -------
    int or None
        ``j`` in ``[1, n]``; at the defaults 64 for ``n = 64`` (the maximum), 985 for
        ``n = 1024``, None for ``n < 59``.
    """
    # ppf: the smallest k with F(k) >= confidence; checked against the CDF itself so that
    # a rounding in ppf's search cannot move the rank by one.
    k = int(binom.ppf(confidence, n, quantile))
    while k < n and binom.cdf(k, n, quantile) < confidence:
        k += 1
    while k > 0 and binom.cdf(k - 1, n, quantile) >= confidence:
        k -= 1
    j = k + 1
    return j if j <= n else None


def quantile_upper_bound(
    values: NDArray[np.float64], *, quantile: float = QUANTILE, confidence: float = CONFIDENCE
) -> float | None:
    """``X_(j)`` of ``values`` (S,), :func:`upper_rank`'s order statistic; None when
    ``S`` is too small for a bound."""
    j = upper_rank(int(values.size), quantile=quantile, confidence=confidence)
    if j is None:
        return None
    return float(np.partition(values, j - 1)[j - 1])
