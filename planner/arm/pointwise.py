"""An arm plan evaluated at one time in Python floats: the full-dynamics check's hot path.

:meth:`planner.arm.arm_plan.ArmPlan.evaluate` is vectorised over times; called on a single
time, as an integrator's right-hand side does thousands of times, nearly all its cost
is numpy's per-call overhead on 3-vectors. :class:`PointwiseArmPlan` runs the same
pipeline (chained closed form, inverse of (68), chart rotation, inverse kinematics on
the plan's branch, joint rates, inverse dynamics) on Python floats with the ``math``
module, by calling the very kernels the vectorised functions call
(:func:`planner.core.chained.response`, :func:`planner.arm.transform.task_state_terms`, the
``*_terms`` functions of :mod:`planner.arm.manipulator`). Its results agree with
``ArmPlan.evaluate`` to rounding (the ``math`` and numpy versions of ``atan2``, ``atan``
and ``hypot`` may differ in the last bit).

The chained state comes from the motion's own
:meth:`~planner.core.motion.ChainedMotion.state_at`, and the chart rotation is
:func:`planner.arm.charts.rotation_terms`. One step is restated here, as one line of
arithmetic: the unwrapping of :meth:`planner.arm.arm_plan.ArmPlan.joint_path`.
``tests/planner/arm/test_multibody.py`` checks it, through the whole pipeline, against
the vectorised path.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan, motion_singularity_error, motion_unreachable_error
from planner.arm.charts import rotation_terms
from planner.arm.dynamics import (
    bias_terms,
    forward_dynamics_terms,
    inverse_dynamics_terms,
    lateral_terms,
    load_terms,
    mass_bias_terms,
    mass_matrix_terms,
)
from planner.arm.kinematics import (
    elbow_terms,
    jacobian_dot_terms,
    joint_acceleration_terms,
    joint_rate_terms,
    reach,
    unreachable,
    wrist_terms,
)
from planner.arm.manipulator import (
    SINGULAR_MARGIN,
    ArmConstants,
    Triple,
    angle_terms,
    elbow_sign,
    has_load,
)
from planner.arm.transform import _cos_squared, task_acceleration_terms, task_state_terms
from planner.core.compiled import jitable
from planner.core.motion import PointState
from planner.errors import InvalidInputError, TimeOutOfRangeError

__all__ = [
    "OK",
    "SINGULAR",
    "UNREACHABLE",
    "ArmPoint",
    "PointTerms",
    "PointwiseArmPlan",
    "Vector",
    "arm_point_terms",
    "pointwise_forward_dynamics",
]

FloatArray = NDArray[np.float64]

Vector = tuple[float, float, float]
"""Three floats: one task, joint or chained vector."""

_TWO_PI = 2.0 * math.pi


class ArmPoint(NamedTuple):
    """The arm's motion at one time, as :class:`planner.arm.arm_plan.ArmTrajectory` row 0.

    Attributes
    ----------
    t : float, s
    xi, xi_dot : tuple of three float
        Chained-form state.
    u : tuple of two float
        Chained-form input, per s^2.
    chi, chi_dot, chi_ddot : tuple of three float
        Task pose (m, m, rad) and its derivatives.
    q, q_dot, q_ddot : tuple of three float
        Joint angles (rad) and their derivatives.
    tau : tuple of three float
        Inverse-dynamics torques, N m; ``tau[2]`` is the passive-joint residual.
    """

    t: float
    xi: Vector
    xi_dot: Vector
    u: tuple[float, float]
    chi: Vector
    chi_dot: Vector
    chi_ddot: Vector
    q: Vector
    q_dot: Vector
    q_ddot: Vector
    tau: Vector


class PointwiseArmPlan:
    """An :class:`ArmPlan` evaluated per time in Python floats.

    Parameters
    ----------
    plan : ArmPlan
        ``plan.chained`` is any :class:`~planner.core.motion.ChainedMotion`: its own
        :meth:`~planner.core.motion.ChainedMotion.state_at` gives the chained state.

    Raises
    ------
    InvalidInputError
        If ``plan.chained`` has no ``state_at`` (it is not a ChainedMotion).
    MotionUnreachableError
        If the motion leaves the arm's workspace (its q1 track cannot be built).
    """

    def __init__(self, plan: ArmPlan) -> None:
        chained = plan.chained
        if not callable(getattr(chained, "state_at", None)):
            raise InvalidInputError(
                "pointwise evaluation needs a ChainedMotion (planner.core.motion) with "
                f"state_at, got {type(chained).__name__}",
                argument="plan",
            )
        self.plan = plan
        self.duration = float(chained.duration)
        self.chained_state: Callable[[float], PointState] = chained.state_at
        """``t -> (xi, xi', u)``: the chained motion's :meth:`state_at`."""
        self.constants: ArmConstants = plan.arm.constants
        self._sign = elbow_sign(plan.elbow)
        self._start_q: Vector = tuple(plan.start_q.tolist())
        self._offset: Vector = tuple(plan.q_offset.tolist())
        track_t, track_q1 = plan.q1_track
        self._track_t: list[float] = track_t.tolist()
        self._track_q1: list[float] = track_q1.tolist()
        phi = float(plan.chart_rotation)
        self._phi = phi
        self._cos_phi, self._sin_phi = math.cos(phi), math.sin(phi)

    def evaluate(self, t: float) -> ArmPoint:
        """Exact task, joint and chained states and torques at one time ``t`` (s).

        Raises
        ------
        TimeOutOfRangeError
            ``t`` outside [0, duration].
        MotionUnreachableError
            The pose at ``t`` is out of reach.
        ArmSingularityError
            The arm is singular (``|sin q2| <`` :data:`SINGULAR_MARGIN`) at ``t``.
        """
        if not 0.0 <= t <= self.duration:
            raise TimeOutOfRangeError(f"t must lie in [0, {self.duration}]; got {t}", argument="t")
        xi, xi_dot, u = self.chained_state(t)
        status, detail, chi, chi_dot, chi_ddot, q, q_dot, q_ddot, tau = arm_point_terms(
            self.constants,
            self._sign,
            self.rotation,
            self._start_q,
            self._offset,
            self._q1_reference(t),
            t,
            xi,
            xi_dot,
            u,
            self.plan.passive_load,
        )
        if status == UNREACHABLE:
            raise motion_unreachable_error(t, detail, self.constants)
        if status == SINGULAR:
            raise motion_singularity_error(t)
        return ArmPoint(t, xi, xi_dot, u, chi, chi_dot, chi_ddot, q, q_dot, q_ddot, tau)

    @property
    def rotation(self) -> Vector:
        """``(phi, cos phi, sin phi)`` of the plan's chart rotation (rad)."""
        return (self._phi, self._cos_phi, self._sin_phi)

    @property
    def joint_tables(self) -> tuple[float, Vector, Vector, FloatArray, FloatArray]:
        """``(elbow sign, start q, 2 pi offsets, q1 track times, q1 track)`` for the kernels."""
        track_t, track_q1 = self.plan.q1_track
        return (
            self._sign,
            self._start_q,
            self._offset,
            np.array(track_t, dtype=np.float64),
            np.array(track_q1, dtype=np.float64),
        )

    def _q1_reference(self, t: float) -> float:
        """:attr:`ArmPlan.q1_track` interpolated at ``t`` (as ``numpy.interp``)."""
        ts, qs = self._track_t, self._track_q1
        k = min(max(bisect_right(ts, t) - 1, 0), len(ts) - 2)
        return qs[k] + (qs[k + 1] - qs[k]) * (t - ts[k]) / (ts[k + 1] - ts[k])


OK, UNREACHABLE, SINGULAR = 0, 1, 2
"""Status of :func:`arm_point_terms`: a point, joint 3 out of reach, a singular arm."""

_ZERO: Vector = (0.0, 0.0, 0.0)

PointTerms = tuple[int, float, Vector, Vector, Vector, Vector, Vector, Vector, Vector]
"""``(status, detail, chi, chi', chi'', q, q', q'', tau)`` of :func:`arm_point_terms`."""


@jitable
def arm_point_terms(
    arm: ArmConstants,
    sign: float,
    rotation: Vector,
    start_q: Vector,
    offset: Vector,
    q1_reference: float,
    t: float,
    xi: Vector,
    xi_dot: Vector,
    u: tuple[float, float],
    passive_load: bool = False,
) -> PointTerms:
    """The arm at one time from the chained state: the pipeline of :class:`PointwiseArmPlan`.

    Inverse of (68), task acceleration, chart rotation, inverse kinematics on the branch
    ``sign`` with ``q1`` unwrapped towards ``q1_reference`` (the plan's q1 track at
    ``t``) and the plan's 2 pi ``offset``, joint rates and accelerations, inverse
    dynamics; ``start_q`` at ``t = 0``. With ``passive_load`` (a corrected plan,
    :mod:`planner.arm.correction`) the task acceleration gains the lateral acceleration of
    the centre of percussion that the passive joint's load imposes
    (:func:`~planner.arm.dynamics.lateral_terms`). Plain float arithmetic over the kernels of
    :mod:`planner.arm.transform` and :mod:`planner.arm.manipulator`: Python runs it for
    :class:`PointwiseArmPlan`, numba compiles it into the full-dynamics check.

    Returns
    -------
    PointTerms
        ``status`` :data:`OK`, or :data:`UNREACHABLE` (``detail`` = joint 3's distance
        from the base, m) or :data:`SINGULAR` (``detail`` = ``sin q2``), the vectors then
        zero.
    """
    x, y, theta, x_dot, y_dot, theta_dot = task_state_terms(math, arm.k, xi, xi_dot)
    x_ddot, y_ddot, theta_ddot = task_acceleration_terms(math, xi[1], xi_dot[1], u[0], u[1])
    phi, c, s = rotation
    if phi != 0.0:  # planner.arm.charts.from_chart and rate_from_chart
        x, y = rotation_terms(c, s, x, y)
        theta = theta + phi
        x_dot, y_dot = rotation_terms(c, s, x_dot, y_dot)
        x_ddot, y_ddot = rotation_terms(c, s, x_ddot, y_ddot)
    chi_dot = (x_dot, y_dot, theta_dot)
    chi_ddot = (x_ddot, y_ddot, theta_ddot)
    q = start_q
    if t != 0.0:  # ArmPlan.joint_path of one pose: IK, q1 unwrapped, 2 pi offsets
        px, py, r = wrist_terms(math, arm, x, y, theta)
        if unreachable(arm, r):
            return (UNREACHABLE, r, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO)
        q1, q2, _ = elbow_terms(math, arm, sign, px, py, r, theta)
        q1 += _TWO_PI * round((q1_reference - q1) / _TWO_PI)
        q3 = theta - q1 - q2
        q = (q1 + offset[0], q2 + offset[1], q3 + offset[2])
    angles = angle_terms(math, q[0], q[1], q[2])
    if abs(angles[6]) < SINGULAR_MARGIN:
        return (SINGULAR, angles[6], _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO)
    q_dot = joint_rate_terms(arm, angles, chi_dot)
    if passive_load:
        lateral = lateral_terms(math, arm, xi[1], q, q_dot)
        chi_ddot = (x_ddot - s * lateral, y_ddot + c * lateral, theta_ddot)
    q_ddot = joint_acceleration_terms(arm, angles, q_dot, chi_ddot)
    inertia, bias = mass_bias_terms(math, arm, q, q_dot)
    tau = inverse_dynamics_terms(inertia, bias, q_ddot)
    return (OK, 0.0, (x, y, theta), chi_dot, chi_ddot, q, q_dot, q_ddot, tau)


@jitable
def pointwise_forward_dynamics(
    arm: ArmConstants, q: Triple[float], q_dot: Triple[float], tau: Triple[float]
) -> Triple[float]:
    """Forward dynamics (66) of one state in floats: ``q'' = M(q)^-1 (tau - c(q, q'))``.

    Parameters
    ----------
    arm : ArmConstants
        :attr:`planner.arm.manipulator.Arm.constants`.
    q, q_dot : tuple of three float
        Joint angles (rad) and rates (rad/s).
    tau : tuple of three float
        Joint torques, N m.

    Returns
    -------
    tuple of three float
        Joint accelerations, rad/s^2 (as :func:`planner.arm.dynamics.forward_dynamics`).
    """
    inertia, bias = mass_bias_terms(math, arm, q, q_dot)
    return forward_dynamics_terms(inertia, bias, tau)


for _kernel in (
    rotation_terms,
    task_state_terms,
    task_acceleration_terms,
    _cos_squared,
    reach,
    unreachable,
    wrist_terms,
    elbow_terms,
    angle_terms,
    jacobian_dot_terms,
    joint_rate_terms,
    joint_acceleration_terms,
    mass_matrix_terms,
    bias_terms,
    has_load,
    lateral_terms,
    load_terms,
    mass_bias_terms,
    inverse_dynamics_terms,
    forward_dynamics_terms,
):  # the kernels these two call, made callable from compiled code as they are
    jitable(_kernel)
