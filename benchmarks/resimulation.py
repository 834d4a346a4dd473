"""Re-simulate a peer's inputs with the same DOP853 settings holoplan validates with."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from planner.core.simulate import DEFAULT_ATOL, DEFAULT_RTOL

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Resimulation:
    """Outcome of integrating the chained form under a peer's inputs.

    Attributes
    ----------
    success : bool
    message : str
    final_error : float
        Max-norm of the simulated final (xi, xi') minus (goal, 0); inf on failure.
    t_reached : float
        Time the integration got to, s.
    nfev : int
    seconds : float
        Wall time of the re-simulation.
    """

    success: bool
    message: str
    final_error: float
    t_reached: float
    nfev: int
    seconds: float


class _BudgetExceededError(Exception):
    """Raised inside the right-hand side when the evaluation or time budget is spent."""


def _rhs(z: FloatArray, u1: float, u2: float) -> FloatArray:
    return np.array([z[3], z[4], z[5], u1, u2, z[1] * u1])


def piecewise_constant(
    start: FloatArray, goal: FloatArray, duration: float, controls: FloatArray
) -> Resimulation:
    """Integrate under controls constant on ``len(controls)`` equal intervals.

    DOP853 is restarted at every interval (the inputs jump there), rtol = atol = 1e-12.

    Parameters
    ----------
    start, goal : ndarray, shape (3,)
    duration : float
        s.
    controls : ndarray, shape (N, 2)
        (u1, u2) on each interval, per s^2.
    """
    t0 = time.perf_counter()
    n = controls.shape[0]
    edges = np.linspace(0.0, duration, n + 1)
    z = np.concatenate([start, np.zeros(3)])
    nfev = 0
    for k in range(n):
        u1, u2 = float(controls[k, 0]), float(controls[k, 1])
        sol = solve_ivp(
            lambda _t, y, u1=u1, u2=u2: _rhs(y, u1, u2),
            (edges[k], edges[k + 1]),
            z,
            method="DOP853",
            rtol=DEFAULT_RTOL,
            atol=DEFAULT_ATOL,
        )
        nfev += int(sol.nfev)
        if sol.status != 0:
            return Resimulation(
                False, str(sol.message), math.inf, float(sol.t[-1]), nfev, time.perf_counter() - t0
            )
        z = sol.y[:, -1]
    error = float(np.max(np.abs(z - np.concatenate([goal, np.zeros(3)]))))
    return Resimulation(True, "ok", error, duration, nfev, time.perf_counter() - t0)


def continuous(
    start: FloatArray,
    goal: FloatArray,
    duration: float,
    inputs: Callable[[float], tuple[float, float]],
    *,
    max_nfev: int,
    max_seconds: float,
) -> Resimulation:
    """Integrate under inputs given as a function of time, within an evaluation budget.

    Parameters
    ----------
    inputs : callable
        ``t -> (u1, u2)``, per s^2.
    max_nfev, max_seconds : int, float
        Budget; when spent (or an input is not finite) the result reports failure.
    """
    t0 = time.perf_counter()
    calls = [0]
    reached = [0.0]

    def rhs(t: float, z: FloatArray) -> FloatArray:
        calls[0] += 1
        reached[0] = max(reached[0], float(t))
        if calls[0] > max_nfev or time.perf_counter() - t0 > max_seconds:
            raise _BudgetExceededError
        u1, u2 = inputs(t)
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise FloatingPointError(f"input not finite at t = {t!r} s")
        return _rhs(z, u1, u2)

    z0 = np.concatenate([start, np.zeros(3)])
    try:
        with np.errstate(all="ignore"):
            sol = solve_ivp(
                rhs, (0.0, duration), z0, method="DOP853", rtol=DEFAULT_RTOL, atol=DEFAULT_ATOL
            )
    except _BudgetExceededError:
        return Resimulation(
            False,
            f"budget spent ({min(calls[0], max_nfev)} evaluations, "
            f"{time.perf_counter() - t0:.1f} s) at t = {reached[0]:.6g} s",
            math.inf,
            reached[0],
            calls[0],
            time.perf_counter() - t0,
        )
    except FloatingPointError as exc:
        return Resimulation(
            False, str(exc), math.inf, reached[0], calls[0], time.perf_counter() - t0
        )
    seconds = time.perf_counter() - t0
    if sol.status != 0:
        return Resimulation(
            False,
            f"{sol.message} (t = {sol.t[-1]:.9g} s)",
            math.inf,
            float(sol.t[-1]),
            int(sol.nfev),
            seconds,
        )
    z = sol.y[:, -1]
    error = float(np.max(np.abs(z - np.concatenate([goal, np.zeros(3)]))))
    if not math.isfinite(error):
        return Resimulation(
            False, "final state not finite", math.inf, duration, int(sol.nfev), seconds
        )
    return Resimulation(True, "ok", error, duration, int(sol.nfev), seconds)
