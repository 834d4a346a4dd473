"""Shared fixtures: an integrator written independently of planner.core.simulate."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pytest
from scipy.integrate import solve_ivp

Piece = tuple[float, Sequence[float], Sequence[float]]
"""(length in s, sin coefficients of (u1, u2), cos coefficients of (u1, u2))."""


def integrate_pieces(z0: Sequence[float], pieces: Sequence[Piece], omega: float) -> np.ndarray:
    """Integrate xi'' = (u1, u2, xi2 u1) piece by piece with DOP853 at 1e-13; final z."""
    z = np.asarray(z0, dtype=float)
    for length, a, b in pieces:

        def rhs(t: float, y: np.ndarray, a: Sequence[float] = a, b: Sequence[float] = b):
            u1 = a[0] * np.sin(omega * t) + b[0] * np.cos(omega * t)
            u2 = a[1] * np.sin(omega * t) + b[1] * np.cos(omega * t)
            return [y[3], y[4], y[5], u1, u2, y[1] * u1]

        sol = solve_ivp(rhs, (0.0, length), z, method="DOP853", rtol=1e-13, atol=1e-13)
        assert sol.success
        z = sol.y[:, -1]
    return z


@pytest.fixture(scope="session")
def integrate() -> Callable[[Sequence[float], Sequence[Piece], float], np.ndarray]:
    return integrate_pieces
