"""Sample times on a uniform grid that always contain the plan's phase boundaries."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from planner.core.arguments import positive_scalar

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
