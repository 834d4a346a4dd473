"""Peer 1: CasADi + IPOPT direct multiple shooting, minimising the integral of u1^2 + u2^2.

Transcription: ``N`` equal intervals, controls constant on each, one RK4 step per
interval as the shooting map, the 6 states at every node as decision variables
(6 (N+1) + 2 N unknowns), equality constraints for the start, the goal at rest and the
N continuity defects. For this system one RK4 step is *exact* under a constant input
(the state matrix is nilpotent of index 4, so RK4's fourth-order Taylor polynomial of
the flow is the flow), so the only error of the peer's answer is IPOPT's tolerance.

The NLP is built once with (start, goal, duration) as parameters and reused for every
case; its build time is reported apart from the solve time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

INTERVALS = 100
"""Shooting intervals over the motion (40 ms each over 4 s)."""
GUESS_AMPLITUDE = 0.1
"""Amplitude of the (sin, cos) control initial guess, per s^2: u = 0 with xi2 = 0 along
the guess is a stationary point of the xi3 defect, where IPOPT stalls (case B)."""
IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
}
"""IPOPT defaults otherwise (tol 1e-8, MUMPS, exact Hessian by CasADi's AD)."""


@dataclass(frozen=True)
class ShootingResult:
    """One IPOPT solve.

    Attributes
    ----------
    status : str
        IPOPT's return status (``"Solve_Succeeded"`` on success).
    success : bool
    iterations : int
    seconds : float
        Wall time of the solver call alone, s.
    controls : ndarray, shape (N, 2)
        (u1, u2) per interval, per s^2.
    effort : float
        Integral of u1^2 + u2^2 (exact for piecewise-constant controls).
    peak_input : tuple of two floats
        Largest |u1|, |u2|.
    """

    status: str
    success: bool
    iterations: int
    seconds: float
    controls: FloatArray
    effort: float
    peak_input: tuple[float, float]


def _f(z: Any, u: Any) -> Any:
    return ca.vertcat(z[3], z[4], z[5], u[0], u[1], z[1] * u[0])


class MultipleShooting:
    """The parametric NLP, built once; :meth:`solve` runs IPOPT for one problem."""

    def __init__(self, intervals: int = INTERVALS) -> None:
        t0 = time.perf_counter()
        n = intervals
        z = ca.SX.sym("z", 6)
        u = ca.SX.sym("u", 2)
        h = ca.SX.sym("h")
        k1 = _f(z, u)
        k2 = _f(z + h / 2 * k1, u)
        k3 = _f(z + h / 2 * k2, u)
        k4 = _f(z + h * k3, u)
        step = ca.Function("rk4", [z, u, h], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        Z = ca.MX.sym("Z", 6, n + 1)
        U = ca.MX.sym("U", 2, n)
        P = ca.MX.sym("P", 13)  # start state (6), goal state (6), duration
        dt = P[12] / n
        defects = step.map(n)(Z[:, :n], U, ca.repmat(dt, 1, n)) - Z[:, 1:]
        g = ca.vertcat(Z[:, 0] - P[0:6], Z[:, n] - P[6:12], ca.reshape(defects, -1, 1))
        nlp = {
            "x": ca.vertcat(ca.reshape(Z, -1, 1), ca.reshape(U, -1, 1)),
            "f": ca.sumsqr(U) * dt,
            "g": g,
            "p": P,
        }
        self.intervals = n
        self.solver = ca.nlpsol("shooting", "ipopt", nlp, IPOPT_OPTIONS)
        self.build_seconds = time.perf_counter() - t0

    def initial_guess(
        self, start: FloatArray, goal: FloatArray, *, zero: bool = False
    ) -> FloatArray:
        """States on the straight line start -> goal, controls a small (sin, cos) pair.

        ``zero=True`` gives zero controls instead (the naive guess; it stalls on case B).
        """
        n = self.intervals
        z0 = np.concatenate([start, np.zeros(3)])
        zf = np.concatenate([goal, np.zeros(3)])
        s = np.linspace(0.0, 1.0, n + 1)
        states = z0[:, None] + (zf - z0)[:, None] * s[None, :]
        phase = 2.0 * math.pi * np.arange(n) / n
        controls = (0.0 if zero else GUESS_AMPLITUDE) * np.vstack([np.sin(phase), np.cos(phase)])
        return np.concatenate([states.ravel(order="F"), controls.ravel(order="F")])

    def solve(
        self, start: FloatArray, goal: FloatArray, duration: float, guess: FloatArray
    ) -> ShootingResult:
        """Solve the rest-to-rest problem start -> goal in ``duration`` from ``guess``."""
        n = self.intervals
        params = np.concatenate([start, np.zeros(3), goal, np.zeros(3), [duration]])
        t0 = time.perf_counter()
        sol = self.solver(x0=guess, p=params, lbg=0.0, ubg=0.0)
        seconds = time.perf_counter() - t0
        stats = self.solver.stats()
        x = np.asarray(sol["x"]).ravel()
        controls = x[6 * (n + 1) :].reshape((n, 2))
        h = duration / n
        return ShootingResult(
            status=str(stats["return_status"]),
            success=bool(stats["success"]),
            iterations=int(stats["iter_count"]),
            seconds=seconds,
            controls=controls,
            effort=float(np.sum(controls**2) * h),
            peak_input=(
                float(np.max(np.abs(controls[:, 0]))),
                float(np.max(np.abs(controls[:, 1]))),
            ),
        )
