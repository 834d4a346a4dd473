"""Sample times on a uniform grid that always contain the plan's phase boundaries."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.core.arguments import positive_scalar

if TYPE_CHECKING:
    from planner.core.motion import ChainedMotion

__all__ = ["BOUNDARY_MERGE", "grid_with_boundaries", "sample_count", "sample_times"]

BOUNDARY_MERGE = 1e-9
"""Grid points closer than this fraction of the grid step to a boundary are replaced by
the boundary itself, so rounding in k/rate never yields two near-identical samples."""


def sample_count(duration: float, rate: float) -> int:
    """Number of grid points k/rate in [0, duration], before boundaries are added."""
    return math.floor(duration * rate * (1.0 + 1e-15)) + 1


def sample_times(
    duration: float, rate: float, boundaries: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Sorted sample times: the grid ``k / rate`` plus every boundary.

    Parameters
    ----------
    duration : float
        Plan length, s.
    rate : float
        Samples per second, Hz (> 0).
    boundaries : ndarray, shape (M,)
        Times that must appear exactly, s (phase boundaries, 0 and ``duration``).

    Returns
    -------
    ndarray, shape (N,)
        Strictly increasing, first 0.0 and last exactly ``duration``.
    """
    rate = positive_scalar(rate, "sample_rate")
    step = 1.0 / rate
    k = np.arange(sample_count(duration, rate) + 1, dtype=np.float64)
    grid = k / rate
    grid = grid[grid <= duration]
    exact = np.unique(np.concatenate([boundaries, [0.0, duration]]))
    if grid.size:
        nearest = np.abs(grid[:, None] - exact[None, :]).min(axis=1)
        grid = grid[nearest > BOUNDARY_MERGE * step]
    times: NDArray[np.float64] = np.unique(np.concatenate([grid, exact]))
    return times


def grid_with_boundaries(
    motion: ChainedMotion, n: int, extra: ArrayLike | None = None
) -> NDArray[np.float64]:
    """``n`` evenly spaced times over [0, duration], every boundary, and ``extra``; sorted.

    The checks' grid: ``np.linspace(0, duration, n)`` united with ``motion.boundaries``
    (where the inputs may jump) and with the times ``extra`` (s) if given, each time
    once.

    Parameters
    ----------
    motion : ChainedMotion
        Supplies ``duration`` and ``boundaries``, s.
    n : int
        Points of the uniform grid (>= 2), 0 and ``duration`` included.
    extra : array_like, shape (M,), optional
        More times that must appear, s.

    Returns
    -------
    ndarray, shape (K,)
        Strictly increasing, s.
    """
    grid = np.union1d(np.linspace(0.0, motion.duration, n), motion.boundaries)
    if extra is None:
        return grid
    return np.union1d(grid, np.asarray(extra, dtype=np.float64))
