"""Analytic linearisation of the arm's dynamics (66) about any states and torques.

With the state ``x = (q, q')`` (rad, rad/s) and the input ``tau = (tau1, tau2)`` (N m),

    x' = f(x, tau) = (q', M(q)^-1 ((tau1, tau2, 0) - c(q, q'))),

and :func:`dynamics_jacobians` returns ``A = df/dx`` (6x6) and ``B = df/dtau`` (6x2),
vectorised over ``N`` states. They are derived by hand from the closed forms of
:func:`planner.arm.dynamics.mass_matrix_terms` and
:func:`planner.arm.dynamics.bias_terms`, no finite differences:

* ``M(q)`` depends on ``q2, q3`` only, through ``cos q2, cos q3, cos(q2 + q3)`` with
  constant coefficient matrices (:data:`MASS_COEFFICIENTS`), so ``dM/dq2 = -sin q2
  M_c2 - sin(q2 + q3) M_c23`` and ``dM/dq3 = -sin q3 M_c3 - sin(q2 + q3) M_c23``;
* ``c(q, q')`` is ``P_2(q') sin q2 + P_3(q') sin q3 + P_23(q') sin(q2 + q3)`` with
  quadratic polynomials ``P`` of the rates, differentiated term by term;
* ``d q''/dq_j = -M^-1 (dM/dq_j q'' + dc/dq_j)``, ``d q''/dq' = -M^-1 dc/dq'`` and
  ``d q''/dtau = M^-1[:, :2]``;
* with gravity or friction (:func:`planner.arm.dynamics.load_terms`) ``c`` gains ``g(q) +
  D q' + F(q')``: ``dg_i/dq_j = sum_{k >= max(i, j)} a_k (gy sin phi_k + gx cos phi_k)``
  (``a_k`` the first moment of link ``k`` about its joint, ``phi_k`` its absolute angle)
  and ``d(D q' + F)/dq' = diag(b_i + f_i / v_s (1 - tanh^2(q_i' / v_s)))``.

The tests compare them with central finite differences of
:func:`planner.arm.dynamics.forward_dynamics` and with Pinocchio's
``computeABADerivatives`` (to 1e-8).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.dynamics import bias_terms, load_terms, mass_matrix_terms
from planner.arm.manipulator import STICTION_RATE, Arm, ArmConstants, has_load
from planner.core.arguments import finite_stack
from planner.errors import InvalidInputError

__all__ = ["MASS_COEFFICIENTS", "dynamics_jacobians", "jacobians_terms", "mass_matrix_stack"]

FloatArray = NDArray[np.float64]

MASS_COEFFICIENTS: dict[str, FloatArray] = {
    "c2": np.array([[2.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
    "c3": np.array([[2.0, 2.0, 1.0], [2.0, 2.0, 1.0], [1.0, 1.0, 0.0]]),
    "c23": np.array([[2.0, 1.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
}
"""``M(q) = M_0 + h2 cos q2 C_2 + h3 cos q3 C_3 + h23 cos(q2 + q3) C_23`` with
``h2 = (m2 d2 + m3 l2) l1``, ``h3 = m3 l2 d3``, ``h23 = m3 l1 d3`` (kg m^2) and these
``C`` (read off :func:`planner.arm.dynamics.mass_matrix_terms`)."""


def mass_matrix_stack(arm: ArmConstants, q: FloatArray) -> FloatArray:
    """``M(q)`` of valid joint angles ``q`` (N, 3), rad: shape (N, 3, 3), kg m^2."""
    entries = mass_matrix_terms(arm, np.cos(q[:, 1]), np.cos(q[:, 2]), np.cos(q[:, 1] + q[:, 2]))
    # m33 (and with it any entry free of q) is a float: broadcast to one per state.
    m11, m12, m13, m22, m23, m33 = (np.broadcast_to(e, q.shape[:1]) for e in entries)
    return np.stack(
        [
            np.stack([m11, m12, m13], axis=-1),
            np.stack([m12, m22, m23], axis=-1),
            np.stack([m13, m23, m33], axis=-1),
        ],
        axis=-2,
    )


def _symmetric_inverse(m: FloatArray) -> FloatArray:
    """Inverses of symmetric 3x3 matrices (N, 3, 3) by the adjugate (M is positive
    definite, so the determinant is positive)."""
    a, b, c = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    d, e, f = m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]
    i00 = d * f - e * e
    i01 = c * e - b * f
    i02 = b * e - c * d
    i11 = a * f - c * c
    i12 = b * c - a * e
    i22 = a * d - b * b
    det = a * i00 + b * i01 + c * i02
    out = np.stack([i00, i01, i02, i01, i11, i12, i02, i12, i22], axis=-1).reshape(-1, 3, 3)
    out /= det[:, None, None]
    return out


def jacobians_terms(
    arm: ArmConstants, q: FloatArray, q_dot: FloatArray, tau: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``(A, B)`` of valid stacks ``q, q_dot`` (N, 3) and ``tau`` (N, 2); no checks.

    Shapes (N, 6, 6) and (N, 6, 2); see :func:`dynamics_jacobians`.
    """
    n = q.shape[0]
    q2, q3 = q[:, 1], q[:, 2]
    s2, c2 = np.sin(q2), np.cos(q2)
    s3, c3 = np.sin(q3), np.cos(q3)
    s23, c23 = np.sin(q2 + q3), np.cos(q2 + q3)
    w1, w2, w3 = q_dot[:, 0], q_dot[:, 1], q_dot[:, 2]
    inertia = mass_matrix_stack(arm, q)
    bias = np.stack(bias_terms(arm, (s2, s3, s23), (w1, w2, w3)), axis=-1)
    inverse = _symmetric_inverse(inertia)
    force = -bias
    loaded = has_load(arm)
    if loaded:
        force -= np.stack(load_terms(np, arm, (q[:, 0], q2, q3), (w1, w2, w3)), axis=-1)
    force[:, :2] += tau
    q_ddot = np.einsum("nij,nj->ni", inverse, force)

    h2 = (arm.m2 * arm.d2 + arm.m3 * arm.l2) * arm.l1
    h3 = arm.m3 * arm.l2 * arm.d3
    h23 = arm.m3 * arm.l1 * arm.d3
    # dM/dq_j q'' with the constant coefficient matrices.
    mc2 = h2 * (q_ddot @ MASS_COEFFICIENTS["c2"].T)
    mc3 = h3 * (q_ddot @ MASS_COEFFICIENTS["c3"].T)
    mc23 = h23 * (q_ddot @ MASS_COEFFICIENTS["c23"].T)
    # c = P2 s2 + P3 s3 + P23 s23 (vectors over the three rows of c).
    zero = np.zeros(n)
    s = w2 + w3
    w12 = w1 + w2
    p3_row = -h3 * w3 * (2.0 * w1 + 2.0 * w2 + w3)
    p2 = np.stack([-h2 * w2 * (2.0 * w1 + w2), h2 * w1 * w1, zero], axis=-1)
    p3 = np.stack([p3_row, p3_row, h3 * w12 * w12], axis=-1)
    p23 = np.stack([-h23 * s * (2.0 * w1 + s), h23 * w1 * w1, h23 * w1 * w1], axis=-1)
    r2 = -s2[:, None] * mc2 - s23[:, None] * mc23 + c2[:, None] * p2 + c23[:, None] * p23
    r3 = -s3[:, None] * mc3 - s23[:, None] * mc23 + c3[:, None] * p3 + c23[:, None] * p23
    # dc/dq' = s2 dP2/dq' + s3 dP3/dq' + s23 dP23/dq', rows i, columns j.
    dp2 = np.zeros((n, 3, 3))
    dp2[:, 0, 0] = -2.0 * h2 * w2
    dp2[:, 0, 1] = -2.0 * h2 * (w1 + w2)
    dp2[:, 1, 0] = 2.0 * h2 * w1
    dp3 = np.zeros((n, 3, 3))
    for row in (0, 1):
        dp3[:, row, 0] = -2.0 * h3 * w3
        dp3[:, row, 1] = -2.0 * h3 * w3
        dp3[:, row, 2] = -2.0 * h3 * (w1 + w2 + w3)
    dp3[:, 2, 0] = 2.0 * h3 * w12
    dp3[:, 2, 1] = 2.0 * h3 * w12
    dp23 = np.zeros((n, 3, 3))
    dp23[:, 0, 0] = -2.0 * h23 * s
    dp23[:, 0, 1] = -2.0 * h23 * (w1 + s)
    dp23[:, 0, 2] = -2.0 * h23 * (w1 + s)
    dp23[:, 1, 0] = 2.0 * h23 * w1
    dp23[:, 2, 0] = 2.0 * h23 * w1
    dc_dw = s2[:, None, None] * dp2 + s3[:, None, None] * dp3 + s23[:, None, None] * dp23

    a = np.zeros((n, 6, 6))
    a[:, 0, 3] = a[:, 1, 4] = a[:, 2, 5] = 1.0
    a[:, 3:, 1] = -np.einsum("nij,nj->ni", inverse, r2)
    a[:, 3:, 2] = -np.einsum("nij,nj->ni", inverse, r3)
    a[:, 3:, 3:] = -inverse @ dc_dw
    if loaded:
        _add_load_jacobians(arm, q, q_dot, inverse, a)
    b = np.zeros((n, 6, 2))
    b[:, 3:, :] = inverse[:, :, :2]
    return a, b


def _add_load_jacobians(
    arm: ArmConstants, q: FloatArray, q_dot: FloatArray, inverse: FloatArray, a: FloatArray
) -> None:
    """Subtract ``M^-1 dg/dq`` and ``M^-1 d(D q' + F)/dq'`` from ``a`` (N, 6, 6) in place."""
    phi = np.cumsum(q, axis=1)  # absolute link angles, (N, 3)
    moments = np.array(
        [
            arm.m1 * arm.d1 + (arm.m2 + arm.m3) * arm.l1,
            arm.m2 * arm.d2 + arm.m3 * arm.l2,
            arm.m3 * arm.d3,
        ]
    )
    e = moments * (arm.gy * np.sin(phi) + arm.gx * np.cos(phi))  # d^2 V / d phi_k^2
    tail = np.cumsum(e[:, ::-1], axis=1)[:, ::-1]  # sum_{k >= i} e_k
    index = np.maximum.outer(np.arange(3), np.arange(3))
    gravity = tail[:, index]  # (N, 3, 3): dg_i/dq_j
    damping = np.array([arm.b1, arm.b2, arm.b3])
    friction = np.array([arm.f1, arm.f2, arm.f3])
    slope = damping + friction / STICTION_RATE * (1.0 - np.tanh(q_dot / STICTION_RATE) ** 2)
    a[:, 3:, :3] -= inverse @ gravity
    a[:, 3:, 3:] -= inverse * slope[:, None, :]


def dynamics_jacobians(
    arm: Arm, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Jacobians of the arm's state equation ``x' = f(x, tau)`` at states and torques.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Joint angles.
    q_dot : array_like, same shape as ``q``, rad/s
        Joint rates.
    tau : array_like, shape (2,) or (N, 2), N m
        Torques of the actuated joints 1 and 2 (joint 3 is passive).

    Returns
    -------
    A : ndarray, shape (6, 6) or (N, 6, 6)
        ``df/dx`` for ``x = (q, q')``: rows ``q'`` then ``q''``; units 1/s (velocity
        rows) and 1/s^2, 1/s (acceleration rows, per rad and per rad/s).
    B : ndarray, shape (6, 2) or (N, 6, 2)
        ``df/dtau``, rad/(s^2 N m) in the acceleration rows, 0 in the velocity rows.

    Raises
    ------
    InvalidInputError
        If an argument is malformed or the leading shapes differ.
    """
    q_array = finite_stack(q, "q", 3)
    q_dot_array = finite_stack(q_dot, "q_dot", 3)
    tau_array = finite_stack(tau, "tau", 2)
    lead = q_array.shape[:-1]
    for name, array in (("q_dot", q_dot_array), ("tau", tau_array)):
        if array.shape[:-1] != lead:
            raise InvalidInputError(
                f"{name} must have the leading shape {lead} of q, got {array.shape}",
                argument=name,
            )
    a, b = jacobians_terms(
        arm.constants,
        q_array.reshape(-1, 3),
        q_dot_array.reshape(-1, 3),
        tau_array.reshape(-1, 2),
    )
    if q_array.ndim == 1:
        return a[0], b[0]
    return a, b
