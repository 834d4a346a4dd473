"""Planar three-joint arm with a passive third joint (paper Section 4 and Appendix A): the
model (links, their constants, the conventions) and what its kernels share. Its
kinematics are :mod:`planner.arm.kinematics`, its dynamics :mod:`planner.arm.dynamics`.

By default the arm moves in a horizontal plane without friction, as in the paper.
Joints 1 and 2 are actuated, joint 3 is passive: the dynamics (66) read ``M(q) q'' +
c(q, q') = [tau1, tau2, 0]``. An arm may add gravity in its plane (:attr:`Arm.gravity`)
and friction at its joints (:attr:`Link.damping`, :attr:`Link.friction`); the dynamics
then read ``M(q) q'' + c(q, q') + g(q) + D q' + F(q') = [tau1, tau2, 0]`` (see
:func:`planner.arm.dynamics.load_terms`), and the chained form no longer holds exactly:
plans are then corrected (:mod:`planner.arm.correction`). The task coordinates are
``chi = (x, y, theta)``: ``(x, y)`` is the centre of percussion of link 3 in the task
frame O-XY and ``theta = q1 + q2 + q3`` is the absolute orientation of link 3. With
``tau3 = 0`` (and no load on joint 3) the centre of percussion can only accelerate along
link 3, which is what makes the transform of Section 4 to the second-order chained form
exact (see :mod:`planner.arm.transform`).

Conventions
-----------
Angles are in rad, lengths in m, masses in kg, inertias in kg m^2, torques in N m and
time in s. Joint angles are relative: ``q1`` is link 1 from the task frame's X axis,
``q2`` link 2 from link 1 and ``q3`` link 3 from link 2, all counter-clockwise
positive. Every function accepts one state, shape ``(3,)``, or a stack of ``N``
states, shape ``(N, 3)``, and returns arrays with the matching leading shape.

Elbow convention of :func:`~planner.arm.kinematics.joint_angles`: ``"down"`` is the branch with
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
from planner.errors import InvalidInputError

__all__ = [
    "BASE_CLEARANCE",
    "BASE_POINT",
    "DEFAULT_BASE",
    "DEFAULT_LINK",
    "ELBOWS",
    "FIRST_LOAD_PARAMETER",
    "JOINT2_POINT",
    "JOINT3_POINT",
    "PAPER_LINK3",
    "PARAMETER_COUNT",
    "PERCUSSION_POINT",
    "SINGULAR_MARGIN",
    "STICTION_RATE",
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
    "angle_terms_of",
    "check_elbow",
    "components",
    "elbow_of",
    "elbow_sign",
    "has_load",
    "matching_stack",
    "planar_inertia",
    "state_stack",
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
    damping : float, N m s/rad, default 0
        Viscous friction at the link's joint: the torque ``damping * q_i'`` opposes the
        joint's relative rate. Must be non-negative.
    friction : float, N m, default 0
        Coulomb friction at the link's joint, smoothed: the torque ``friction *
        tanh(q_i' / STICTION_RATE)`` opposes the joint's relative rate (see
        :data:`STICTION_RATE`). Must be non-negative.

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
    damping: float = 0.0
    friction: float = 0.0

    def __post_init__(self) -> None:
        for name in ("length", "mass", "com", "inertia", "damping", "friction"):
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
        for name in ("inertia", "damping", "friction"):
            if getattr(self, name) < 0.0:
                raise InvalidInputError(
                    f"{name} must be non-negative, got {getattr(self, name)!r}", argument=name
                )


def planar_inertia(inertia: ArrayLike, rpy: ArrayLike | None = None) -> float:
    """A link's :attr:`Link.inertia` from a 3-D inertia tensor in a rotated frame.

    The tensor is about the link's centre of mass, in a frame rotated from the link's
    frame by ``rpy`` (URDF's ``<inertial><origin rpy>``); the planar arm turns about the
    link frame's z axis, so its inertia is the zz component of the tensor rotated into
    the link frame, ``(R I R^T)[2, 2]``. Validates the shapes only (no finiteness check).

    Parameters
    ----------
    inertia : array_like, shape (3, 3)
        Symmetric inertia tensor ``I``, kg m^2.
    rpy : array_like, shape (3,), optional
        Roll, pitch and yaw of the tensor's frame in the link frame, rad, about fixed
        axes: ``R = Rz(yaw) Ry(pitch) Rx(roll)``. None: the frames coincide (``R = 1``).

    Returns
    -------
    float
        kg m^2.

    Raises
    ------
    InvalidInputError
        ``inertia`` not of shape (3, 3) or ``rpy`` not of shape (3,).
    """
    tensor = np.asarray(inertia, dtype=np.float64)
    if tensor.shape != (3, 3):
        raise InvalidInputError(
            f"inertia must have shape (3, 3), got {tensor.shape}", argument="inertia"
        )
    if rpy is not None:
        angles = np.asarray(rpy, dtype=np.float64)
        if angles.shape != (3,):
            raise InvalidInputError(f"rpy must have shape (3,), got {angles.shape}", argument="rpy")
        r, p, y = (float(v) for v in angles)
        cr, sr = math.cos(r), math.sin(r)
        cp, sp = math.cos(p), math.sin(p)
        cy, sy = math.cos(y), math.sin(y)
        rotation = np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )
        tensor = rotation @ tensor @ rotation.T
    return float(tensor[2, 2])


class ArmConstants(NamedTuple):
    """The arm's parameters as plain floats, as the kernels read them.

    Lengths ``l1, l2`` (m), percussion distance ``k`` (m), base ``base_x, base_y`` (m),
    and per link ``i``: mass ``m_i`` (kg), centre-of-mass distance ``d_i`` (m) and
    inertia ``I_i`` (kg m^2); then per joint viscous friction ``b_i`` (N m s/rad) and
    Coulomb friction ``f_i`` (N m), and the in-plane gravity ``gx, gy`` (m/s^2). Get it
    from :attr:`Arm.constants`.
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
    b1: float
    b2: float
    b3: float
    f1: float
    f2: float
    f3: float
    gx: float
    gy: float


PARAMETER_COUNT = len(ArmConstants._fields)
"""Length of :class:`ArmConstants` as an array (the kernels' params vector): 22."""
FIRST_LOAD_PARAMETER = ArmConstants._fields.index("b1")
"""Index of ``b1`` in :class:`ArmConstants` (14): the loads (friction, gravity) follow."""


STICTION_RATE = 1e-2
"""v_s, rad/s: Coulomb friction is ``f tanh(q'/v_s)``, smooth (for the integrators and the
linearisation) and within 1 - tanh(5) = 1.8e-4 of ``f sign(q')`` above 0.05 rad/s."""


def has_load(arm: ArmConstants) -> bool:
    """Whether the arm has gravity or friction (the terms ``g + D q' + F`` are not all
    zero); without, the kernels add nothing, so results stay bit for bit."""
    return (
        arm.b1 != 0.0
        or arm.b2 != 0.0
        or arm.b3 != 0.0
        or arm.f1 != 0.0
        or arm.f2 != 0.0
        or arm.f3 != 0.0
        or arm.gx != 0.0
        or arm.gy != 0.0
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
    gravity : tuple of two float, m/s^2, default (0, 0)
        ``(gx, gy)``: the acceleration of gravity projected on the arm's plane, in the
        task frame. A plane tilted by ``alpha`` from horizontal has ``|g| = 9.81 sin
        alpha``, pointing down the slope.

    Raises
    ------
    InvalidInputError
        If ``links`` is not three :class:`Link`, or ``base`` or ``gravity`` not two finite
        numbers.
    """

    links: tuple[Link, Link, Link] = (DEFAULT_LINK, DEFAULT_LINK, PAPER_LINK3)
    base: tuple[float, float] = DEFAULT_BASE
    gravity: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        links = self.links
        if (
            not isinstance(links, tuple)
            or len(links) != 3
            or not all(isinstance(link, Link) for link in links)
        ):
            raise InvalidInputError("links must be a tuple of three Link", argument="links")
        for name, unit in (("base", "m"), ("gravity", "m/s^2")):
            pair = getattr(self, name)
            if (
                not isinstance(pair, tuple | list)
                or len(pair) != 2
                or not all(isinstance(v, Real) and not isinstance(v, bool) for v in pair)
                or not all(math.isfinite(float(v)) for v in pair)
            ):
                raise InvalidInputError(
                    f"{name} must be two finite numbers ({unit}), got {pair!r}", argument=name
                )
            object.__setattr__(self, name, (float(pair[0]), float(pair[1])))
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
            b1=link1.damping,
            b2=link2.damping,
            b3=link3.damping,
            f1=link1.friction,
            f2=link2.friction,
            f3=link3.friction,
            gx=self.gravity[0],
            gy=self.gravity[1],
        )


def state_stack(value: ArrayLike, argument: str) -> FloatArray:
    """Validate one or a stack of 3-vectors and return it as a float64 array."""
    return finite_stack(value, argument, 3)


def matching_stack(value: ArrayLike, argument: str, like: FloatArray) -> FloatArray:
    """Validate a 3-vector (stack) that must have the same shape as ``like``."""
    array = state_stack(value, argument)
    if array.shape != like.shape:
        raise InvalidInputError(
            f"{argument} must have shape {like.shape}, got {array.shape}", argument=argument
        )
    return array


BASE_POINT, JOINT2_POINT, JOINT3_POINT, PERCUSSION_POINT, TIP_POINT = range(5)
"""Rows of :func:`arm_points`: base (joint 1), joint 2, joint 3, centre of percussion of
link 3 and tip of link 3."""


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


def angle_terms_of(q: FloatArray) -> AngleTerms[FloatArray]:
    """:func:`angle_terms` of a state (stack), shape (3,) or (N, 3)."""
    return angle_terms(np, q[..., 0], q[..., 1], q[..., 2])


def components(v: FloatArray) -> Triple[FloatArray]:
    """The three components of a vector (stack), shape (3,) or (N, 3)."""
    return v[..., 0], v[..., 1], v[..., 2]
