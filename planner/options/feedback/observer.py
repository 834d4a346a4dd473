"""The disturbance observer's pieces of the design (``feedback.integral``): the response
to a torque on the passive joint, the load's shape along the plan, and the observer's
gain.

A torque the model does not have on the passive joint (unknown friction, an unknown
tilt) cannot be fought by joints 1-2 directly, and a proportional law leaves its effect
in place. With ``integral`` the model gains an unknown torque on joint 3 of a known
shape along the plan, ``w_k = c + beta v_k``: ``v_k`` the reference's passive-joint rate
averaged over step ``k`` (0 on the hold), ``c`` and ``beta`` unknown constants (a
constant torque and a viscous friction, ``beta = -b3``). The design puts the constant
*parameters* in the state, so the Riccati recursion sees how the torque varies along
the rest of the plan; the drive estimates them from the measurements:

* ``E_k`` (6,): the discretised response to a unit torque on joint 3 over step ``k``,
  ``E_k = (dt_k^2 / 2 b_k, dt_k b_k)``, ``b_k = M^-1 e3`` averaged over the reference at
  ``t_k`` and ``t_k+1`` (chained form: ``b = e3``, a unit acceleration of ``xi3``; ``v_k``
  the rate of ``xi3``);
* the design is the same recursion (:mod:`planner.options.feedback.lqr`) on ``z_k =
  (dx_k, du_k-d, ..., du_k-1, c_k, beta_k)`` (dimension ``8 + 2 d``) with ``dx_k+1 =
  Phi_k dx_k + Gamma_k du_k-d + E_k (c_k + beta_k v_k)``, ``c``, ``beta`` constant and
  not weighted: ``K_k`` of shape ``(2, 8 + 2 d)``, its last two columns the compensation
  of ``c`` and ``beta``; the arm's default final weights are :data:`ARM_Q_FINAL_INTEGRAL`
  (100 times :data:`ARM_Q_FINAL`);
* ``L_k = (0, E_k,v / |E_k,v|^2)`` (``E_k,v`` the rate rows of ``E_k``): ``y = L_k . e``
  is the torque that best explains a rate prediction error ``e``;
* the estimate is a recursive least squares on ``y_k = c + beta v_k + noise`` (unit
  noise variance, no forgetting) from ``P_0`` = ``observer_covariance``
  (:data:`OBSERVER_COVARIANCE`).

The law a drive implements, at every step ``k`` (``c_0 = beta_0 = 0``, ``P = P_0``):

1. measure ``x_k``; ``dx_k = x_k - state_ref_k``;
2. for ``k >= 1``, with ``m = k - 1``, ``h = (1, v_m)``: ``y = L_m . (dx_k - Phi_m dx_m -
   Gamma_m a_m - E_m (c + beta v_m))``, ``g = P h / (1 + h' P h)``, ``(c, beta) += g y``,
   ``P -= g (P h)'``; ``a_m`` the correction applied on step ``m`` (``du_m-d``, 0 on the
   first ``d`` steps; where the drive clipped ``tau_m`` at its limit, the limit minus
   ``tau_ref_m``: without this the estimate winds up and the loop diverges under
   saturation);
3. ``du_k = -K_k (dx_k, du_k-d, ..., du_k-1, c, beta)``;
4. apply ``tau_k = tau_ref_k + du_k-d`` (``d = 0``: ``+ du_k``); keep ``dx_k``, ``c``,
  ``beta``, ``P``, the applied correction and ``du_k``.

The drive's own gain error is not in ``a_m``: the observer reads it as disturbance.
Off, nothing of this exists (the law and arithmetic of
:mod:`planner.options.feedback.design`, bit for bit). On the hold the reference is at
rest (``v = 0``): only ``c`` is modelled and learnt there.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.dynamics import mass_matrix_terms
from planner.core.motion import ChainedMotion

__all__: list[str] = []

FloatArray = NDArray[np.float64]


def _disturbance_input(
    plan: ArmPlan | ChainedMotion, state_ref: FloatArray, final_state: FloatArray, dt: FloatArray
) -> FloatArray:
    """``E_k`` (N, 6): the response to a unit torque on joint 3 (chained: a unit
    acceleration of ``xi3``) over each step, ``(dt^2 / 2 b, dt b)``, ``b = M^-1 e3``
    averaged over the step's ends on the reference."""
    ends = np.vstack([state_ref, final_state])
    if isinstance(plan, ArmPlan):
        q2, q3 = ends[:, 1], ends[:, 2]
        m11, m12, m13, m22, m23, m33 = mass_matrix_terms(
            plan.arm.constants, np.cos(q2), np.cos(q3), np.cos(q2 + q3)
        )
        mass = np.empty((ends.shape[0], 3, 3))
        entries: tuple[FloatArray | float, ...] = (m11, m12, m13, m22, m23, m33)
        for (r, c), value in zip(
            ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), entries, strict=True
        ):
            mass[:, r, c] = value
            mass[:, c, r] = value
        b = np.linalg.solve(mass, np.broadcast_to([0.0, 0.0, 1.0], (ends.shape[0], 3))[..., None])
        b = b[..., 0]
    else:
        b = np.broadcast_to([0.0, 0.0, 1.0], (ends.shape[0], 3))
    mean = 0.5 * (b[:-1] + b[1:])
    return np.concatenate([0.5 * dt[:, None] ** 2 * mean, dt[:, None] * mean], axis=1)


def _load_shape(state_ref: FloatArray, final_state: FloatArray) -> FloatArray:
    """``v_k`` (N,): the reference's passive-joint rate (arm: ``q3'``, chained: ``xi3'``)
    averaged over step ``k`` (the mean of its ends; 0 on the hold)."""
    ends = np.concatenate([state_ref[:, 5], final_state[5:6]])
    shape: FloatArray = 0.5 * (ends[:-1] + ends[1:])
    return shape


def _observer_gain(disturbance: FloatArray) -> FloatArray:
    """``L_k`` (N, 6): the least-squares torque of a rate prediction error, ``(0, E_k,v /
    |E_k,v|^2)`` (module docstring)."""
    rates = disturbance[:, 3:]
    norm = np.sum(rates**2, axis=1)
    gain = np.zeros_like(disturbance)
    gain[:, 3:] = rates / norm[:, None]
    return gain
