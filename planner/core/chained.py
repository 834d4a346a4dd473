"""The second-order chained form and its exact response to sinusoidal inputs.

The system (paper eq. (1)) is::

    xi1'' = u1,   xi2'' = u2,   xi3'' = xi2 * u1

with state ``z = (xi1, xi2, xi3, xi1', xi2', xi3')``. Over a segment on which each
input is ``u_i(tau) = A_i sin(omega tau) + B_i cos(omega tau)`` (``tau`` the time since
the segment started) the response is a finite sum of ``tau^k``, ``sin``/``cos`` of
``omega tau`` and of ``2 omega tau``; :func:`propagate` evaluates it in closed form, through
:func:`response`, which also serves single samples as Python floats.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "STATE_DIM",
    "Value",
    "dynamics",
    "dynamics_terms",
    "jacobians",
    "propagate",
    "propagate_period",
    "response",
]

FloatArray = NDArray[np.float64]

Value = TypeVar("Value", float, FloatArray)
"""A Python float (one sample) or a float64 array (a stack of samples)."""

STATE_DIM = 6
"""Length of the state z = (xi, xi')."""


def dynamics(z: FloatArray, u: FloatArray) -> FloatArray:
    """Right-hand side dz/dt of the chained form.

    Parameters
    ----------
    z : ndarray, shape (6,)
        State (xi1, xi2, xi3, xi1', xi2', xi3').
    u : ndarray, shape (2,)
        Inputs (u1, u2), in the units of xi'' (per s^2).

    Returns
    -------
    ndarray, shape (6,)
    """
    _, x2, _, v1, v2, v3 = z.tolist()
    u1, u2 = u.tolist()
    return np.array(dynamics_terms(x2, v1, v2, v3, u1, u2))


def dynamics_terms(
    xi2: Value, v1: Value, v2: Value, v3: Value, u1: Value, u2: Value
) -> tuple[Value, Value, Value, Value, Value, Value]:
    """:func:`dynamics` on floats (or on arrays, elementwise): ``(xi1', xi2', xi3', u1,
    u2, xi2 u1)`` from xi2, xi', u."""
    return (v1, v2, v3, u1, u2, xi2 * u1)


def jacobians(z: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact ``A`` (n, 6, 6) and ``B`` (n, 6, 2) of :func:`dynamics` along states ``z``
    (n, 6) and inputs ``u`` (n, 2).

    ``xi3'' = xi2 u1`` gives ``d xi3''/d xi2 = u1`` and ``d xi3''/d u1 = xi2``.
    """
    n = z.shape[0]
    a = np.zeros((n, 6, 6))
    a[:, 0, 3] = a[:, 1, 4] = a[:, 2, 5] = 1.0
    a[:, 5, 1] = u[:, 0]
    b = np.zeros((n, 6, 2))
    b[:, 3, 0] = 1.0
    b[:, 4, 1] = 1.0
    b[:, 5, 0] = z[:, 1]
    return a, b


def propagate(
    xi0: FloatArray,
    xi_dot0: FloatArray,
    sin_coef: FloatArray,
    cos_coef: FloatArray,
    omega: float,
    tau: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact state and input at ``tau`` after the start of a sinusoidal segment.

    Every argument broadcasts along a leading sample axis of length N, so samples that
    belong to different segments are evaluated in one call.

    Parameters
    ----------
    xi0, xi_dot0 : ndarray, shape (N, 3)
        Position and velocity at the start of the segment.
    sin_coef, cos_coef : ndarray, shape (N, 2)
        ``A`` and ``B`` of ``u_i = A_i sin(omega tau) + B_i cos(omega tau)``, per s^2.
    omega : float
        Angular frequency, rad/s (> 0).
    tau : ndarray, shape (N,)
        Time since the start of the segment, s.

    Returns
    -------
    xi, xi_dot : ndarray, shape (N, 3)
    u : ndarray, shape (N, 2)
    """
    wt = omega * tau
    return _response(xi0, xi_dot0, sin_coef, cos_coef, omega, tau, np.sin(wt), np.cos(wt))


def propagate_period(
    xi0: FloatArray, xi_dot0: FloatArray, sin_coef: FloatArray, cos_coef: FloatArray, omega: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`propagate` over exactly one period ``2 pi / omega``.

    Uses ``sin = 0`` and ``cos = 1`` exactly at the period's end instead of the rounded
    ``sin(2 pi)``, so quantities that return over a period return to the last digit.
    """
    n = xi0.shape[0]
    tau = np.full(n, 2.0 * np.pi / omega)
    return _response(xi0, xi_dot0, sin_coef, cos_coef, omega, tau, np.zeros(n), np.ones(n))


def _response(
    xi0: FloatArray,
    xi_dot0: FloatArray,
    sin_coef: FloatArray,
    cos_coef: FloatArray,
    omega: float,
    tau: FloatArray,
    s: FloatArray,
    c: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`propagate` given ``s = sin(omega tau)`` and ``c = cos(omega tau)``."""
    xi1, xi2, xi3, xi1_dot, xi2_dot, xi3_dot, u1, u2 = response(
        (xi0[:, 0], xi0[:, 1], xi0[:, 2], xi_dot0[:, 0], xi_dot0[:, 1], xi_dot0[:, 2]),
        (sin_coef[:, 0], sin_coef[:, 1], cos_coef[:, 0], cos_coef[:, 1]),
        omega,
        tau,
        s,
        c,
    )
    xi = np.stack([xi1, xi2, xi3], axis=-1)
    xi_dot = np.stack([xi1_dot, xi2_dot, xi3_dot], axis=-1)
    u = np.stack([u1, u2], axis=-1)
    return xi, xi_dot, u


def response(
    z0: tuple[Value, Value, Value, Value, Value, Value],
    coefficients: tuple[Value, Value, Value, Value],
    omega: float,
    tau: Value,
    s: Value,
    c: Value,
) -> tuple[Value, Value, Value, Value, Value, Value, Value, Value]:
    """Closed-form state and input of a sinusoidal segment, on floats or on arrays.

    The one implementation of the response: :func:`propagate` calls it on arrays (one
    entry per sample) and :mod:`planner.arm.pointwise` on Python floats. Only ``+ - * /``
    are used, so either kind of value gives the same digits.

    Parameters
    ----------
    z0 : tuple of six float or ndarray, shape (N,)
        ``(xi1, xi2, xi3, xi1', xi2', xi3')`` at the start of the segment.
    coefficients : tuple of four float or ndarray, shape (N,)
        ``(A1, A2, B1, B2)`` of ``u_i = A_i sin(omega tau) + B_i cos(omega tau)``,
        per s^2.
    omega : float
        Angular frequency, rad/s (> 0).
    tau : float or ndarray, shape (N,)
        Time since the start of the segment, s.
    s, c : float or ndarray, shape (N,)
        ``sin(omega tau)`` and ``cos(omega tau)`` (exactly 0 and 1 after one period in
        :func:`propagate_period`).

    Returns
    -------
    tuple of eight float or ndarray, shape (N,)
        ``(xi1, xi2, xi3, xi1', xi2', xi3', u1, u2)`` at ``tau``.
    """
    x1, x2, x3, v1, v2, v3 = z0
    a1, a2, b1, b2 = coefficients
    w = omega
    w_2, w_3 = w**2, w**3  # the same floats as spelled out in each term
    s2, c2 = 2.0 * s * c, 1.0 - 2.0 * s * s

    # Single and double integrals from 0 of sin(w t) and cos(w t).
    i1_s, i2_s = (1.0 - c) / w, tau / w - s / w_2
    i1_c, i2_c = s / w, (1.0 - c) / w_2

    u1 = a1 * s + b1 * c
    u2 = a2 * s + b2 * c
    xi1_dot = v1 + a1 * i1_s + b1 * i1_c
    xi1 = x1 + v1 * tau + a1 * i2_s + b1 * i2_c
    xi2_dot = v2 + a2 * i1_s + b2 * i1_c
    xi2 = x2 + v2 * tau + a2 * i2_s + b2 * i2_c

    # xi2 = p0 + p1 tau + ps sin + pc cos, so xi2*u1 is a sum of the terms below.
    p0 = x2 + b2 / w_2
    p1 = v2 + a2 / w
    ps = -a2 / w_2
    pc = -b2 / w_2
    k_s = p0 * a1  # sin(w t)
    k_c = p0 * b1  # cos(w t)
    k_ts = p1 * a1  # t sin(w t)
    k_tc = p1 * b1  # t cos(w t)
    k_1 = 0.5 * (ps * a1 + pc * b1)  # constant
    k_c2 = 0.5 * (pc * b1 - ps * a1)  # cos(2 w t)
    k_s2 = 0.5 * (ps * b1 + pc * a1)  # sin(2 w t)

    i1_ts, i2_ts = -tau * c / w + s / w_2, -tau * s / w_2 + 2.0 * (1.0 - c) / w_3
    i1_tc = tau * s / w + (c - 1.0) / w_2
    i2_tc = -tau * c / w_2 + 2.0 * s / w_3 - tau / w_2
    i1_c2, i2_c2 = s2 / (2.0 * w), (1.0 - c2) / (4.0 * w_2)
    i1_s2, i2_s2 = (1.0 - c2) / (2.0 * w), tau / (2.0 * w) - s2 / (4.0 * w_2)

    xi3_dot = v3 + (
        k_s * i1_s
        + k_c * i1_c
        + k_ts * i1_ts
        + k_tc * i1_tc
        + k_1 * tau
        + k_c2 * i1_c2
        + k_s2 * i1_s2
    )
    xi3 = (
        x3
        + v3 * tau
        + (
            k_s * i2_s
            + k_c * i2_c
            + k_ts * i2_ts
            + k_tc * i2_tc
            + k_1 * 0.5 * (tau * tau)
            + k_c2 * i2_c2
            + k_s2 * i2_s2
        )
    )
    return xi1, xi2, xi3, xi1_dot, xi2_dot, xi3_dot, u1, u2
