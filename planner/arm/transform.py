"""Coordinate and input transforms between the arm's task space and the chained form.

Section 4 of the paper maps the task dynamics (67) of the passive-joint arm,

    x'' = cos(theta) alpha1,   y'' = sin(theta) alpha1,   theta'' = alpha2,

to the second-order chained form (1), ``xi1'' = u1, xi2'' = u2, xi3'' = xi2 u1``, by
the coordinate transform (68),

    xi = (x - K, tan(theta), y),

and the input transform (69),

    alpha1 = u1 sec(theta),   alpha2 = u2 cos(theta)^2 - 2 theta'^2 tan(theta),

where ``K`` is the distance from joint 3 to the centre of percussion of link 3
(:attr:`planner.arm.manipulator.Arm.percussion`). Both are singular at
``theta = +-pi/2``: every function that would divide by ``cos(theta)`` requires
``|theta| < pi/2`` (``theta`` is taken literally, not modulo ``2 pi``).

Units: x, y, xi1, xi3 in m; theta in rad; xi2 dimensionless; time in s. Every
function accepts one state or a stack of ``N`` states (leading axis) and returns
arrays with the matching leading shape. The formulas of the inverse of (68) and of the
task acceleration are written once, as ``*_terms`` kernels that take Python floats
(``xp = math``) or arrays (``xp = numpy``); the public functions validate, then call them.
"""

from __future__ import annotations

import math
from numbers import Real
from types import ModuleType
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.core.arguments import finite_array, finite_stack
from planner.errors import InvalidInputError, SingularOrientationError

__all__ = [
    "HALF_PI",
    "Value",
    "alpha_from_u",
    "chained_from_task",
    "orientation_margin",
    "task_acceleration",
    "task_acceleration_terms",
    "task_from_chained",
    "task_state_terms",
    "u_from_alpha",
]

FloatArray = NDArray[np.float64]
"""Array of float64 values."""

Value = TypeVar("Value", float, FloatArray)
"""A Python float (one state) or a float64 array (one entry per state)."""

HALF_PI = 0.5 * math.pi
"""Orientation at which (68) and (69) are singular, rad."""


def _vectors(value: ArrayLike, argument: str, width: int) -> FloatArray:
    """Validate one or a stack of ``width``-vectors and return it as a float64 array."""
    return finite_stack(value, argument, width)


def _shaped(value: ArrayLike, argument: str, shape: tuple[int, ...]) -> FloatArray:
    """Validate a finite array that must have exactly ``shape``."""
    return finite_array(value, argument, shape)


def _percussion(value: float) -> float:
    """Validate the centre-of-percussion distance K."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise InvalidInputError(
            f"percussion must be a number (m), got {value!r}", argument="percussion"
        )
    number = float(value)
    if not (math.isfinite(number) and number > 0.0):
        raise InvalidInputError(
            f"percussion must be positive and finite (m), got {number!r}",
            argument="percussion",
        )
    return number


def _require_chart_orientation(theta: FloatArray, argument: str) -> None:
    """Raise if any orientation is at or beyond the singular ``|theta| = pi/2``."""
    singular = np.flatnonzero(np.atleast_1d(np.abs(theta) >= HALF_PI))
    if singular.size:
        value = float(np.atleast_1d(theta)[int(singular[0])])
        raise SingularOrientationError(
            f"link 3 orientation theta = {value!r} rad: the transforms (68)-(69) need "
            "|theta| < pi/2; plan in a rotated chart (planner.arm.charts) to cross it",
            argument=argument,
        )


def orientation_margin(xi2: ArrayLike) -> FloatArray:
    """``pi/2 - |theta|`` of ``theta = arctan(xi2)`` (68): how far the chart's singularity is, rad.

    Positive for every finite ``xi2`` (the chart never reaches +-pi/2); ``sec(theta)``
    grows as it shrinks.
    """
    return np.asarray(HALF_PI - np.abs(np.arctan(xi2)), dtype=np.float64)


def _cos_squared(xp: ModuleType, xi2: Value) -> Value:
    """``cos(arctan(xi2))^2 = 1 / (1 + xi2^2)``, without overflow for huge ``xi2``."""
    cos2: Value = xp.hypot(1.0, xi2) ** -2
    return cos2


def task_state_terms(
    xp: ModuleType,
    percussion: float,
    xi: tuple[Value, Value, Value],
    xi_dot: tuple[Value, Value, Value],
) -> tuple[Value, Value, Value, Value, Value, Value]:
    """Inverse of (68) and of its derivative, componentwise on floats or on arrays.

    The one implementation behind :func:`task_from_chained` (arrays, ``xp = numpy``) and
    :mod:`planner.arm.pointwise` (Python floats, ``xp = math``). Nothing is validated.

    Parameters
    ----------
    xp : module
        ``math`` or ``numpy``: supplies ``atan`` and ``hypot``.
    percussion : float, m
        K.
    xi, xi_dot : tuple of three float or ndarray, shape (N,)
        ``(xi1, xi2, xi3)`` in m, 1, m and their rates in m/s, 1/s, m/s.

    Returns
    -------
    tuple of six float or ndarray, shape (N,)
        ``(x, y, theta, x', y', theta')``: m, m, rad, m/s, m/s, rad/s.
    """
    xi1, xi2, xi3 = xi
    theta: Value = xp.atan(xi2)
    theta_dot = xi_dot[1] * _cos_squared(xp, xi2)
    return xi1 + percussion, xi3, theta, xi_dot[0], xi_dot[2], theta_dot


def task_acceleration_terms(
    xp: ModuleType, xi2: Value, xi2_dot: Value, u1: Value, u2: Value
) -> tuple[Value, Value, Value]:
    """:func:`task_acceleration` componentwise on floats or arrays (``xp``: ``math`` or ``numpy``).

    Returns
    -------
    tuple of three float or ndarray, shape (N,)
        ``(x'', y'', theta'')`` in m/s^2, m/s^2, rad/s^2.
    """
    cos2 = _cos_squared(xp, xi2)
    theta_ddot = u2 * cos2 - 2.0 * xi2 * xi2_dot * xi2_dot * cos2 * cos2
    return u1, xi2 * u1, theta_ddot


def chained_from_task(
    chi: ArrayLike, chi_dot: ArrayLike, *, percussion: float
) -> tuple[FloatArray, FloatArray]:
    """Coordinate transform (68) and its time derivative.

    Parameters
    ----------
    chi : array_like, shape (3,) or (N, 3)
        Task pose ``(x, y, theta)``: centre of percussion (m) and orientation of link 3
        (rad), with ``|theta| < pi/2``.
    chi_dot : array_like, same shape as ``chi``
        Task velocity ``(x', y', theta')`` in m/s, m/s, rad/s.
    percussion : float, m
        Distance K from joint 3 to the centre of percussion of link 3.

    Returns
    -------
    xi : ndarray, same shape as ``chi``
        ``(x - K, tan(theta), y)``.
    xi_dot : ndarray, same shape as ``chi``
        ``(x', theta' / cos(theta)^2, y')``.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    SingularOrientationError
        If ``|theta| >= pi/2`` (``argument="chi"``).
    """
    chi = _vectors(chi, "chi", 3)
    chi_dot = _shaped(chi_dot, "chi_dot", chi.shape)
    k = _percussion(percussion)
    theta = chi[..., 2]
    _require_chart_orientation(theta, "chi")
    cos_theta = np.cos(theta)
    xi = np.stack([chi[..., 0] - k, np.tan(theta), chi[..., 1]], axis=-1)
    xi_dot = np.stack(
        [chi_dot[..., 0], chi_dot[..., 2] / (cos_theta * cos_theta), chi_dot[..., 1]], axis=-1
    )
    return xi, xi_dot


def task_from_chained(
    xi: ArrayLike, xi_dot: ArrayLike, *, percussion: float
) -> tuple[FloatArray, FloatArray]:
    """Inverse of (68) and of its time derivative.

    Parameters
    ----------
    xi : array_like, shape (3,) or (N, 3)
        Chained-form state ``(xi1, xi2, xi3)`` in m, 1, m.
    xi_dot : array_like, same shape as ``xi``
        Its time derivative, in m/s, 1/s, m/s.
    percussion : float, m
        Distance K from joint 3 to the centre of percussion of link 3.

    Returns
    -------
    chi : ndarray, same shape as ``xi``
        ``(xi1 + K, xi3, arctan(xi2))``, with ``theta`` in ``(-pi/2, pi/2)``.
    chi_dot : ndarray, same shape as ``xi``
        ``(xi1', xi3', xi2' / (1 + xi2^2))``.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    """
    xi = _vectors(xi, "xi", 3)
    xi_dot = _shaped(xi_dot, "xi_dot", xi.shape)
    k = _percussion(percussion)
    x, y, theta, x_dot, y_dot, theta_dot = task_state_terms(
        np,
        k,
        (xi[..., 0], xi[..., 1], xi[..., 2]),
        (xi_dot[..., 0], xi_dot[..., 1], xi_dot[..., 2]),
    )
    chi = np.stack([x, y, theta], axis=-1)
    chi_dot = np.stack([x_dot, y_dot, theta_dot], axis=-1)
    return chi, chi_dot


def task_acceleration(xi: ArrayLike, xi_dot: ArrayLike, u: ArrayLike) -> FloatArray:
    """Task acceleration produced by a chained-form input.

    Differentiating the inverse of (68) along (1) gives

        x'' = u1,   y'' = xi2 u1,
        theta'' = u2 / (1 + xi2^2) - 2 xi2 xi2'^2 / (1 + xi2^2)^2,

    which equals (67) with ``alpha`` from :func:`alpha_from_u`.

    Parameters
    ----------
    xi : array_like, shape (3,) or (N, 3)
        Chained-form state ``(xi1, xi2, xi3)`` in m, 1, m.
    xi_dot : array_like, same shape as ``xi``
        Its time derivative, in m/s, 1/s, m/s.
    u : array_like, shape (2,) or (N, 2)
        Chained-form input ``(u1, u2)`` in m/s^2, 1/s^2.

    Returns
    -------
    chi_ddot : ndarray, same shape as ``xi``
        ``(x'', y'', theta'')`` in m/s^2, m/s^2, rad/s^2.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    """
    xi = _vectors(xi, "xi", 3)
    xi_dot = _shaped(xi_dot, "xi_dot", xi.shape)
    u = _shaped(u, "u", (*xi.shape[:-1], 2))
    terms = task_acceleration_terms(np, xi[..., 1], xi_dot[..., 1], u[..., 0], u[..., 1])
    return np.stack(terms, axis=-1)


def _inputs(
    value: ArrayLike, argument: str, theta: ArrayLike, theta_dot: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Validate an input pair together with its orientation and rate."""
    pair = _vectors(value, argument, 2)
    angle = _shaped(theta, "theta", pair.shape[:-1])
    rate = _shaped(theta_dot, "theta_dot", pair.shape[:-1])
    _require_chart_orientation(angle, "theta")
    return pair, angle, rate


def alpha_from_u(u: ArrayLike, theta: ArrayLike, theta_dot: ArrayLike) -> FloatArray:
    """Input transform (69): task inputs of (67) from chained-form inputs.

    Parameters
    ----------
    u : array_like, shape (2,) or (N, 2)
        Chained-form input ``(u1, u2)`` in m/s^2, 1/s^2.
    theta : array_like, shape () or (N,), rad
        Orientation of link 3, ``|theta| < pi/2``.
    theta_dot : array_like, shape () or (N,), rad/s
        Its rate.

    Returns
    -------
    alpha : ndarray, same shape as ``u``
        ``(u1 sec(theta), u2 cos(theta)^2 - 2 theta'^2 tan(theta))``: linear
        acceleration along link 3 (m/s^2) and angular acceleration (rad/s^2).

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    SingularOrientationError
        If ``|theta| >= pi/2`` (``argument="theta"``).
    """
    pair, angle, rate = _inputs(u, "u", theta, theta_dot)
    cos_theta = np.cos(angle)
    alpha1 = pair[..., 0] / cos_theta
    alpha2 = pair[..., 1] * cos_theta * cos_theta - 2.0 * rate * rate * np.tan(angle)
    return np.stack([alpha1, alpha2], axis=-1)


def u_from_alpha(alpha: ArrayLike, theta: ArrayLike, theta_dot: ArrayLike) -> FloatArray:
    """Inverse of the input transform (69): chained-form inputs from task inputs.

    Parameters
    ----------
    alpha : array_like, shape (2,) or (N, 2)
        Task input ``(alpha1, alpha2)`` of (67), in m/s^2, rad/s^2.
    theta : array_like, shape () or (N,), rad
        Orientation of link 3, ``|theta| < pi/2``.
    theta_dot : array_like, shape () or (N,), rad/s
        Its rate.

    Returns
    -------
    u : ndarray, same shape as ``alpha``
        ``(alpha1 cos(theta), (alpha2 + 2 theta'^2 tan(theta)) / cos(theta)^2)`` in
        m/s^2, 1/s^2.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the shapes differ.
    SingularOrientationError
        If ``|theta| >= pi/2`` (``argument="theta"``).
    """
    pair, angle, rate = _inputs(alpha, "alpha", theta, theta_dot)
    cos_theta = np.cos(angle)
    u1 = pair[..., 0] * cos_theta
    u2 = (pair[..., 1] + 2.0 * rate * rate * np.tan(angle)) / (cos_theta * cos_theta)
    return np.stack([u1, u2], axis=-1)
