"""Sampled trajectories: times with the states and inputs at those times."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidInputError, TimeOutOfRangeError

__all__ = [
    "Trajectory",
    "evaluation_times",
    "with_end",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """States and inputs of the chained form at N times.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Times, s.
    xi, xi_dot : ndarray, shape (N, 3)
        Positions and velocities.
    u : ndarray, shape (N, 2)
        Inputs (u1, u2), per s^2.
    """

    t: FloatArray
    xi: FloatArray
    xi_dot: FloatArray
    u: FloatArray

    @property
    def state(self) -> FloatArray:
        """(xi, xi') stacked, shape (N, 6)."""
        return np.concatenate([self.xi, self.xi_dot], axis=1)


def evaluation_times(t: ArrayLike, duration: float) -> FloatArray:
    """``t`` as a 1-D float array within [0, duration], or an error naming ``t``."""
    try:
        times = np.atleast_1d(np.asarray(t, dtype=np.float64))
    except (TypeError, ValueError):
        raise InvalidInputError(
            "t must be a number or a 1-D array of numbers", argument="t"
        ) from None
    if times.ndim != 1:
        raise InvalidInputError(f"t must be 1-D; got shape {times.shape}", argument="t")
    if not np.all(np.isfinite(times)):
        raise InvalidInputError("t must be finite", argument="t")
    if times.size and (times.min() < 0.0 or times.max() > duration):
        raise TimeOutOfRangeError(
            f"t must lie in [0, {duration}]; got [{times.min()}, {times.max()}]", argument="t"
        )
    return times


def with_end(times: FloatArray, t_end: float) -> FloatArray:
    """``times`` (sorted, <= t_end) with ``t_end`` appended unless it is already last.

    Integrators restart each segment from the state at the last output time, so the
    segment's end must always be one of them.
    """
    if times.size and times[-1] == t_end:
        return times
    return np.append(times, t_end)
