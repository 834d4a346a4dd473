"""The arm's kinematics: the task pose and link points of joint angles, the inverse
kinematics and its elbow branches, the reach, the task Jacobian and its derivative, and
task-to-joint rates and accelerations. Conventions and the kernel rule (one ``*_terms``
formula for floats and arrays): :mod:`planner.arm.manipulator`.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.manipulator import (
    BASE_CLEARANCE,
    PERCUSSION_POINT,
    SINGULAR_MARGIN,
    AngleTerms,
    Arm,
    ArmConstants,
    Elbow,
    Triple,
    Value,
    angle_terms_of,
    components,
    elbow_sign,
    matching_stack,
    state_stack,
)
from planner.errors import ArmSingularityError, UnreachablePoseError

__all__ = [
    "arm_points",
    "elbow_terms",
    "jacobian",
    "jacobian_dot",
    "jacobian_dot_terms",
    "jacobian_terms",
    "joint_acceleration_terms",
    "joint_accelerations",
    "joint_angles",
    "joint_quaternions",
    "joint_rate_terms",
    "joint_velocities",
    "reach",
    "reach_message",
    "singularity_margin",
    "task_pose",
    "unreachable",
    "wrist_terms",
]

FloatArray = NDArray[np.float64]


def _require_nonsingular_arm(q: FloatArray) -> None:
    """Raise if any state is at (or numerically at) an arm singularity, |sin q2| ~ 0."""
    margin = np.atleast_1d(np.abs(np.sin(q[..., 1])))
    singular = np.flatnonzero(margin < SINGULAR_MARGIN)
    if singular.size:
        index = int(singular[0])
        angles = tuple(np.atleast_2d(q)[index].tolist())
        raise ArmSingularityError(
            f"joint angles q = {angles!r} rad have |sin q2| = {float(margin[index])!r} < "
            f"{SINGULAR_MARGIN}: joint 2 is stretched or folded (an arm singularity), where "
            "task rates cannot be mapped to joint rates; keep q2 away from 0 and pi",
            argument="q",
        )


def task_pose(arm: Arm, q: ArrayLike) -> FloatArray:
    """Forward kinematics: task pose of link 3.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles ``(q1, q2, q3)``.

    Returns
    -------
    chi : ndarray, shape (3,) or (N, 3)
        ``(x, y, theta)``: centre of percussion of link 3 in the task frame (m), which
        is joint 3 plus ``K (cos theta, sin theta)``, and ``theta = q1 + q2 + q3`` (rad,
        not wrapped).

    Raises
    ------
    InvalidInputError
        If ``q`` has the wrong shape or is not finite.
    """
    q = state_stack(q, "q")
    points, theta = _arm_points(arm, q)
    centre = points[..., PERCUSSION_POINT, :]
    return np.stack([centre[..., 0], centre[..., 1], theta], axis=-1)


def joint_quaternions(q: ArrayLike) -> FloatArray:
    """Each joint's rotation as a unit quaternion ``(x, y, z, w)``: about z by its
    relative angle, ``(0, 0, sin(q/2), cos(q/2))``.

    ``q`` : array, shape (..., 3), rad. Returns shape (..., 3, 4) (ROS's and URDF's
    order: x, y, z, w).
    """
    angles = np.asarray(q, dtype=float)
    out = np.zeros((*angles.shape, 4))
    out[..., 2] = np.sin(angles / 2.0)
    out[..., 3] = np.cos(angles / 2.0)
    return out


def arm_points(arm: Arm, q: ArrayLike) -> FloatArray:
    """Forward kinematics of the whole arm: its joints and the points of link 3.

    The one implementation of the forward kinematics (:func:`task_pose` and the link
    segments of :mod:`planner.options.obstacles` read it).

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles ``(q1, q2, q3)``.

    Returns
    -------
    points : ndarray, shape (5, 2) or (N, 5, 2), m
        In the task frame, rows :data:`BASE_POINT` (joint 1), :data:`JOINT2_POINT`,
        :data:`JOINT3_POINT`, :data:`PERCUSSION_POINT` (the centre of percussion of
        link 3, ``K`` from joint 3) and :data:`TIP_POINT` (the tip of link 3, ``l3``
        from joint 3).

    Raises
    ------
    InvalidInputError
        If ``q`` has the wrong shape or is not finite.
    """
    return _arm_points(arm, state_stack(q, "q"))[0]


def _arm_points(arm: Arm, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`arm_points` of valid states (..., 3), and ``theta = q1 + q2 + q3`` (...)."""
    l1, l2, l3 = (link.length for link in arm.links)
    a1 = q[..., 0]
    a2 = a1 + q[..., 1]
    a3 = a2 + q[..., 2]
    base = np.broadcast_to(np.array(arm.base), (*q.shape[:-1], 2))
    joint2 = base + l1 * np.stack([np.cos(a1), np.sin(a1)], axis=-1)
    joint3 = joint2 + l2 * np.stack([np.cos(a2), np.sin(a2)], axis=-1)
    direction = np.stack([np.cos(a3), np.sin(a3)], axis=-1)
    centre = joint3 + arm.percussion * direction
    tip = joint3 + l3 * direction
    return np.stack([base, joint2, joint3, centre, tip], axis=-2), a3


def joint_angles(arm: Arm, chi: ArrayLike, *, elbow: Elbow) -> FloatArray:
    """Inverse kinematics: joint angles that put link 3 at a task pose.

    Parameters
    ----------
    arm : Arm
        The arm.
    chi : array_like, shape (3,) or (N, 3)
        Task poses ``(x, y, theta)``: centre of percussion of link 3 (m) and
        orientation of link 3 (rad).
    elbow : {"up", "down"}
        Branch: ``"down"`` gives ``0 <= q2 <= pi``, ``"up"`` gives ``-pi <= q2 <= 0``
        (``"up"`` puts joint 2 counter-clockwise of the line from the base to joint 3).

    Returns
    -------
    q : ndarray, shape (3,) or (N, 3), rad
        Joint angles with ``q1`` in ``(-pi, pi]``, ``q2`` on the chosen branch and
        ``q3 = theta - q1 - q2`` (so that ``task_pose(arm, q)`` returns ``theta``
        itself, not a wrapped copy).

    Raises
    ------
    InvalidInputError
        If ``chi`` is malformed or ``elbow`` is not ``"up"`` or ``"down"``.
    UnreachablePoseError
        If joint 3 would lie outside the annulus ``|l1 - l2| <= r <= l1 + l2`` about
        the base, or at the base itself (``r <`` :data:`BASE_CLEARANCE` ``(l1 + l2)``,
        where ``q1`` is undefined).
    """
    chi = state_stack(chi, "chi")
    sign = elbow_sign(elbow)
    constants = arm.constants
    theta = chi[..., 2]
    px, py, r = wrist_terms(np, constants, chi[..., 0], chi[..., 1], theta)
    bad = np.flatnonzero(np.atleast_1d(unreachable(constants, r)))
    if bad.size:
        index = int(bad[0])
        pose = tuple(np.atleast_2d(chi)[index].tolist())
        raise UnreachablePoseError(
            f"the pose (x, y, theta) = {pose!r} is out of reach: "
            + reach_message(constants, float(np.atleast_1d(r)[index]))
            + "; bring (x, y) nearer the base or turn theta",
            argument="chi",
        )
    q1, q2, q3 = elbow_terms(np, constants, sign, px, py, r, theta)
    return np.stack([q1, q2, q3], axis=-1)


def singularity_margin(arm: Arm, q: ArrayLike) -> FloatArray:
    """Distance from the arm's kinematic singularities, ``|sin q2|``.

    ``det(jacobian(arm, q)) = l1 l2 sin q2``, so the task Jacobian is singular exactly
    when the arm is stretched or folded (``q2 = 0`` or ``pi``), whatever ``q3`` is.

    Parameters
    ----------
    arm : Arm
        The arm (the margin does not depend on its parameters; kept for a uniform
        signature).
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.

    Returns
    -------
    margin : ndarray, shape () or (N,)
        ``|sin q2|``, in [0, 1] (dimensionless).

    Raises
    ------
    InvalidInputError
        If ``q`` has the wrong shape or is not finite.
    """
    q = state_stack(q, "q")
    return np.asarray(np.abs(np.sin(q[..., 1])), dtype=np.float64)


def jacobian(arm: Arm, q: ArrayLike) -> FloatArray:
    """Task Jacobian ``J = d chi / d q``.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.

    Returns
    -------
    J : ndarray, shape (3, 3) or (N, 3, 3)
        Rows ``x, y`` (m/rad) and ``theta`` (dimensionless), columns ``q1, q2, q3``.

    Raises
    ------
    InvalidInputError
        If ``q`` has the wrong shape or is not finite.
    """
    q = state_stack(q, "q")
    x_row, y_row = jacobian_terms(arm.constants, angle_terms_of(q))
    jac = np.empty((*q.shape[:-1], 3, 3))
    jac[..., 0, :] = np.stack(x_row, axis=-1)
    jac[..., 1, :] = np.stack(y_row, axis=-1)
    jac[..., 2, :] = 1.0
    return jac


def jacobian_dot(arm: Arm, q: ArrayLike, q_dot: ArrayLike) -> FloatArray:
    """Time derivative of the task Jacobian along a motion.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.
    q_dot : array_like, same shape as ``q``, rad/s
        Joint velocities.

    Returns
    -------
    J_dot : ndarray, shape (3, 3) or (N, 3, 3)
        ``dJ/dt = sum_k (dJ/dq_k) q_k'``; rows ``x, y`` in m/(rad s), row ``theta`` is 0.

    Raises
    ------
    InvalidInputError
        If ``q`` or ``q_dot`` is malformed or their shapes differ.
    """
    q = state_stack(q, "q")
    q_dot = matching_stack(q_dot, "q_dot", q)
    x_row, y_row = jacobian_dot_terms(arm.constants, angle_terms_of(q), components(q_dot))
    jac_dot = np.zeros((*q.shape[:-1], 3, 3))
    jac_dot[..., 0, :] = np.stack(x_row, axis=-1)
    jac_dot[..., 1, :] = np.stack(y_row, axis=-1)
    return jac_dot


def joint_velocities(arm: Arm, q: ArrayLike, chi_dot: ArrayLike) -> FloatArray:
    """Joint velocities that produce a task velocity, ``q' = J^-1 chi'``.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.
    chi_dot : array_like, same shape as ``q``
        Task velocity ``(x', y', theta')`` in m/s, m/s, rad/s.

    Returns
    -------
    q_dot : ndarray, same shape as ``q``, rad/s
        Joint velocities.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    ArmSingularityError
        If a state is at an arm singularity (``|sin q2| <`` :data:`SINGULAR_MARGIN`),
        where the task velocity cannot in general be produced (a subclass of
        :class:`UnreachablePoseError`).
    """
    q = state_stack(q, "q")
    chi_dot = matching_stack(chi_dot, "chi_dot", q)
    _require_nonsingular_arm(q)
    rates = joint_rate_terms(arm.constants, angle_terms_of(q), components(chi_dot))
    return np.stack(rates, axis=-1)


def joint_accelerations(
    arm: Arm, q: ArrayLike, q_dot: ArrayLike, chi_ddot: ArrayLike
) -> FloatArray:
    """Joint accelerations that produce a task acceleration, ``q'' = J^-1 (chi'' - J' q')``.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.
    q_dot : array_like, same shape as ``q``, rad/s
        Joint velocities.
    chi_ddot : array_like, same shape as ``q``
        Task acceleration ``(x'', y'', theta'')`` in m/s^2, m/s^2, rad/s^2.

    Returns
    -------
    q_ddot : ndarray, same shape as ``q``, rad/s^2
        Joint accelerations.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    ArmSingularityError
        If a state is at an arm singularity (``|sin q2| <`` :data:`SINGULAR_MARGIN`; a
        subclass of :class:`UnreachablePoseError`).
    """
    q = state_stack(q, "q")
    q_dot = matching_stack(q_dot, "q_dot", q)
    chi_ddot = matching_stack(chi_ddot, "chi_ddot", q)
    _require_nonsingular_arm(q)
    accelerations = joint_acceleration_terms(
        arm.constants, angle_terms_of(q), components(q_dot), components(chi_ddot)
    )
    return np.stack(accelerations, axis=-1)


def reach(arm: ArmConstants) -> tuple[float, float]:
    """Outer and inner radius of the annulus joint 3 can reach about the base, m."""
    return arm.l1 + arm.l2, abs(arm.l1 - arm.l2)


def wrist_terms(
    xp: ModuleType, arm: ArmConstants, x: Value, y: Value, theta: Value
) -> Triple[Value]:
    """Joint 3 relative to the base for a task pose: ``(px, py, r)``, m.

    ``r = |(px, py)|``; the pose is reachable unless :func:`unreachable` says otherwise.
    """
    px = x - arm.base_x - arm.k * xp.cos(theta)
    py = y - arm.base_y - arm.k * xp.sin(theta)
    r: Value = xp.hypot(px, py)
    return px, py, r


def reach_message(arm: ArmConstants, r: float) -> str:
    """Why joint 3 at distance ``r`` (m) from the base is out of reach, for error messages."""
    outer, inner = reach(arm)
    return (
        f"joint 3 would be {r!r} m from the base (joint 1), outside the [{inner!r}, "
        f"{outer!r}] m links 1 and 2 reach (or at the base)"
    )


def unreachable(arm: ArmConstants, r: Value) -> bool | NDArray[np.bool_]:
    """Whether joint 3 at distance ``r`` (m) from the base is out of reach (or at the base)."""
    outer, inner = reach(arm)
    return (r > outer) | (r < inner) | (r < BASE_CLEARANCE * outer)


def elbow_terms(
    xp: ModuleType, arm: ArmConstants, sign: float, px: Value, py: Value, r: Value, theta: Value
) -> Triple[Value]:
    """Inverse kinematics from :func:`wrist_terms`: ``(q1, q2, q3)``, rad.

    ``sign`` is :func:`elbow_sign` of the branch (+1 ``"down"``, -1 ``"up"``). Requires a reachable
    ``r`` (not :func:`unreachable`), so every factor under the square root is >= 0.
    """
    l1, l2 = arm.l1, arm.l2
    outer, inner = reach(arm)
    # 2 l1 l2 sin q2 and 2 l1 l2 cos q2, factored so that both stay accurate near the
    # boundary of the annulus (q2 near 0 or pi).
    twice_sin = xp.sqrt((outer - r) * (outer + r) * (r - inner) * (r + inner))
    twice_cos = (r - l1) * (r + l1) - l2 * l2
    q2: Value = sign * xp.atan2(twice_sin, twice_cos)
    # q1 = atan2(py, px) - atan2(b, a): rotate p by -atan2(b, a) and take one atan2.
    a = l1 + l2 * xp.cos(q2)
    b = l2 * xp.sin(q2)
    q1: Value = xp.atan2(py * a - px * b, px * a + py * b)
    return q1, q2, theta - q1 - q2


def jacobian_terms(
    arm: ArmConstants, angles: AngleTerms[Value]
) -> tuple[Triple[Value], Triple[Value]]:
    """Rows ``x`` and ``y`` of the task Jacobian (m/rad); row ``theta`` is ``(1, 1, 1)``."""
    s1, c1, s12, c12, s123, c123, _ = angles
    jx3 = -arm.k * s123
    jx2 = jx3 - arm.l2 * s12
    jx1 = jx2 - arm.l1 * s1
    jy3 = arm.k * c123
    jy2 = jy3 + arm.l2 * c12
    jy1 = jy2 + arm.l1 * c1
    return (jx1, jx2, jx3), (jy1, jy2, jy3)


def jacobian_dot_terms(
    arm: ArmConstants, angles: AngleTerms[Value], q_dot: Triple[Value]
) -> tuple[Triple[Value], Triple[Value]]:
    """Rows ``x`` and ``y`` of ``dJ/dt`` (m/(rad s)); row ``theta`` is 0."""
    s1, c1, s12, c12, s123, c123, _ = angles
    w1 = q_dot[0]
    w12 = w1 + q_dot[1]
    w123 = w12 + q_dot[2]
    dx3 = -arm.k * c123 * w123
    dx2 = dx3 - arm.l2 * c12 * w12
    dx1 = dx2 - arm.l1 * c1 * w1
    dy3 = -arm.k * s123 * w123
    dy2 = dy3 - arm.l2 * s12 * w12
    dy1 = dy2 - arm.l1 * s1 * w1
    return (dx1, dx2, dx3), (dy1, dy2, dy3)


def joint_rate_terms(
    arm: ArmConstants, angles: AngleTerms[Value], chi_rate: Triple[Value]
) -> Triple[Value]:
    """``J^-1 v`` in closed form: joint rates (rad/s, or rad/s^2) of a task rate ``v``.

    The last row of ``J`` is ``(1, 1, 1)``, so in the links' absolute rates ``w1 = q1'``,
    ``w12 = q1' + q2'`` and ``w123 = theta'`` the system reduces to a 2x2 one whose
    determinant is ``l1 l2 sin q2``. Requires ``sin q2 != 0`` (callers check
    :data:`SINGULAR_MARGIN`).
    """
    s1, c1, s12, c12, s123, c123, s2 = angles
    vx, vy, v_theta = chi_rate
    a = vx + arm.k * s123 * v_theta  # = -l1 s1 w1 - l2 s12 w12
    b = vy - arm.k * c123 * v_theta  # = l1 c1 w1 + l2 c12 w12
    w1 = (c12 * a + s12 * b) / (arm.l1 * s2)
    w12 = -(c1 * a + s1 * b) / (arm.l2 * s2)
    return w1, w12 - w1, v_theta - w12


def joint_acceleration_terms(
    arm: ArmConstants, angles: AngleTerms[Value], q_dot: Triple[Value], chi_ddot: Triple[Value]
) -> Triple[Value]:
    """``q'' = J^-1 (chi'' - J' q')``, rad/s^2 (see :func:`joint_rate_terms`)."""
    (dx1, dx2, dx3), (dy1, dy2, dy3) = jacobian_dot_terms(arm, angles, q_dot)
    w1, w2, w3 = q_dot
    drift_x = dx1 * w1 + dx2 * w2 + dx3 * w3
    drift_y = dy1 * w1 + dy2 * w2 + dy3 * w3
    return joint_rate_terms(
        arm, angles, (chi_ddot[0] - drift_x, chi_ddot[1] - drift_y, chi_ddot[2])
    )
