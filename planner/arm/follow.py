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
wrist_terms`, :func:`~planner.arm.manipulator.unreachable` and
:func:`~planner.arm.manipulator.elbow_terms`) and finds the same failure: the first time
out of reach on the coarse grid, else the first on the fine one, else the time of the
smallest ``|sin q2|`` when it is below the margin (``start_q`` at t = 0, as
``evaluate``). The grids are those of :func:`planner.core.sampling.grid_with_boundaries`
(``linspace`` points ``i * (duration / (n - 1))``, the last one ``duration``, and every
boundary), scanned without building them. ``math`` and numpy may differ in the last bit
of ``atan2`` and ``hypot``, so a pose within rounding of the annulus's edge could be
judged differently; ``tests/planner/arm/test_follow.py`` checks that both agree on
random plans.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.arm.charts import rotation_terms
from planner.arm.manipulator import (
    SINGULAR_MARGIN,
    ArmConstants,
    elbow_terms,
    reach,
    unreachable,
    wrist_terms,
)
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


@jitable
def _wrist_at(
    tables: tuple[FloatArray, FloatArray, FloatArray, float, float],
    arm: Any,
    rotation: tuple[float, float, float],
    t: float,
) -> tuple[float, float, float, float]:
    """``(px, py, r, theta)`` of the plan at ``t`` (s): the chained closed form, the
    inverse of (68), the chart rotation and joint 3 (:func:`wrist_terms`)."""
    starts, coefficients, states, omega, duration = tables
    xi, xi_dot, _ = plan_state_terms(starts, coefficients, states, omega, duration, t)
    x, y, theta, _, _, _ = task_state_terms(math, arm.k, xi, xi_dot)
    phi, c, s = rotation
    if phi != 0.0:  # planner.arm.charts.from_chart
        x, y = rotation_terms(c, s, x, y)
        theta = theta + phi
    px, py, r = wrist_terms(math, arm, x, y, theta)
    return px, py, r, theta


@jit
def _scan(
    tables: tuple[FloatArray, FloatArray, FloatArray, float, float],
    arm: Any,
    sign: float,
    rotation: tuple[float, float, float],
    start_q2: float,
    offset_q2: float,
    coarse: FloatArray,
    fine: int,
) -> tuple[int, float, float]:  # pragma: no cover - compiled; tested against evaluate
    """``(outcome, t, detail)``: the first failure (``detail`` r, m, or sin q2), or FOLLOWS.

    Grid 0 is the check's (the sorted times ``coarse``): reachability and the smallest
    margin; grid 1 the q1 track's (``fine`` uniform points and the boundaries; none if
    ``fine`` is 0): reachability, in the order ``evaluate`` checks.
    """
    starts, _, _, _, duration = tables
    n_bounds = starts.size + 1
    best_margin = math.inf
    best_t = 0.0
    for grid in range(2):
        n = coarse.size if grid == 0 else fine
        count = n if grid == 0 else (n + n_bounds if n > 0 else 0)
        step = duration / (n - 1) if grid == 1 and n > 1 else 0.0
        first_t = math.inf
        first_r = 0.0
        for j in range(count):
            if grid == 0:
                t = coarse[j]
            elif j < n:
                t = duration if j == n - 1 else j * step
            else:
                k = j - n
                t = starts[k] if k < starts.size else duration
            if t >= first_t:
                continue  # a later time cannot be the first failure
            px, py, r, theta = _wrist_at(tables, arm, rotation, t)
            if unreachable(arm, r):
                first_t = t
                first_r = r
                continue
            if grid == 0:
                if t == 0.0:
                    margin = abs(math.sin(start_q2))
                else:
                    _, q2, _ = elbow_terms(math, arm, sign, px, py, r, theta)
                    margin = abs(math.sin(q2 + offset_q2))
                if margin < best_margin or (margin == best_margin and t < best_t):
                    best_margin = margin
                    best_t = t
        if first_t < math.inf:
            return UNREACHABLE, first_t, first_r
    if best_margin < SINGULAR_MARGIN:
        return SINGULAR, best_t, best_margin
    return FOLLOWS, 0.0, 0.0


def follow_failure(
    chained: ChainedPlan,
    arm: ArmConstants,
    sign: float,
    chart_rotation: float,
    start_q2: float,
    offset_q2: float,
    coarse: FloatArray,
    fine: int,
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
    fine : int
        Uniform points (>= 2) of the reachability grid (the boundaries added), or 0 for
        none.

    Returns
    -------
    (outcome, t, detail)
        :data:`FOLLOWS`; :data:`UNREACHABLE` at ``t`` (s) with joint 3 ``detail`` m from
        the base; or :data:`SINGULAR` at ``t`` with ``|sin q2| = detail``.
    """
    phi = float(chart_rotation)
    outcome, t, detail = _scan(
        plan_tables(chained),
        arm,
        float(sign),
        (phi, math.cos(phi), math.sin(phi)),
        float(start_q2),
        float(offset_q2),
        np.array(coarse, dtype=np.float64),  # C, writable: one signature
        int(fine),
    )
    return int(outcome), float(t), float(detail)


@jit
def _track(
    tables: tuple[FloatArray, FloatArray, FloatArray, float, float],
    arm: Any,
    sign: float,
    rotation: tuple[float, float, float],
    t: FloatArray,
    q1: FloatArray,
) -> tuple[int, float]:  # pragma: no cover - compiled; tested against joint_angles
    """q1 by inverse kinematics at every ``t`` into ``q1``; ``(-1, 0)``, or the first
    index out of reach and joint 3's distance there (m)."""
    for j in range(t.size):
        px, py, r, theta = _wrist_at(tables, arm, rotation, t[j])
        if unreachable(arm, r):
            return j, r
        q1[j] = elbow_terms(math, arm, sign, px, py, r, theta)[0]
    return -1, 0.0


def track_angles(
    chained: ChainedPlan, arm: ArmConstants, sign: float, chart_rotation: float, t: FloatArray
) -> tuple[FloatArray, int, float]:
    """q1 (rad, (-pi, pi], shape (N,)) at the times ``t`` (s) of a plan with segments, by
    inverse kinematics on the branch ``sign``: ``(q1, -1, 0)``, or with the first index
    out of reach and joint 3's distance from the base there (m). ``math`` and numpy may
    differ in q1's last bit; the q1 track only picks 2 pi branches.
    """
    phi = float(chart_rotation)
    times = np.array(t, dtype=np.float64)
    q1 = np.empty(times.size)
    index, r = _track(
        plan_tables(chained), arm, float(sign), (phi, math.cos(phi), math.sin(phi)), times, q1
    )
    return q1, int(index), float(r)


def _warm_up() -> None:
    """:func:`_scan` on a short plan of the default arm."""
    from planner.arm.manipulator import Arm
    from planner.core.plan import plan

    tiny = plan([0.0, 0.0, 0.0], [0.01, 0.0, 0.0], 1.0)
    follow_failure(tiny, Arm().constants, -1.0, 0.0, -1.0, 0.0, np.array([0.0, 1.0]), 3)
    track_angles(tiny, Arm().constants, -1.0, 0.0, np.array([0.0, 1.0]))


compiled.register_warm_up("planner.arm.follow", _warm_up)
