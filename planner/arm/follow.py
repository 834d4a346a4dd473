"""Whether the arm can follow a chained plan: the followability check, compiled.

:meth:`planner.arm.arm_plan.ArmPlan.check_followable` asks two things of a motion: that
joint 3 stays within reach on the fine grid of the q1 track
(:data:`~planner.arm.arm_plan.Q1_TRACK_SAMPLES` times plus the boundaries), and that, on
the check's coarser grid, every pose is within reach and the arm regular
(``|sin q2| >=`` :data:`~planner.arm.manipulator.SINGULAR_MARGIN`). Done by
``ArmPlan.evaluate`` it builds the whole vectorised pipeline (the q1 track's inverse
kinematics, joint rates, inverse dynamics) only to throw it away: a candidate search
checks hundreds of plans it never samples.

:func:`follow_failure` runs the same checks in one compiled scan over both grids, on the
planner's own kernels (:func:`planner.core.compiled.plan_state_terms` for the chained
state, :func:`planner.arm.transform.task_state_terms`, :func:`planner.arm.manipulator.
wrist_terms`, :func:`~planner.arm.kinematics.unreachable` and
:func:`~planner.arm.kinematics.elbow_terms`) and finds the same failure: the first time
out of reach on the coarse grid, else the first on the fine one, else the time of the
smallest ``|sin q2|`` when it is below the margin (``start_q`` at t = 0, as
``evaluate``). The grids are those of :func:`planner.core.sampling.grid_with_boundaries`.
The same scan also gives the q1 track itself (:func:`track_angles`): inverse kinematics
on the track's grid. ``math`` and numpy may differ in the last bit of ``atan2`` and
``hypot``, so a pose within rounding of the annulus's edge could be judged differently;
``tests/planner/arm/test_follow.py`` checks that both agree on random plans.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.arm.charts import rotation_terms
from planner.arm.kinematics import elbow_terms, reach, unreachable, wrist_terms
from planner.arm.manipulator import SINGULAR_MARGIN, ArmConstants
from planner.arm.transform import _cos_squared, task_state_terms
from planner.core import compiled
from planner.core.compiled import jit, jitable, plan_state_terms, plan_tables
from planner.core.plan import ChainedPlan

__all__ = ["FOLLOWS", "SINGULAR", "UNREACHABLE", "follow_failure", "track_angles"]

FloatArray = NDArray[np.float64]

FOLLOWS, UNREACHABLE, SINGULAR = 0, 1, 2
"""Outcomes of :func:`follow_failure`."""

for _kernel in (
    rotation_terms,
    task_state_terms,
    _cos_squared,
    reach,
    unreachable,
    wrist_terms,
    elbow_terms,
):
    jitable(_kernel)


@jit
def _scan(
    starts: FloatArray,
    coefficients: FloatArray,
    states: FloatArray,
    omega: float,
    duration: float,
    arm: Any,
    sign: float,
    rotation: tuple[float, float, float],
    start_q2: float,
    offset_q2: float,
    coarse: FloatArray,
    fine: FloatArray,
    q1: FloatArray,
) -> tuple[int, float, float]:  # pragma: no cover - compiled; tested against evaluate
    """``(outcome, t, detail)``: the first failure (``detail`` r, m, or sin q2), or FOLLOWS.

    Grid 0 is the check's (the sorted times ``coarse``): reachability and the smallest
    margin; grid 1 the q1 track's (the sorted times ``fine``): reachability, in the
    order ``evaluate`` checks, and q1 by inverse kinematics into ``q1`` if it has the
    length of ``fine`` (pass an empty one otherwise).
    """
    phi, c, s = rotation
    want_q1 = q1.size == fine.size
    best_margin = math.inf
    best_t = 0.0
    for grid in range(2):
        times = coarse if grid == 0 else fine
        first_t = math.inf
        first_r = 0.0
        for j in range(times.size):
            t = times[j]
            xi, xi_dot, _ = plan_state_terms(starts, coefficients, states, omega, duration, t)
            x, y, theta, _, _, _ = task_state_terms(math, arm.k, xi, xi_dot)
            if phi != 0.0:  # planner.arm.charts.from_chart
                x, y = rotation_terms(c, s, x, y)
                theta = theta + phi
            px, py, r = wrist_terms(math, arm, x, y, theta)
            if unreachable(arm, r):
                first_t = t
                first_r = r
                break  # sorted: the first failure
            if grid == 0:
                if t == 0.0:
                    margin = abs(math.sin(start_q2))
                else:
                    _, q2, _ = elbow_terms(math, arm, sign, px, py, r, theta)
                    margin = abs(math.sin(q2 + offset_q2))
                if margin < best_margin or (margin == best_margin and t < best_t):
                    best_margin = margin
                    best_t = t
            elif want_q1:
                q1[j] = elbow_terms(math, arm, sign, px, py, r, theta)[0]
        if first_t < math.inf:
            return UNREACHABLE, first_t, first_r
    if best_margin < SINGULAR_MARGIN:
        return SINGULAR, best_t, best_margin
    return FOLLOWS, 0.0, 0.0


_NONE = np.empty(0)


def follow_failure(
    chained: ChainedPlan,
    arm: ArmConstants,
    sign: float,
    chart_rotation: float,
    start_q2: float,
    offset_q2: float,
    coarse: FloatArray,
    fine: FloatArray,
    q1: FloatArray | None = None,
) -> tuple[int, float, float]:
    """The first reason the arm cannot follow ``chained`` (a plan with segments).

    Parameters
    ----------
    chained : ChainedPlan
        The motion in chained coordinates of the chart rotated by ``chart_rotation`` (rad).
    arm : ArmConstants
    sign : float
        :func:`~planner.arm.manipulator.elbow_sign` of the motion's branch.
    start_q2, offset_q2 : float
        ``q2`` at the start and the motion's 2 pi offset of ``q2``, rad.
    coarse : ndarray, shape (N,)
        The check's times (s, sorted, within the plan): reach and |sin q2| there.
    fine : ndarray, shape (M,)
        The q1 track's times (s, sorted; may be empty): reach there.
    q1 : ndarray, shape (M,), optional
        Filled with q1 (rad) by inverse kinematics at ``fine``'s times up to the first
        one out of reach.

    Returns
    -------
    (outcome, t, detail)
        :data:`FOLLOWS`; :data:`UNREACHABLE` at ``t`` (s) with joint 3 ``detail`` m from
        the base; or :data:`SINGULAR` at ``t`` with ``|sin q2| = detail``.
    """
    phi = float(chart_rotation)
    outcome, t, detail = _scan(
        *plan_tables(chained),
        arm,
        float(sign),
        (phi, math.cos(phi), math.sin(phi)),
        float(start_q2),
        float(offset_q2),
        np.array(coarse, dtype=np.float64),  # C, writable: one signature
        np.array(fine, dtype=np.float64),
        _NONE if q1 is None else q1,
    )
    return int(outcome), float(t), float(detail)


def track_angles(
    chained: ChainedPlan, arm: ArmConstants, sign: float, chart_rotation: float, t: FloatArray
) -> tuple[FloatArray, int, float]:
    """q1 (rad, (-pi, pi], shape (N,)) at the sorted times ``t`` (s) of a plan with
    segments, by inverse kinematics on the branch ``sign``: ``(q1, -1, 0)``, or with
    the first index out of reach and joint 3's distance from the base there (m).
    ``math`` and numpy may differ in q1's last bit; the q1 track only picks 2 pi
    branches.
    """
    times = np.array(t, dtype=np.float64)
    q1 = np.empty(times.size)
    outcome, at, r = follow_failure(chained, arm, sign, chart_rotation, 0.0, 0.0, _NONE, times, q1)
    if outcome == UNREACHABLE:
        return q1, int(np.searchsorted(times, at)), r
    return q1, -1, 0.0


def _warm_up() -> None:
    """:func:`_scan` on a short plan of the default arm, both ways."""
    from planner.arm.manipulator import Arm
    from planner.core.plan import plan

    tiny = plan([0.0, 0.0, 0.0], [0.01, 0.0, 0.0], 1.0)
    grid = np.array([0.0, 1.0])
    follow_failure(tiny, Arm().constants, -1.0, 0.0, -1.0, 0.0, grid, grid)
    track_angles(tiny, Arm().constants, -1.0, 0.0, grid)


compiled.register_warm_up("planner.arm.follow", _warm_up)
