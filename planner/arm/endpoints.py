"""The start and goal of an arm motion: poses, their checks and their chained form.

A start or goal is a :class:`TaskPose` or a :class:`JointPose`; :func:`arm_endpoints`
checks both (reach, elbow branch, the theta margin) into :class:`ArmEndpoints`, and
:func:`chained_endpoints` maps them by (68) into the chained form of a chart.

Angles: the orientation chart of (68) needs ``|theta| < pi/2``. A pose given by joint
angles uses ``theta = q1 + q2 + q3`` wrapped to ``(-pi, pi]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.arm.charts import to_chart, wrap_angle
from planner.arm.kinematics import joint_angles, task_pose
from planner.arm.manipulator import SINGULAR_MARGIN, Arm, Elbow, check_elbow, elbow_of
from planner.arm.transform import chained_from_task
from planner.core.arguments import finite_scalar, finite_vector
from planner.errors import (
    ArmSingularityError,
    InvalidInputError,
    SingularOrientationError,
    UnreachablePoseError,
)

__all__ = [
    "DEFAULT_ELBOW",
    "DEFAULT_THETA_MARGIN",
    "ArmEndpoints",
    "JointPose",
    "Pose",
    "TaskPose",
    "arm_endpoints",
    "chained_endpoints",
    "endpoint_ik",
]

FloatArray = NDArray[np.float64]

DEFAULT_ELBOW: Elbow = "up"
"""Branch used when the start is a task pose and the caller names none."""
DEFAULT_THETA_MARGIN = 1e-2
"""Smallest accepted pi/2 - |theta| at start and goal, rad: sec(theta) <= 100 there."""


@dataclass(frozen=True)
class TaskPose:
    """Centre of percussion of link 3 (x, y), m, and its orientation theta, rad."""

    x: float
    y: float
    theta: float

    def as_array(self) -> FloatArray:
        """(x, y, theta), shape (3,)."""
        return np.array([self.x, self.y, self.theta], dtype=np.float64)


@dataclass(frozen=True)
class JointPose:
    """Joint angles, relative (each from the previous link), rad."""

    q: tuple[float, float, float]
    """(q1, q2, q3), rad."""


Pose = TaskPose | JointPose


def _check_orientation(theta: float, margin: float, which: str, phi: float = 0.0) -> None:
    if not abs(theta) < math.pi / 2 - margin:
        where = "" if phi == 0.0 else f" in the chart rotated by {phi!r} rad"
        raise SingularOrientationError(
            f"{which} orientation theta = {theta!r} rad{where}: the plan needs "
            f"|theta| < pi/2 - {margin!r} (transform (68) is singular at +-pi/2); "
            "chart_rotation 'auto' plans in a rotated chart",
            argument=which,
        )


def _branch(q: FloatArray, which: str) -> Elbow:
    s = math.sin(float(q[1]))
    if abs(s) < SINGULAR_MARGIN:
        raise ArmSingularityError(
            f"{which} joint angles have sin(q2) = {s!r}: joint 2 is stretched or folded, "
            "where the passive joint 3 cannot be steered; give q2 away from 0 and pi",
            argument=which,
        )
    return elbow_of(s)


def _resolve(arm: Arm, pose: Pose, which: str) -> tuple[FloatArray, FloatArray | None]:
    """(chi in the task frame, given q or None) of a start or goal."""
    if isinstance(pose, JointPose):
        q = finite_vector(pose.q, which, 3)
        chi = task_pose(arm, q)
        chi[2] = float(wrap_angle(chi[2]))
        return chi, q
    if isinstance(pose, TaskPose):
        return finite_vector([pose.x, pose.y, pose.theta], which, 3), None
    raise InvalidInputError(f"{which} must be a TaskPose or a JointPose", argument=which)


def endpoint_ik(arm: Arm, chi: FloatArray, elbow: Elbow, which: str) -> FloatArray:
    """IK of the start or goal (``which``), errors naming it."""
    try:
        return joint_angles(arm, chi, elbow=elbow)
    except UnreachablePoseError as exc:
        raise UnreachablePoseError(f"{which} pose is out of reach: {exc}", argument=which) from None


@dataclass(frozen=True, eq=False)
class ArmEndpoints:
    """Start and goal of an arm motion, checked but not yet put in a chart.

    Build it with :func:`arm_endpoints`; :func:`chained_endpoints` maps it to the chained
    form in a chart and :func:`planner.arm.arm_plan.assemble` turns a chained plan between
    them into an :class:`~planner.arm.arm_plan.ArmPlan`.

    Attributes
    ----------
    arm : Arm
    elbow : {"up", "down"}
    start_chi, goal_chi : ndarray, shape (3,)
        Task poses (task frame; theta wrapped for joint poses, literal for task poses).
    start_q : ndarray, shape (3,) or None
        Joint angles of a joint-pose start.
    theta_margin : float
        rad.
    """

    arm: Arm
    elbow: Elbow
    start_chi: FloatArray
    goal_chi: FloatArray
    start_q: FloatArray | None
    theta_margin: float

    def fits_fixed_chart(self) -> bool:
        """Whether both ends satisfy the margin in the unrotated chart (theta literal)."""
        bound = math.pi / 2 - self.theta_margin
        return bool(abs(self.start_chi[2]) < bound and abs(self.goal_chi[2]) < bound)


def arm_endpoints(
    arm: Arm,
    start: Pose,
    goal: Pose,
    *,
    elbow: Elbow | None = None,
    theta_margin: float = DEFAULT_THETA_MARGIN,
) -> ArmEndpoints:
    """Check start and goal (reach, branch, margin argument) for
    :func:`planner.arm.arm_plan.plan_arm`."""
    if not isinstance(arm, Arm):
        raise InvalidInputError("arm must be an Arm", argument="arm")
    margin = finite_scalar(theta_margin, "theta_margin")
    if not 0.0 <= margin < math.pi / 2:
        raise InvalidInputError(
            f"theta_margin must lie in [0, pi/2); got {margin}", argument="theta_margin"
        )
    chi0, q0 = _resolve(arm, start, "start")
    chi1, q1 = _resolve(arm, goal, "goal")
    if elbow is not None:
        check_elbow(elbow)
    start_branch = _branch(q0, "start") if q0 is not None else None
    branch: Elbow = elbow or start_branch or DEFAULT_ELBOW
    for which, q, b in (("start", q0, start_branch), ("goal", q1, None)):
        if q is None:
            continue
        b = b or _branch(q, which)
        if b != branch:
            raise InvalidInputError(
                f"{which} joint angles are on the {b!r} elbow branch but the motion runs on "
                f"{branch!r}: the branch cannot change without crossing the singularity q2 = 0",
                argument="elbow" if elbow is not None else which,
            )
    endpoint_ik(arm, chi0, branch, "start")
    endpoint_ik(arm, chi1, branch, "goal")
    return ArmEndpoints(arm, branch, chi0, chi1, q0, margin)


def chained_endpoints(ends: ArmEndpoints, phi: float) -> tuple[FloatArray, FloatArray]:
    """Chained-form start and goal (68) in the chart rotated by ``phi`` rad, shape (3,) each.

    Raises
    ------
    SingularOrientationError
        An end lies within ``theta_margin`` of ``phi +- pi/2``.
    """
    out = []
    for which, chi in (("start", ends.start_chi), ("goal", ends.goal_chi)):
        chart = chi.copy() if phi == 0.0 else to_chart(chi, phi)
        _check_orientation(float(chart[2]), ends.theta_margin, which, phi)
        xi, _ = chained_from_task(chart, np.zeros(3), percussion=ends.arm.percussion)
        out.append(xi)
    return out[0], out[1]
