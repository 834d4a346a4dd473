"""Planar three-joint arm with a passive third joint (paper Section 4 and Appendix A).

The arm moves in a horizontal plane, so gravity does no work. Joints 1 and 2 are
actuated, joint 3 is passive: the dynamics (66) read ``M(q) q'' + c(q, q') = [tau1,
tau2, 0]``. The task coordinates are ``chi = (x, y, theta)``: ``(x, y)`` is the centre
of percussion of link 3 in the task frame O-XY and ``theta = q1 + q2 + q3`` is the
absolute orientation of link 3. With ``tau3 = 0`` the centre of percussion can only
accelerate along link 3, which is what makes the transform of Section 4 to the
second-order chained form exact (see :mod:`planner.transform`).

Conventions
-----------
Angles are in rad, lengths in m, masses in kg, inertias in kg m^2, torques in N m and
time in s. Joint angles are relative: ``q1`` is link 1 from the task frame's X axis,
``q2`` link 2 from link 1 and ``q3`` link 3 from link 2, all counter-clockwise
positive. Every function accepts one state, shape ``(3,)``, or a stack of ``N``
states, shape ``(N, 3)``, and returns arrays with the matching leading shape.

Elbow convention of :func:`joint_angles`: ``"down"`` is the branch with
``0 <= q2 <= pi`` and ``"up"`` the branch with ``-pi <= q2 <= 0``. Seen from the base
looking towards joint 3, the elbow (joint 2) of the ``"up"`` branch lies on the left of
the base-to-joint-3 line (counter-clockwise from it), that of the ``"down"`` branch on
the right; for an arm reaching along +X, ``"up"`` puts the elbow above the line.

The dynamics are those of Appendix A with one erratum fixed: the last term of ``c2``
is ``m3 l1 d3 q1'^2 sin(q2 + q3)``, where the paper prints ``q1'`` (see
``docs/errata.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .arguments import finite_stack
from .errors import ArmSingularityError, InvalidInputError, UnreachablePoseError

FloatArray = NDArray[np.float64]
"""Array of float64 values."""

Elbow = Literal["up", "down"]
"""Inverse-kinematics branch: ``"down"`` is ``q2 >= 0``, ``"up"`` is ``q2 <= 0``."""

SINGULAR_MARGIN = 1e-9
"""Smallest ``|sin q2|`` at which task rates are mapped to joint rates: below it the
Jacobian's condition number exceeds about 1e9 and the joint rates carry no accuracy."""

BASE_CLEARANCE = 1e-9
"""Joint 3 nearer the base than this fraction of ``l1 + l2`` counts as at the base, where
``q1`` is undefined: so close, roundoff alone would decide ``q1``."""

_ELBOW_SIGNS: dict[str, float] = {"up": -1.0, "down": 1.0}


@dataclass(frozen=True, kw_only=True)
class Link:
    """Rigid link of the planar arm.

    Parameters
    ----------
    length : float, m
        Distance from the link's joint to the next joint (or to its tip for link 3).
        Must be positive.
    mass : float, kg
        Mass of the link. Must be positive.
    com : float, m
        Distance from the link's joint to its centre of mass, along the link. Must be
        positive.
    inertia : float, kg m^2
        Moment of inertia about the centre of mass, about the plane's normal. Must be
        non-negative.

    Raises
    ------
    InvalidInputError
        If a field is not a finite real number or is out of its domain; the error's
        ``argument`` is the field's name.
    """

    length: float
    mass: float
    com: float
    inertia: float

    def __post_init__(self) -> None:
        for name in ("length", "mass", "com", "inertia"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Real):
                raise InvalidInputError(
                    f"{name} must be a real number, got {value!r}", argument=name
                )
            number = float(value)
            if not math.isfinite(number):
                raise InvalidInputError(f"{name} must be finite, got {number!r}", argument=name)
            object.__setattr__(self, name, number)
        for name in ("length", "mass", "com"):
            if getattr(self, name) <= 0.0:
                raise InvalidInputError(
                    f"{name} must be positive, got {getattr(self, name)!r}", argument=name
                )
        if self.inertia < 0.0:
            raise InvalidInputError(
                f"inertia must be non-negative, got {self.inertia!r}", argument="inertia"
            )


PAPER_LINK3 = Link(length=0.6, mass=0.6, com=0.3, inertia=4.5e-3)
"""Link 3 of paper Section 4: l3 = 0.6 m, m3 = 0.6 kg, d3 = l3/2, I3 = 4.5e-3 kg m^2."""

DEFAULT_LINK = Link(length=1.0, mass=1.0, com=0.5, inertia=1.0 / 12.0)
"""Links 1 and 2, which the paper leaves open: uniform 1 m, 1 kg rods (d = l/2, I = m l^2/12)."""

DEFAULT_BASE = (0.2, 0.6)
"""Base in the task frame, m: keeps the whole Section 4 motion reachable (min |sin q2| ~ 0.57)."""


@dataclass(frozen=True, kw_only=True)
class Arm:
    """Planar three-joint arm whose third joint is passive.

    Parameters
    ----------
    links : tuple of three Link
        Links 1, 2 and 3, from the base outwards. Defaults to two
        :data:`DEFAULT_LINK` and the paper's :data:`PAPER_LINK3`.
    base : tuple of two float, m
        Position of joint 1 in the task frame O-XY. Defaults to :data:`DEFAULT_BASE`.

    Raises
    ------
    InvalidInputError
        If ``links`` is not three :class:`Link` or ``base`` not two finite numbers.
    """

    links: tuple[Link, Link, Link] = (DEFAULT_LINK, DEFAULT_LINK, PAPER_LINK3)
    base: tuple[float, float] = DEFAULT_BASE

    def __post_init__(self) -> None:
        links = self.links
        if (
            not isinstance(links, tuple)
            or len(links) != 3
            or not all(isinstance(link, Link) for link in links)
        ):
            raise InvalidInputError("links must be a tuple of three Link", argument="links")
        base = self.base
        if (
            not isinstance(base, tuple | list)
            or len(base) != 2
            or not all(isinstance(v, Real) and not isinstance(v, bool) for v in base)
            or not all(math.isfinite(float(v)) for v in base)
        ):
            raise InvalidInputError(
                f"base must be two finite numbers (m), got {base!r}", argument="base"
            )
        object.__setattr__(self, "base", (float(base[0]), float(base[1])))
        with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
            try:
                k = self.percussion
                scale = max(link.mass * link.length**2 + link.inertia for link in links)
            except (OverflowError, ZeroDivisionError):
                k, scale = math.inf, math.inf
        if not (math.isfinite(k) and k > 0.0 and math.isfinite(scale)):
            raise InvalidInputError(
                "the links' lengths, masses and inertias overflow or underflow float64",
                argument="links",
            )

    @property
    def percussion(self) -> float:
        """Distance K from joint 3 to the centre of percussion of link 3, m.

        ``K = (I3 + m3 d3^2) / (m3 d3)``; 0.325 m for the paper's link 3.
        """
        link3 = self.links[2]
        return (link3.inertia + link3.mass * link3.com**2) / (link3.mass * link3.com)


def _states(value: ArrayLike, argument: str) -> FloatArray:
    """Validate one or a stack of 3-vectors and return it as a float64 array."""
    return finite_stack(value, argument, 3)


def _matching(value: ArrayLike, argument: str, like: FloatArray) -> FloatArray:
    """Validate a 3-vector (stack) that must have the same shape as ``like``."""
    array = _states(value, argument)
    if array.shape != like.shape:
        raise InvalidInputError(
            f"{argument} must have shape {like.shape}, got {array.shape}", argument=argument
        )
    return array


def _require_regular(arm: Arm, q: FloatArray) -> None:
    """Raise if any state is at (or numerically at) an arm singularity."""
    margin = np.abs(np.sin(q[..., 1]))
    singular = np.flatnonzero(np.atleast_1d(margin < SINGULAR_MARGIN))
    if singular.size:
        index = int(singular[0])
        raise ArmSingularityError(
            f"state {index} is at an arm singularity (|sin q2| < {SINGULAR_MARGIN}): task "
            "rates cannot be mapped to joint rates",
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
    q = _states(q, "q")
    l1, l2 = arm.links[0].length, arm.links[1].length
    k = arm.percussion
    q1 = q[..., 0]
    q12 = q1 + q[..., 1]
    theta = q12 + q[..., 2]
    x = arm.base[0] + l1 * np.cos(q1) + l2 * np.cos(q12) + k * np.cos(theta)
    y = arm.base[1] + l1 * np.sin(q1) + l2 * np.sin(q12) + k * np.sin(theta)
    return np.stack([x, y, theta], axis=-1)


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
    chi = _states(chi, "chi")
    if elbow not in _ELBOW_SIGNS:
        raise InvalidInputError(f"elbow must be 'up' or 'down', got {elbow!r}", argument="elbow")
    sign = _ELBOW_SIGNS[elbow]
    l1, l2 = arm.links[0].length, arm.links[1].length
    k = arm.percussion
    theta = chi[..., 2]
    px = chi[..., 0] - arm.base[0] - k * np.cos(theta)
    py = chi[..., 1] - arm.base[1] - k * np.sin(theta)
    r = np.hypot(px, py)
    outer, inner = l1 + l2, abs(l1 - l2)
    bad = np.flatnonzero(np.atleast_1d((r > outer) | (r < inner) | (r < BASE_CLEARANCE * outer)))
    if bad.size:
        index = int(bad[0])
        distance = float(np.atleast_1d(r)[index])
        raise UnreachablePoseError(
            f"pose {index} is unreachable: joint 3 would be {distance!r} m from the base, "
            f"outside [{inner!r}, {outer!r}] m (or at the base)",
            argument="chi",
        )
    # 2 l1 l2 sin q2 and 2 l1 l2 cos q2, factored so that both stay accurate near the
    # boundary of the annulus (q2 near 0 or pi).
    twice_sin = np.sqrt(np.maximum((outer - r) * (outer + r) * (r - inner) * (r + inner), 0.0))
    twice_cos = (r - l1) * (r + l1) - l2 * l2
    q2 = sign * np.arctan2(twice_sin, twice_cos)
    # q1 = atan2(py, px) - atan2(b, a): rotate p by -atan2(b, a) and take one atan2.
    a = l1 + l2 * np.cos(q2)
    b = l2 * np.sin(q2)
    q1 = np.arctan2(py * a - px * b, px * a + py * b)
    return np.stack([q1, q2, theta - q1 - q2], axis=-1)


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
    q = _states(q, "q")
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
    q = _states(q, "q")
    l1, l2 = arm.links[0].length, arm.links[1].length
    k = arm.percussion
    q1 = q[..., 0]
    q12 = q1 + q[..., 1]
    theta = q12 + q[..., 2]
    jac = np.empty((*q.shape[:-1], 3, 3))
    jac[..., 0, 2] = -k * np.sin(theta)
    jac[..., 0, 1] = jac[..., 0, 2] - l2 * np.sin(q12)
    jac[..., 0, 0] = jac[..., 0, 1] - l1 * np.sin(q1)
    jac[..., 1, 2] = k * np.cos(theta)
    jac[..., 1, 1] = jac[..., 1, 2] + l2 * np.cos(q12)
    jac[..., 1, 0] = jac[..., 1, 1] + l1 * np.cos(q1)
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
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    l1, l2 = arm.links[0].length, arm.links[1].length
    k = arm.percussion
    q1 = q[..., 0]
    q12 = q1 + q[..., 1]
    theta = q12 + q[..., 2]
    w1 = q_dot[..., 0]
    w12 = w1 + q_dot[..., 1]
    w123 = w12 + q_dot[..., 2]
    jac_dot = np.zeros((*q.shape[:-1], 3, 3))
    jac_dot[..., 0, 2] = -k * np.cos(theta) * w123
    jac_dot[..., 0, 1] = jac_dot[..., 0, 2] - l2 * np.cos(q12) * w12
    jac_dot[..., 0, 0] = jac_dot[..., 0, 1] - l1 * np.cos(q1) * w1
    jac_dot[..., 1, 2] = -k * np.sin(theta) * w123
    jac_dot[..., 1, 1] = jac_dot[..., 1, 2] - l2 * np.sin(q12) * w12
    jac_dot[..., 1, 0] = jac_dot[..., 1, 1] - l1 * np.sin(q1) * w1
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
    q = _states(q, "q")
    chi_dot = _matching(chi_dot, "chi_dot", q)
    _require_regular(arm, q)
    q_dot = np.linalg.solve(jacobian(arm, q), chi_dot[..., None])[..., 0]
    return np.asarray(q_dot, dtype=np.float64)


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
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    chi_ddot = _matching(chi_ddot, "chi_ddot", q)
    _require_regular(arm, q)
    drift = np.einsum("...ij,...j->...i", jacobian_dot(arm, q, q_dot), q_dot)
    q_ddot = np.linalg.solve(jacobian(arm, q), (chi_ddot - drift)[..., None])[..., 0]
    return np.asarray(q_ddot, dtype=np.float64)


def mass_matrix(arm: Arm, q: ArrayLike) -> FloatArray:
    """Inertia matrix ``M(q)`` of Appendix A.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.

    Returns
    -------
    M : ndarray, shape (3, 3) or (N, 3, 3), kg m^2
        Symmetric positive definite inertia matrix (it depends on ``q2`` and ``q3``
        only).

    Raises
    ------
    InvalidInputError
        If ``q`` has the wrong shape or is not finite.
    """
    q = _states(q, "q")
    link1, link2, link3 = arm.links
    l1, l2 = link1.length, link2.length
    m1, d1, i1 = link1.mass, link1.com, link1.inertia
    m2, d2, i2 = link2.mass, link2.com, link2.inertia
    m3, d3, i3 = link3.mass, link3.com, link3.inertia
    c2 = np.cos(q[..., 1])
    c3 = np.cos(q[..., 2])
    c23 = np.cos(q[..., 1] + q[..., 2])
    m11 = (
        m1 * d1**2
        + i1
        + m2 * (l1**2 + d2**2 + 2.0 * l1 * d2 * c2)
        + i2
        + m3
        * (l1**2 + l2**2 + d3**2 + 2.0 * l1 * l2 * c2 + 2.0 * l2 * d3 * c3 + 2.0 * l1 * d3 * c23)
        + i3
    )
    m12 = (
        m2 * (d2**2 + l1 * d2 * c2)
        + i2
        + m3 * (l2**2 + d3**2 + l1 * l2 * c2 + 2.0 * l2 * d3 * c3 + l1 * d3 * c23)
        + i3
    )
    m13 = m3 * (d3**2 + l2 * d3 * c3 + l1 * d3 * c23) + i3
    m22 = m2 * d2**2 + i2 + m3 * (l2**2 + d3**2 + 2.0 * l2 * d3 * c3) + i3
    m23 = m3 * (d3**2 + l2 * d3 * c3) + i3
    m33 = np.full_like(c2, m3 * d3**2 + i3)
    return np.stack(
        [
            np.stack([m11, m12, m13], axis=-1),
            np.stack([m12, m22, m23], axis=-1),
            np.stack([m13, m23, m33], axis=-1),
        ],
        axis=-2,
    )


def bias_forces(arm: Arm, q: ArrayLike, q_dot: ArrayLike) -> FloatArray:
    """Centrifugal and Coriolis term ``c(q, q')`` of Appendix A, erratum fixed.

    The last term of ``c2`` is ``m3 l1 d3 q1'^2 sin(q2 + q3)``; the paper prints
    ``q1'``, which is not a torque and disagrees with a Lagrange derivation.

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
    c : ndarray, same shape as ``q``, N m
        ``c(q, q')``, quadratic in ``q'``; ``M(q) q'' + c(q, q')`` is the joint torque.

    Raises
    ------
    InvalidInputError
        If ``q`` or ``q_dot`` is malformed or their shapes differ.
    """
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    link1, link2, link3 = arm.links
    l1, l2 = link1.length, link2.length
    m2, d2 = link2.mass, link2.com
    m3, d3 = link3.mass, link3.com
    w1, w2, w3 = q_dot[..., 0], q_dot[..., 1], q_dot[..., 2]
    s2 = np.sin(q[..., 1])
    s3 = np.sin(q[..., 2])
    s23 = np.sin(q[..., 1] + q[..., 2])
    h2 = (m2 * d2 + m3 * l2) * l1
    h3 = m3 * l2 * d3
    h23 = m3 * l1 * d3
    c1 = (
        -h2 * w2 * (2.0 * w1 + w2) * s2
        - h3 * w3 * (2.0 * w1 + 2.0 * w2 + w3) * s3
        - h23 * (w2 + w3) * (2.0 * w1 + w2 + w3) * s23
    )
    c2 = h2 * w1**2 * s2 - h3 * w3 * (2.0 * w1 + 2.0 * w2 + w3) * s3 + h23 * w1**2 * s23
    c3 = m3 * d3 * (l2 * (w1 + w2) ** 2 * s3 + l1 * w1**2 * s23)
    return np.stack([c1, c2, c3], axis=-1)


def inverse_dynamics(arm: Arm, q: ArrayLike, q_dot: ArrayLike, q_ddot: ArrayLike) -> FloatArray:
    """Joint torques of a motion, ``tau = M(q) q'' + c(q, q')``.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.
    q_dot : array_like, same shape as ``q``, rad/s
        Joint velocities.
    q_ddot : array_like, same shape as ``q``, rad/s^2
        Joint accelerations.

    Returns
    -------
    tau : ndarray, same shape as ``q``, N m
        Torques ``(tau1, tau2, tau3)``. The passive joint needs ``tau3 = 0``: a nonzero
        ``tau3`` means the motion is not feasible for the underactuated arm.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    """
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    q_ddot = _matching(q_ddot, "q_ddot", q)
    inertial = np.einsum("...ij,...j->...i", mass_matrix(arm, q), q_ddot)
    return np.asarray(inertial + bias_forces(arm, q, q_dot), dtype=np.float64)


def forward_dynamics(arm: Arm, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike) -> FloatArray:
    """Joint accelerations under given torques, ``q'' = M(q)^-1 (tau - c(q, q'))``.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.
    q_dot : array_like, same shape as ``q``, rad/s
        Joint velocities.
    tau : array_like, same shape as ``q``, N m
        Joint torques ``(tau1, tau2, tau3)``; ``tau3 = 0`` for the passive arm of
        Section 4.

    Returns
    -------
    q_ddot : ndarray, same shape as ``q``, rad/s^2
        Joint accelerations.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    """
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    tau = _matching(tau, "tau", q)
    rhs = tau - bias_forces(arm, q, q_dot)
    q_ddot = np.linalg.solve(mass_matrix(arm, q), rhs[..., None])[..., 0]
    return np.asarray(q_ddot, dtype=np.float64)
