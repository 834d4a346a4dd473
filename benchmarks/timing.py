"""Repeated wall-clock measurements and their robust summaries (median, IQR, min, max)."""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class Summary:
    """Order statistics of repeated measurements (seconds, or any unit).

    Attributes
    ----------
    median, q1, q3, min, max : float
        ``q1``/``q3`` are the quartiles (inclusive method), so ``q3 - q1`` is the IQR.
    n : int
        Number of measurements.
    """

    median: float
    q1: float
    q3: float
    min: float
    max: float
    n: int

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for JSON."""
        return asdict(self)


def summarize(values: Sequence[float]) -> Summary:
    """Median, quartiles and range of ``values`` (at least one)."""
    xs = sorted(float(v) for v in values)
    if len(xs) == 1:
        q1 = q3 = xs[0]
    else:
        q1, _, q3 = statistics.quantiles(xs, n=4, method="inclusive")
    return Summary(statistics.median(xs), q1, q3, xs[0], xs[-1], len(xs))


def percentile(sorted_values: Sequence[float], p: float) -> float:
    """The ``p``-th percentile (0..100) of already sorted values, nearest-rank method."""
    if not sorted_values:
        return float("nan")
    k = max(0, min(len(sorted_values) - 1, int(-(-p * len(sorted_values) // 100)) - 1))
    return float(sorted_values[k])


def time_batch(fn: Callable[[], object], inner: int) -> float:
    """Seconds per call of ``fn``, averaged over ``inner`` back-to-back calls.

    The garbage collector is paused during the batch (as :mod:`timeit` does) so a
    collection triggered by earlier work does not land in one batch at random.
    """
    gc.collect()
    enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        return (time.perf_counter() - t0) / inner
    finally:
        if enabled:
            gc.enable()


def time_once(fn: Callable[[], object]) -> tuple[float, object]:
    """Seconds taken by one call of ``fn`` and its return value."""
    t0 = time.perf_counter()
    value = fn()
    return time.perf_counter() - t0, value


def inner_count(fn: Callable[[], object], target: float, cap: int = 10_000) -> int:
    """Calls per batch so that one batch lasts about ``target`` seconds (>= 1)."""
    per_call, _ = time_once(fn)
    per_call = max(per_call, 1e-7)
    return max(1, min(cap, int(target / per_call)))
