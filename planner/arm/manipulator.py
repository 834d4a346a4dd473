"""Planar three-joint arm with a passive third joint (paper Section 4 and Appendix A).

The arm moves in a horizontal plane, so gravity does no work. Joints 1 and 2 are
actuated, joint 3 is passive: the dynamics (66) read ``M(q) q'' + c(q, q') = [tau1,
tau2, 0]``. The task coordinates are ``chi = (x, y, theta)``: ``(x, y)`` is the centre
of percussion of link 3 in the task frame O-XY and ``theta = q1 + q2 + q3`` is the
absolute orientation of link 3. With ``tau3 = 0`` the centre of percussion can only
accelerate along link 3, which is what makes the transform of Section 4 to the
second-order chained form exact (see :mod:`planner.arm.transform`).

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

Kernels
-------
Each formula (inverse kinematics, the Jacobian and its derivative, task-to-joint rates,
``M(q)``, ``c(q, q')``, inverse and forward dynamics) is written once, in a ``*_terms``
function of plain arithmetic on values that are either Python floats or float64
arrays; transcendental functions come from an ``xp`` argument (``math`` or ``numpy``)
or arrive as precomputed sines and cosines (:func:`angle_terms`). The public functions
validate their arguments, then call the kernels on arrays with ``xp = numpy``;
:mod:`planner.arm.pointwise` calls the same kernels on floats with ``xp = math``. Kernels
validate nothing and read the arm from :attr:`Arm.constants`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from numbers import Real
from types import ModuleType
from typing import Literal, NamedTuple, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.core.arguments import finite_stack
from planner.errors import ArmSingularityError, InvalidInputError, UnreachablePoseError

__all__ = [
    "BASE_CLEARANCE",
    "BASE_POINT",
    "DEFAULT_BASE",
    "DEFAULT_LINK",
    "ELBOWS",
    "JOINT2_POINT",
    "JOINT3_POINT",
    "PAPER_LINK3",
    "PERCUSSION_POINT",
    "SINGULAR_MARGIN",
    "TIP_POINT",
    "AngleTerms",
    "Arm",
    "ArmConstants",
    "Elbow",
    "Link",
    "MassTerms",
    "Triple",
    "Value",
    "angle_terms",
    "arm_points",
    "bias_forces",
    "bias_terms",
    "check_elbow",
    "elbow_of",
    "elbow_sign",
    "elbow_terms",
    "forward_dynamics",
    "forward_dynamics_terms",
    "inverse_dynamics",
    "inverse_dynamics_terms",
    "jacobian",
    "jacobian_dot",
    "jacobian_dot_terms",
    "jacobian_terms",
    "joint_acceleration_terms",
    "joint_accelerations",
    "joint_angles",
    "joint_rate_terms",
    "joint_velocities",
    "mass_bias_terms",
    "mass_matrix",
    "mass_matrix_terms",
    "reach",
    "reach_message",
    "singularity_margin",
    "task_pose",
    "unreachable",
    "wrist_terms",
]

FloatArray = NDArray[np.float64]
"""Array of float64 values."""

Value = TypeVar("Value", float, FloatArray)
"""What a kernel computes on: a Python float (one state) or a float64 array (one entry
per state)."""

Elbow = Literal["up", "down"]
"""Inverse-kinematics branch: ``"down"`` is ``q2 >= 0``, ``"up"`` is ``q2 <= 0``."""

SINGULAR_MARGIN = 1e-9
"""Smallest ``|sin q2|`` at which task rates are mapped to joint rates: below it the
Jacobian's condition number exceeds about 1e9 and the joint rates carry no accuracy."""

BASE_CLEARANCE = 1e-9
"""Joint 3 nearer the base than this fraction of ``l1 + l2`` counts as at the base, where
``q1`` is undefined: so close, roundoff alone would decide ``q1``."""

ELBOWS: tuple[Elbow, Elbow] = ("up", "down")
"""The two inverse-kinematics branches."""

_ELBOW_SIGNS: dict[str, float] = {"up": -1.0, "down": 1.0}
"""Sign of ``q2`` (and of ``sin q2``) on each branch: the one table of the convention."""


def check_elbow(elbow: object, argument: str = "elbow") -> Elbow:
    """``elbow`` if it is ``"up"`` or ``"down"``, else InvalidInputError on ``argument``."""
    if elbow in ELBOWS:
        return elbow
    raise InvalidInputError(f"elbow must be 'up' or 'down', got {elbow!r}", argument=argument)


def elbow_sign(elbow: Elbow) -> float:
    """Sign of ``q2`` on the branch: +1 for ``"down"``, -1 for ``"up"`` (checked)."""
    return _ELBOW_SIGNS[check_elbow(elbow)]


def elbow_of(sin_q2: float) -> Elbow:
    """The branch a configuration with this ``sin q2`` is on (``"up"`` for ``<= 0``)."""
    return "down" if sin_q2 > 0 else "up"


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


class ArmConstants(NamedTuple):
    """The arm's parameters as plain floats, as the kernels read them.

    Lengths ``l1, l2`` (m), percussion distance ``k`` (m), base ``base_x, base_y`` (m),
    and per link ``i``: mass ``m_i`` (kg), centre-of-mass distance ``d_i`` (m) and
    inertia ``I_i`` (kg m^2). Get it from :attr:`Arm.constants`.
    """

    l1: float
    l2: float
    k: float
    base_x: float
    base_y: float
    m1: float
    d1: float
    i1: float
    m2: float
    d2: float
    i2: float
    m3: float
    d3: float
    i3: float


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

    @cached_property
    def constants(self) -> ArmConstants:
        """The parameters as one tuple of floats for the kernels (computed once)."""
        link1, link2, link3 = self.links
        return ArmConstants(
            l1=link1.length,
            l2=link2.length,
            k=self.percussion,
            base_x=self.base[0],
            base_y=self.base[1],
            m1=link1.mass,
            d1=link1.com,
            i1=link1.inertia,
            m2=link2.mass,
            d2=link2.com,
            i2=link2.inertia,
            m3=link3.mass,
            d3=link3.com,
            i3=link3.inertia,
        )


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
    q = _states(q, "q")
    points, theta = _arm_points(arm, q)
    centre = points[..., PERCUSSION_POINT, :]
    return np.stack([centre[..., 0], centre[..., 1], theta], axis=-1)


BASE_POINT, JOINT2_POINT, JOINT3_POINT, PERCUSSION_POINT, TIP_POINT = range(5)
"""Rows of :func:`arm_points`: base (joint 1), joint 2, joint 3, centre of percussion of
link 3 and tip of link 3."""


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
    return _arm_points(arm, _states(q, "q"))[0]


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
    chi = _states(chi, "chi")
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
    x_row, y_row = jacobian_terms(arm.constants, _angle_terms_of(q))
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
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    x_row, y_row = jacobian_dot_terms(arm.constants, _angle_terms_of(q), _rates_of(q_dot))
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
    q = _states(q, "q")
    chi_dot = _matching(chi_dot, "chi_dot", q)
    _require_nonsingular_arm(q)
    rates = joint_rate_terms(arm.constants, _angle_terms_of(q), _rates_of(chi_dot))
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
    q = _states(q, "q")
    q_dot = _matching(q_dot, "q_dot", q)
    chi_ddot = _matching(chi_ddot, "chi_ddot", q)
    _require_nonsingular_arm(q)
    accelerations = joint_acceleration_terms(
        arm.constants, _angle_terms_of(q), _rates_of(q_dot), _rates_of(chi_ddot)
    )
    return np.stack(accelerations, axis=-1)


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
    q2, q3 = q[..., 1], q[..., 2]
    m11, m12, m13, m22, m23, m33 = mass_matrix_terms(
        arm.constants, np.cos(q2), np.cos(q3), np.cos(q2 + q3)
    )
    return np.stack(
        [
            np.stack([m11, m12, m13], axis=-1),
            np.stack([m12, m22, m23], axis=-1),
            np.stack([m13, m23, np.full_like(m22, m33)], axis=-1),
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
    q2, q3 = q[..., 1], q[..., 2]
    c = bias_terms(arm.constants, (np.sin(q2), np.sin(q3), np.sin(q2 + q3)), _rates_of(q_dot))
    return np.stack(c, axis=-1)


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
    inertia, bias = mass_bias_terms(np, arm.constants, _rates_of(q), _rates_of(q_dot))
    return np.stack(inverse_dynamics_terms(inertia, bias, _rates_of(q_ddot)), axis=-1)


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
    inertia, bias = mass_bias_terms(np, arm.constants, _rates_of(q), _rates_of(q_dot))
    return np.stack(forward_dynamics_terms(inertia, bias, _rates_of(tau)), axis=-1)


# Kernels: the formulas, written once for Python floats (xp = math) and arrays (xp = numpy).

Triple = tuple[Value, Value, Value]
"""Three components of one vector (or three arrays, one entry per state)."""

AngleTerms = tuple[Value, Value, Value, Value, Value, Value, Value]
"""``(sin q1, cos q1, sin q12, cos q12, sin theta, cos theta, sin q2)`` of
:func:`angle_terms`, with ``q12 = q1 + q2`` and ``theta = q12 + q3``."""

MassTerms = tuple[Value, Value, Value, Value, Value, float]
"""``(M11, M12, M13, M22, M23, M33)`` of the symmetric inertia matrix, kg m^2; ``M33``
is constant."""


def angle_terms(xp: ModuleType, q1: Value, q2: Value, q3: Value) -> AngleTerms[Value]:
    """Sines and cosines of the links' absolute angles, as the kinematic kernels take them.

    Parameters
    ----------
    xp : module
        ``math`` (floats) or ``numpy`` (arrays).
    q1, q2, q3 : float or ndarray, shape (N,), rad
        Joint angles.

    Returns
    -------
    AngleTerms
    """
    q12 = q1 + q2
    theta = q12 + q3
    return (
        xp.sin(q1),
        xp.cos(q1),
        xp.sin(q12),
        xp.cos(q12),
        xp.sin(theta),
        xp.cos(theta),
        xp.sin(q2),
    )


def _angle_terms_of(q: FloatArray) -> AngleTerms[FloatArray]:
    """:func:`angle_terms` of a state (stack), shape (3,) or (N, 3)."""
    return angle_terms(np, q[..., 0], q[..., 1], q[..., 2])


def _rates_of(v: FloatArray) -> Triple[FloatArray]:
    """The three components of a vector (stack), shape (3,) or (N, 3)."""
    return v[..., 0], v[..., 1], v[..., 2]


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


def mass_matrix_terms(arm: ArmConstants, c2: Value, c3: Value, c23: Value) -> MassTerms[Value]:
    """Entries of ``M(q)`` (Appendix A) from ``cos q2``, ``cos q3`` and ``cos(q2 + q3)``."""
    l1, l2 = arm.l1, arm.l2
    m1, d1, i1 = arm.m1, arm.d1, arm.i1
    m2, d2, i2 = arm.m2, arm.d2, arm.i2
    m3, d3, i3 = arm.m3, arm.d3, arm.i3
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
    m33 = m3 * d3**2 + i3
    return m11, m12, m13, m22, m23, m33


def bias_terms(arm: ArmConstants, sines: Triple[Value], q_dot: Triple[Value]) -> Triple[Value]:
    """``c(q, q')`` of Appendix A (erratum fixed), N m, from ``sin q2``, ``sin q3`` and
    ``sin(q2 + q3)`` and the joint rates."""
    l1, l2 = arm.l1, arm.l2
    m2, d2 = arm.m2, arm.d2
    m3, d3 = arm.m3, arm.d3
    s2, s3, s23 = sines
    w1, w2, w3 = q_dot
    w1_sq = w1 * w1
    w12 = w1 + w2
    h2 = (m2 * d2 + m3 * l2) * l1
    h3 = m3 * l2 * d3
    h23 = m3 * l1 * d3
    c1 = (
        -h2 * w2 * (2.0 * w1 + w2) * s2
        - h3 * w3 * (2.0 * w1 + 2.0 * w2 + w3) * s3
        - h23 * (w2 + w3) * (2.0 * w1 + w2 + w3) * s23
    )
    c2 = h2 * w1_sq * s2 - h3 * w3 * (2.0 * w1 + 2.0 * w2 + w3) * s3 + h23 * w1_sq * s23
    c3 = m3 * d3 * (l2 * (w12 * w12) * s3 + l1 * w1_sq * s23)
    return c1, c2, c3


def mass_bias_terms(
    xp: ModuleType, arm: ArmConstants, q: Triple[Value], q_dot: Triple[Value]
) -> tuple[MassTerms[Value], Triple[Value]]:
    """:func:`mass_matrix_terms` and :func:`bias_terms` at a state ``(q, q')`` (rad, rad/s)."""
    q2, q3 = q[1], q[2]
    q23 = q2 + q3
    inertia = mass_matrix_terms(arm, xp.cos(q2), xp.cos(q3), xp.cos(q23))
    bias = bias_terms(arm, (xp.sin(q2), xp.sin(q3), xp.sin(q23)), q_dot)
    return inertia, bias


def inverse_dynamics_terms(
    inertia: MassTerms[Value], bias: Triple[Value], q_ddot: Triple[Value]
) -> Triple[Value]:
    """``tau = M q'' + c``, N m, from :func:`mass_matrix_terms` and :func:`bias_terms`."""
    m11, m12, m13, m22, m23, m33 = inertia
    a1, a2, a3 = q_ddot
    return (
        m11 * a1 + m12 * a2 + m13 * a3 + bias[0],
        m12 * a1 + m22 * a2 + m23 * a3 + bias[1],
        m13 * a1 + m23 * a2 + m33 * a3 + bias[2],
    )


def forward_dynamics_terms(
    inertia: MassTerms[Value], bias: Triple[Value], tau: Triple[Value]
) -> Triple[Value]:
    """``q'' = M^-1 (tau - c)``, rad/s^2, by an ``L D L^T`` factorisation of ``M``.

    ``M`` is symmetric positive definite, so the factorisation needs no pivoting.
    """
    m11, m12, m13, m22, m23, m33 = inertia
    r1, r2, r3 = tau[0] - bias[0], tau[1] - bias[1], tau[2] - bias[2]
    l21 = m12 / m11
    l31 = m13 / m11
    d2 = m22 - l21 * m12
    l32 = (m23 - l31 * m12) / d2
    d3 = m33 - l31 * m13 - l32 * l32 * d2
    y2 = r2 - l21 * r1
    y3 = r3 - l31 * r1 - l32 * y2
    a3 = y3 / d3
    a2 = y2 / d2 - l32 * a3
    a1 = r1 / m11 - l21 * a2 - l31 * a3
    return a1, a2, a3
