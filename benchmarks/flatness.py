"""Peer 2: python-control's ``flatsys.point_to_point`` on the chained form.

Flat outputs ``z1 = xi1``, ``z2 = xi3``: ``xi3'' = xi2 u1`` gives ``xi2 = z2'' / z1''``,
so the state and ``u2`` need ``z`` up to the 4th derivative and ``u1`` up to its 2nd.
``flatsys`` needs the flag from (state, input) alone, so the system is extended by two
integrators on u1 (dynamic extension): state ``(xi, xi', u1, u1')``, input
``v = (u1'', u2)``. The map back divides by ``u1 = z1''``; ``u1`` must be non-zero at
both ends (set to :data:`BOUNDARY_U1` with ``u1' = 0``), and at rest ``xi1'(0) = xi1'(T)
= 0`` forces ``integral u1 = 0``: u1 changes sign inside the motion, and where it
vanishes ``xi2 = z2''/z1''`` has a pole unless the polynomial ``z2''`` happens to vanish
at the same instant. :func:`solve` reports that pole (time and ``z2''`` there).

Two variants: ``point_to_point`` with the boundary conditions only (exactly determined
polynomial basis) and with ``integral_cost = u1^2 + u2^2`` (the IPOPT peer's objective)
on a larger basis, collocated on :data:`COST_POINTS` times.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import control.flatsys as fs
import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from benchmarks import resimulation

FloatArray = NDArray[np.float64]

BOUNDARY_U1 = 1.0
"""u1 at start and end, per s^2 (any non-zero value; the flat map divides by it)."""
FLAG = 5
"""Flag length per flat output: z, z', z'', z''', z''''."""
BASIS_PLAIN = 2 * FLAG
"""Polynomial basis size for the boundary-conditions-only variant (exactly determined)."""
BASIS_COST = 2 * FLAG + 4
"""Basis size of the cost variant (4 free coefficients per output for the optimiser)."""
COST_POINTS = 41
"""Collocation times of the cost variant."""
POLE_TOLERANCE = 1e-9
"""|z2''| at a root of z1'' above which xi2 has a pole there."""
GRID = 40_001
"""Points of the grid on which effort and peak input are estimated (no closed form)."""


def _update(_t: float, x: FloatArray, v: FloatArray, _params: Any) -> FloatArray:
    return np.array([x[3], x[4], x[5], x[6], v[1], x[1] * x[6], x[7], v[0]])


def _forward(x: FloatArray, v: FloatArray, _params: Any = None) -> list[FloatArray]:
    _xi1, xi2, _xi3, d1, d2, d3, w, wd = x
    z1 = np.array([x[0], d1, w, wd, v[0]])
    z2 = np.array([x[2], d3, xi2 * w, d2 * w + xi2 * wd, v[1] * w + 2 * d2 * wd + xi2 * v[0]])
    return [z1, z2]


def _reverse(zflag: list[FloatArray], _params: Any = None) -> tuple[FloatArray, FloatArray]:
    z1, z2 = zflag
    w, wd, v0 = z1[2], z1[3], z1[4]
    xi2 = z2[2] / w
    d2 = (z2[3] - xi2 * wd) / w
    u2 = (z2[4] - 2 * d2 * wd - xi2 * v0) / w
    return np.array([z1[0], xi2, z2[0], z1[1], d2, z2[1], w, wd]), np.array([v0, u2])


def extended_system() -> fs.FlatSystem:
    """The dynamically extended chained form as a ``flatsys.FlatSystem``."""
    return fs.FlatSystem(_forward, _reverse, _update, None, inputs=2, outputs=None, states=8)


@dataclass(frozen=True)
class FlatResult:
    """One ``point_to_point`` attempt and the re-simulation of its inputs."""

    variant: str
    success: bool
    reason: str
    seconds: float
    solve_seconds: list[float]
    warnings: list[str]
    pole_times: list[float]
    pole_z2dd: list[float]
    resim: resimulation.Resimulation | None
    effort_grid: float
    peak_input_grid: tuple[float, float]

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for JSON."""
        d = dict(self.__dict__)
        d["resim"] = None if self.resim is None else dict(self.resim.__dict__)
        return d


class _Flag:
    """Flat outputs of a PolyFamily trajectory as numpy polynomials in t (exact)."""

    def __init__(self, traj: Any, duration: float) -> None:
        self.z = [
            Polynomial(
                np.asarray(traj.coeffs[i], dtype=float), domain=[0.0, duration], window=[0.0, 1.0]
            )
            for i in range(2)
        ]
        self.d = [[p.deriv(k) if k else p for k in range(FLAG)] for p in self.z]

    def inputs(self, t: float) -> tuple[float, float]:
        """(u1, u2) at t, per s^2 (u2 by the flat map; inf at a pole)."""
        z1 = [float(p(t)) for p in self.d[0]]
        z2 = [float(p(t)) for p in self.d[1]]
        with np.errstate(all="ignore"):
            _, v = _reverse([np.array(z1), np.array(z2)])
        return z1[2], float(v[1])

    def inputs_on(self, t: FloatArray) -> FloatArray:
        """(u1, u2) at every time of ``t``, shape (N, 2) (non-finite at a pole)."""
        z1 = np.array([p(t) for p in self.d[0]])
        z2 = np.array([p(t) for p in self.d[1]])
        with np.errstate(all="ignore"):
            _, v = _reverse([z1, z2])
        return np.stack([z1[2], v[1]], axis=1)

    def poles(self, duration: float) -> tuple[list[float], list[float]]:
        """Roots of u1 = z1'' inside (0, T) where z2'' does not vanish."""
        roots = self.d[0][2].roots()
        times, values = [], []
        for r in roots:
            if abs(r.imag) < 1e-9 * duration and 0.0 < r.real < duration:
                z2dd = float(self.d[1][2](r.real))
                if abs(z2dd) > POLE_TOLERANCE:
                    times.append(float(r.real))
                    values.append(z2dd)
        return times, values


def solve(
    start: FloatArray,
    goal: FloatArray,
    duration: float,
    *,
    cost: bool,
    max_nfev: int,
    max_seconds: float,
    repeats: int = 1,
) -> FlatResult:
    """Plan start -> goal at rest with ``point_to_point`` and re-simulate its inputs.

    ``point_to_point`` is timed ``repeats`` more times after the analysed call (the
    first call is the warm-up); the re-simulation runs once, within the budget.
    """
    variant = "point_to_point + integral_cost u1^2+u2^2" if cost else "point_to_point"
    system = extended_system()
    x0 = np.concatenate([start, np.zeros(3), [BOUNDARY_U1, 0.0]])
    xf = np.concatenate([goal, np.zeros(3), [BOUNDARY_U1, 0.0]])
    basis = fs.PolyFamily(BASIS_COST if cost else BASIS_PLAIN, duration)
    kwargs: dict[str, Any] = {"basis": basis}
    timepts: float | FloatArray = duration
    if cost:
        timepts = np.linspace(0.0, duration, COST_POINTS)
        kwargs["integral_cost"] = lambda x, v: x[6] ** 2 + v[1] ** 2
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            traj = fs.point_to_point(system, timepts, x0, np.zeros(2), xf, np.zeros(2), **kwargs)
        except Exception as exc:  # a peer failure is a result, not a crash
            seconds = time.perf_counter() - t0
            return FlatResult(
                variant,
                False,
                f"point_to_point raised {type(exc).__name__}: {exc}",
                seconds,
                [seconds],
                [str(w.message) for w in caught],
                [],
                [],
                None,
                math.inf,
                (math.inf, math.inf),
            )
    seconds = time.perf_counter() - t0
    timings = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(repeats):
            t1 = time.perf_counter()
            fs.point_to_point(system, timepts, x0, np.zeros(2), xf, np.zeros(2), **kwargs)
            timings.append(time.perf_counter() - t1)
    messages = [" ".join(str(w.message).split()) for w in caught]
    flag = _Flag(traj, duration)
    poles, z2dd = flag.poles(duration)
    grid = np.linspace(0.0, duration, GRID)
    u = flag.inputs_on(grid)
    finite = np.isfinite(u).all(axis=1)
    effort = float(np.trapezoid(np.sum(u[finite] ** 2, axis=1), grid[finite]))
    peak = (float(np.max(np.abs(u[finite, 0]))), float(np.max(np.abs(u[finite, 1]))))
    resim = resimulation.continuous(
        start, goal, duration, flag.inputs, max_nfev=max_nfev, max_seconds=max_seconds
    )
    reasons = []
    if poles:
        reasons.append(
            "u1 = z1'' crosses zero inside the motion (rest-to-rest forces integral u1 = 0) "
            "where z2'' != 0, so xi2 = z2''/z1'' and u2 are unbounded at t = "
            + ", ".join(f"{t:.4g} s" for t in poles)
        )
    if not resim.success:
        reasons.append(f"re-simulation failed: {resim.message}")
    elif resim.final_error > 1e-6 * max(1.0, float(np.max(np.abs(goal - start)))):
        reasons.append(f"re-simulated final error {resim.final_error:.3g}")
    if messages:
        reasons.append("warnings: " + "; ".join(messages))
    ok = not poles and resim.success and not reasons
    return FlatResult(
        variant,
        ok,
        " | ".join(reasons) if reasons else "ok",
        seconds,
        timings or [seconds],
        messages,
        poles,
        z2dd,
        resim,
        effort,
        peak,
    )
