"""Actuator and speed limits, and the shortest duration that meets them, in closed form.

Every plan here is a fixed path traversed in time ``T``: with the same start, goal and
parameters, the plan of duration ``T`` is the plan of duration ``T0`` run at ``T0 / T``
times the speed (the holonomy amplitudes depend on the displacements only, and
``omega`` scales with ``1/T``). Under that time scaling

* positions along the path are unchanged;
* velocities (joint speeds) scale with ``T0 / T``;
* accelerations, the chained inputs ``u`` and, since the arm has no gravity and its
  bias forces are quadratic in ``q'``, the torques ``tau = M q'' + c`` scale with
  ``(T0 / T)^2``.

So a bound ``|f| <= f_max`` on a quantity with peak ``p`` at ``T0`` and exponent ``k``
(1 or 2) holds exactly when ``T >= T0 * (p / f_max)^(1/k)``, and the shortest duration
meeting every bound is the largest of these (:attr:`LimitReport.shortest_duration`);
callers re-plan at that duration and check (:func:`chained_limits`, :func:`arm_limits`).

Headroom: with a fraction ``h`` the inputs and torques are held to ``(1 - h) * limit``
instead (:attr:`Bound.allowed`), so a tracking controller has ``h * limit`` left before
the drive saturates; by the same scaling the shortest duration grows by
``(1 - h)^(-1/2)`` where a torque or input binds. ``h = 0`` is the plain limit, exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from planner.arm.arm_plan import ArmPlan
from planner.core.arguments import positive_scalar
from planner.core.motion import ChainedMotion
from planner.core.sampling import grid_with_boundaries
from planner.errors import InvalidInputError

__all__ = [
    "DURATION_SLACK",
    "PEAK_GRID",
    "Bound",
    "ChainedLike",
    "LimitReport",
    "arm_limits",
    "chained_limits",
    "headroom_fraction",
]

FloatArray = NDArray[np.float64]

DURATION_SLACK = 1e-12
"""Relative margin added to the closed-form shortest duration, so the peaks of the plan
re-planned at it are at or below the bounds despite rounding (not 1 ulp above)."""
PEAK_GRID = 2048
"""Intervals of the grid on which an arm plan's peaks are located before refinement."""


ChainedLike = ChainedMotion
"""Former name of :class:`planner.core.motion.ChainedMotion` here (kept importable)."""


@dataclass(frozen=True)
class Bound:
    """One bound ``|quantity| <= limit`` against a plan.

    Attributes
    ----------
    name : str
        ``"u1"``, ``"u2"``, ``"tau1"``, ``"tau2"``, ``"q1_dot"``, ``"q2_dot"`` or ``"q3_dot"``.
    limit : float
        The bound, in the quantity's units (per s^2, N m, rad/s).
    peak : float
        Largest |quantity| over the plan, same units.
    peak_time : float
        Where it occurs, s.
    exponent : int
        2 for inputs and torques, 1 for speeds: how the peak scales with 1/T.
    headroom : float
        Fraction ``h`` in [0, 1) of the limit kept free for feedback: the plan must stay
        within :attr:`allowed`, ``(1 - h) * limit`` (0 for speeds).
    """

    name: str
    limit: float
    peak: float
    peak_time: float
    exponent: int
    headroom: float = 0.0

    @property
    def allowed(self) -> float:
        """``(1 - headroom) * limit``: what the plan may use, same units (``limit`` when
        ``headroom`` is 0, exactly)."""
        return float((1.0 - self.headroom) * self.limit)

    @property
    def satisfied(self) -> bool:
        """``peak <= allowed``."""
        return self.peak <= self.allowed

    @property
    def utilization(self) -> float:
        """``peak / allowed``: 1 is on the bound (less the headroom), above 1 violates it;
        ``inf`` where a tiny limit leaves no room at all. Divided by ``limit``, then by
        ``1 - headroom``, so that a subnormal limit whose ``allowed`` underflows to 0 does
        not divide by zero (0 for no peak)."""
        if self.peak == 0.0:
            return 0.0
        return float(self.peak / self.limit / (1.0 - self.headroom))

    def shortest(self, duration: float) -> float:
        """Shortest duration, s, at which this bound holds (plan evaluated at ``duration``).

        ``duration * utilization^(1/exponent)``, times ``1 + DURATION_SLACK``.
        """
        return float(duration * self.utilization ** (1.0 / self.exponent)) * (1 + DURATION_SLACK)


@dataclass(frozen=True)
class LimitReport:
    """Every bound against one plan, and the shortest duration meeting them all.

    Attributes
    ----------
    duration : float
        The plan's duration, s.
    bounds : tuple of Bound
    """

    duration: float
    bounds: tuple[Bound, ...]

    @property
    def satisfied(self) -> bool:
        """Every bound holds."""
        return all(b.satisfied for b in self.bounds)

    @property
    def shortest_duration(self) -> float:
        """Shortest duration meeting every bound, s (0 if nothing moves)."""
        return max((b.shortest(self.duration) for b in self.bounds), default=0.0)

    @property
    def binding(self) -> str | None:
        """Name of the bound that sets :attr:`shortest_duration` (None without bounds)."""
        if not self.bounds:
            return None
        return max(self.bounds, key=lambda b: b.shortest(self.duration)).name


def _limits(values: Sequence[float | None], names: Sequence[str]) -> list[tuple[str, float]]:
    return [
        (name, positive_scalar(v, f"limits.{name}_max"))
        for name, v in zip(names, values, strict=True)
        if v is not None
    ]


def headroom_fraction(value: object) -> float:
    """``value`` as a headroom fraction in [0, 1).

    Raises
    ------
    InvalidInputError
        Not a real number in [0, 1); ``argument`` ``"limits.headroom"``.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidInputError(
            f"headroom must be a number in [0, 1), got {value!r}", argument="limits.headroom"
        )
    number = float(value)
    if not 0.0 <= number < 1.0:  # NaN fails too
        raise InvalidInputError(
            f"headroom must be a fraction in [0, 1) of each limit, got {value!r}",
            argument="limits.headroom",
        )
    return number


def chained_limits(
    plan: ChainedMotion, u_max: Sequence[float | None], *, headroom: float = 0.0
) -> LimitReport:
    """Bounds on |u1|, |u2| (per s^2; None = unbounded) against a chained plan.

    Peaks are the plan's exact ``peak_input``; ``peak_time`` is the grid time (of
    :data:`PEAK_GRID` intervals) with the largest sample, within T / 4096 of the peak.
    ``headroom`` (in [0, 1)): the plan must stay within ``(1 - headroom) * u_max``.
    """
    headroom = headroom_fraction(headroom)
    named = _limits(u_max, ("u1", "u2"))
    if not named:
        return LimitReport(plan.duration, ())
    grid = grid_with_boundaries(plan, PEAK_GRID + 1)
    u = np.abs(plan.evaluate(grid).u)
    peaks = plan.peak_input
    bounds = []
    for name, limit in named:
        i = int(name[1]) - 1
        where = float(grid[np.argmax(u[:, i])])
        bounds.append(Bound(name, limit, float(peaks[i]), where, 2, headroom))
    return LimitReport(plan.duration, tuple(bounds))


def _grid(plan: ArmPlan) -> FloatArray:
    """Uniform grid plus every boundary and the left limit just before it, s."""
    left = np.nextafter(plan.chained.boundaries[1:], -np.inf)
    return grid_with_boundaries(plan.chained, PEAK_GRID + 1, left)


def _sup(
    value: Callable[[float], float], grid: FloatArray, samples: FloatArray, edges: FloatArray
) -> tuple[float, float]:
    """(sup, where) of a function known at ``samples`` on ``grid``, refined between nodes.

    The refinement stays within one segment (the quantity may jump at ``edges``).
    """
    k = int(np.argmax(samples))
    best, where = float(samples[k]), float(grid[k])
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, grid.size - 1)])
    inner = edges[(edges > lo) & (edges < hi)]
    for a, b in ((lo, float(inner[0])), (float(inner[0]), hi)) if inner.size else ((lo, hi),):
        if b - a <= 0.0:
            continue
        found = minimize_scalar(
            lambda t: -value(t), bounds=(a, b), method="bounded", options={"xatol": 1e-10}
        )
        if -float(found.fun) > best:
            best, where = -float(found.fun), float(found.x)
    return best, where


def arm_limits(
    plan: ArmPlan,
    tau_max: Sequence[float | None] = (None, None),
    speed_max: Sequence[float | None] = (None, None, None),
    *,
    headroom: float = 0.0,
) -> LimitReport:
    """Bounds on |tau1|, |tau2| (N m) and |q1'|, |q2'|, |q3'| (rad/s) against an arm plan.

    Peaks are found on a grid of :data:`PEAK_GRID` intervals (plus every boundary and
    its left limit, where torques may jump) and refined by a bounded scalar search
    around the largest sample, so they are the true suprema to about 1e-10 relative.
    ``headroom`` (in [0, 1)): the planned torques must stay within
    ``(1 - headroom) * tau_max``, leaving the rest to feedback; speed bounds keep their
    full value (feedback adds torque, the drive saturates in torque).
    """
    headroom = headroom_fraction(headroom)
    named = _limits(tau_max, ("tau1", "tau2")) + _limits(speed_max, ("q1_dot", "q2_dot", "q3_dot"))
    if not named:
        return LimitReport(plan.duration, ())
    grid = _grid(plan)
    traj = plan.evaluate(grid)
    edges = plan.chained.boundaries
    bounds = []
    for name, limit in named:
        if name.startswith("tau"):
            i, exponent = int(name[3]) - 1, 2

            def value(t: float, i: int = i) -> float:
                return abs(float(plan.evaluate(t).tau[0, i]))

            samples = np.abs(traj.tau[:, i])
        else:
            i, exponent = int(name[1]) - 1, 1

            def value(t: float, i: int = i) -> float:
                return abs(float(plan.evaluate(t).q_dot[0, i]))

            samples = np.abs(traj.q_dot[:, i])
        peak, where = _sup(value, grid, samples, edges)
        reserve = headroom if name.startswith("tau") else 0.0
        bounds.append(Bound(name, limit, peak, where, exponent, reserve))
    return LimitReport(plan.duration, tuple(bounds))
