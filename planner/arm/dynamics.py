"""The arm's dynamics (66), ``M(q) q'' + c(q, q') = (tau1, tau2, 0)``: Appendix A's
inertia matrix and bias forces (the ``c2`` erratum fixed, docs/errata.md), inverse and
forward dynamics. Conventions and the kernel rule: :mod:`planner.arm.manipulator`.

With gravity in the plane or friction at the joints (:attr:`Arm.gravity`,
:attr:`Link.damping`, :attr:`Link.friction`) the dynamics read

    M(q) q'' + c(q, q') + g(q) + D q' + F(q') = (tau1, tau2, 0),

with ``g = dV/dq`` of the potential ``V = -sum_i m_i (gx, gy) . p_ci`` (``p_ci`` the
centre of mass of link ``i``), ``D = diag(b1, b2, b3)`` and ``F_i = f_i tanh(q_i' /
v_s)`` (:data:`~planner.arm.manipulator.STICTION_RATE`), all on the joints' relative
rates: :func:`load_terms`. Inverse and forward dynamics include them; without gravity
and friction nothing is added (:func:`~planner.arm.manipulator.has_load` guards the
sum), so the results are the frictionless ones bit for bit.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.manipulator import (
    STICTION_RATE,
    Arm,
    ArmConstants,
    MassTerms,
    Triple,
    Value,
    components,
    has_load,
    matching_stack,
    state_stack,
)

__all__ = [
    "bias_forces",
    "bias_terms",
    "forward_dynamics",
    "forward_dynamics_terms",
    "inverse_dynamics",
    "inverse_dynamics_terms",
    "joint_loads",
    "lateral_terms",
    "load_terms",
    "mass_bias_terms",
    "mass_matrix",
    "mass_matrix_terms",
]

FloatArray = NDArray[np.float64]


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
    q = state_stack(q, "q")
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
    q = state_stack(q, "q")
    q_dot = matching_stack(q_dot, "q_dot", q)
    q2, q3 = q[..., 1], q[..., 2]
    c = bias_terms(arm.constants, (np.sin(q2), np.sin(q3), np.sin(q2 + q3)), components(q_dot))
    return np.stack(c, axis=-1)


def joint_loads(arm: Arm, q: ArrayLike, q_dot: ArrayLike) -> FloatArray:
    """Gravity and friction torques ``g(q) + D q' + F(q')`` (module docstring), N m.

    Parameters
    ----------
    arm : Arm
    q : array_like, shape (3,) or (N, 3), rad
    q_dot : array_like, same shape as ``q``, rad/s

    Returns
    -------
    ndarray, same shape as ``q``, N m
        Zero for an arm without gravity and friction.

    Raises
    ------
    InvalidInputError
        If ``q`` or ``q_dot`` is malformed or their shapes differ.
    """
    q = state_stack(q, "q")
    q_dot = matching_stack(q_dot, "q_dot", q)
    load = load_terms(np, arm.constants, components(q), components(q_dot))
    out: FloatArray = np.stack(load, axis=-1)
    return out


def inverse_dynamics(arm: Arm, q: ArrayLike, q_dot: ArrayLike, q_ddot: ArrayLike) -> FloatArray:
    """Joint torques of a motion, ``tau = M(q) q'' + c(q, q')`` (plus ``g + D q' + F``
    with gravity or friction).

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
    q = state_stack(q, "q")
    q_dot = matching_stack(q_dot, "q_dot", q)
    q_ddot = matching_stack(q_ddot, "q_ddot", q)
    inertia, bias = mass_bias_terms(np, arm.constants, components(q), components(q_dot))
    return np.stack(inverse_dynamics_terms(inertia, bias, components(q_ddot)), axis=-1)


def forward_dynamics(arm: Arm, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike) -> FloatArray:
    """Joint accelerations under given torques, ``q'' = M(q)^-1 (tau - c(q, q'))`` (``c``
    plus ``g + D q' + F`` with gravity or friction).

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
    q = state_stack(q, "q")
    q_dot = matching_stack(q_dot, "q_dot", q)
    tau = matching_stack(tau, "tau", q)
    inertia, bias = mass_bias_terms(np, arm.constants, components(q), components(q_dot))
    return np.stack(forward_dynamics_terms(inertia, bias, components(tau)), axis=-1)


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


def load_terms(
    xp: ModuleType, arm: ArmConstants, q: Triple[Value], q_dot: Triple[Value]
) -> Triple[Value]:
    """``g(q) + D q' + F(q')``, N m (module docstring), at joint angles ``q`` (rad) and
    relative rates ``q_dot`` (rad/s). Callers add it only where :func:`has_load` holds."""
    w1, w2, w3 = q_dot
    q12 = q[0] + q[1]
    theta = q12 + q[2]
    gx, gy = arm.gx, arm.gy
    # first moments of the links about their joints, kg m
    a1 = arm.m1 * arm.d1 + (arm.m2 + arm.m3) * arm.l1
    a2 = arm.m2 * arm.d2 + arm.m3 * arm.l2
    a3 = arm.m3 * arm.d3
    # dV/d(absolute angle) of each link: -a (gy cos - gx sin)
    v3 = -a3 * (gy * xp.cos(theta) - gx * xp.sin(theta))
    v2 = -a2 * (gy * xp.cos(q12) - gx * xp.sin(q12)) + v3
    v1 = -a1 * (gy * xp.cos(q[0]) - gx * xp.sin(q[0])) + v2
    return (
        v1 + arm.b1 * w1 + arm.f1 * xp.tanh(w1 / STICTION_RATE),
        v2 + arm.b2 * w2 + arm.f2 * xp.tanh(w2 / STICTION_RATE),
        v3 + arm.b3 * w3 + arm.f3 * xp.tanh(w3 / STICTION_RATE),
    )


def lateral_terms(
    xp: ModuleType, arm: ArmConstants, xi2: Value, q: Triple[Value], q_dot: Triple[Value]
) -> Value:
    """The chart's ``y''`` beyond ``xi2 u1`` that the passive joint's load imposes, m/s^2.

    Link 3's moment equation about joint 3 with ``tau3 = 0`` reads ``m3 d3 n . a_P =
    -r3``: the centre of percussion ``P`` accelerates across link 3 (``n`` its normal) by
    ``a_n = -r3 / (m3 d3)``, with ``r3`` the passive joint's load (gravity on link 3 and
    its joint's friction, :func:`load_terms`). In the chart
    ``y'' cos theta - x'' sin theta = a_n``, so ``y'' = xi2 u1 + a_n sqrt(1 + xi2^2)``
    (``|theta| < pi/2`` in the chart). Zero without load on joint 3.
    """
    theta = q[0] + q[1] + q[2]
    w3 = q_dot[2]
    a3 = arm.m3 * arm.d3
    # load_terms' third row alone: gravity on link 3, joint 3's friction
    r3 = -a3 * (arm.gy * xp.cos(theta) - arm.gx * xp.sin(theta))
    r3 = r3 + arm.b3 * w3 + arm.f3 * xp.tanh(w3 / STICTION_RATE)
    lateral: Value = -r3 / a3 * xp.sqrt(1.0 + xi2 * xi2)
    return lateral


def mass_bias_terms(
    xp: ModuleType, arm: ArmConstants, q: Triple[Value], q_dot: Triple[Value]
) -> tuple[MassTerms[Value], Triple[Value]]:
    """:func:`mass_matrix_terms` and :func:`bias_terms` at a state ``(q, q')`` (rad, rad/s),
    the bias with :func:`load_terms` added when the arm has gravity or friction."""
    q2, q3 = q[1], q[2]
    q23 = q2 + q3
    inertia = mass_matrix_terms(arm, xp.cos(q2), xp.cos(q3), xp.cos(q23))
    bias = bias_terms(arm, (xp.sin(q2), xp.sin(q3), xp.sin(q23)), q_dot)
    if has_load(arm):
        load = load_terms(xp, arm, q, q_dot)
        bias = (bias[0] + load[0], bias[1] + load[1], bias[2] + load[2])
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
