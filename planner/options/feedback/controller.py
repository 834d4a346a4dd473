"""The designed tracking controller (:class:`Feedback`): the references, feedforward and
gains along a plan and its hold, what a drive needs to run the law of
:mod:`planner.options.feedback.design`, and what the closed-loop checks read."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.manipulator import Arm
from planner.core.motion import ChainedMotion
from planner.options.feedback.options import OBSERVER_PARAMETERS

__all__ = ["Feedback"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Feedback:
    """A tracking controller along a plan (build it with :func:`design_feedback`).

    Attributes
    ----------
    kind : {"arm", "chained"}
    plan : ArmPlan or ChainedMotion
    rate : float, Hz
    t : ndarray, shape (N,), s
        Step starts ``k / rate``: the plan's ``plan_steps``, then ``hold_steps`` of hold.
    dt : ndarray, shape (N,), s
        Step lengths (the plan's last may be shorter).
    state_ref : ndarray, shape (N, 6)
        Reference state at ``t``: ``(q, q')`` (rad, rad/s) or ``(xi, xi')``; the final
        state on the hold.
    final_state : ndarray, shape (6,)
        Reference state at the end (the goal at rest).
    tau_ref : ndarray, shape (N, 2)
        Feedforward held on each step: torques (N m) or chained inputs, step averages
        (0 on the hold).
    gains : ndarray, shape (N, 2, 6 + 2 d (+ 2))
        ``K_k`` on ``z_k = (dx_k, du_k-d, ..., du_k-1 (, c_k, beta_k))`` (the law of
        :mod:`planner.options.feedback.design`);
        ``d = 0`` without observer: ``tau_k = tau_ref_k - K_k (x_k - state_ref_k)``.
    transition, input_matrix : ndarray, shapes (N, 6, 6) and (N, 6, 2)
        ``Phi_k`` and ``Gamma_k`` of the discretised linearisation.
    cost_to_go : ndarray, shape (N + 1, n, n), ``n = 6 + 2 d (+ 2)``
        Riccati matrices ``P_k``, ``P_N = diag(q_final, 0)``.
    q, r, q_final : ndarray, shapes (6,), (2,), (6,)
        The weights used.
    arm : Arm or None
        The nominal arm (None for the chained form).
    goal : ndarray, shape (3,)
        Goal task pose ``(x, y, theta)`` of the arm, or goal ``xi``.
    start_state : ndarray, shape (6,)
        Planned state at ``t = 0``.
    delay_steps : int
        ``d``, the design's delay in control steps.
    plan_steps, hold_steps : int
        Steps of the plan and of the hold (``N = plan_steps + hold_steps``).
    input_limits : ndarray, shape (2,)
        The drive's limits on ``|tau1|``, ``|tau2|`` (N m) or ``|u1|``, ``|u2|`` (inf:
        none): the closed-loop simulations clip the applied inputs there.
    integral : bool
        With the disturbance observer: the last two columns of ``gains`` act on the
        estimated parameters ``c_k``, ``beta_k``.
    disturbance_input : ndarray, shape (N, 6) or (0, 6)
        ``E_k``, the response to a unit torque on joint 3 over each step (empty without
        the observer).
    observer_gain : ndarray, shape (N, 6) or (0, 6)
        ``L_k = (0, E_k,v / |E_k,v|^2)``: the torque that explains a rate prediction
        error best (empty without the observer).
    load_shape : ndarray, shape (N,) or (0,)
        ``v_k``, the reference's passive-joint rate averaged over the step (rad/s; 0 on
        the hold): the modelled torque is ``w_k = c + beta v_k`` (empty without the
        observer).
    observer_covariance : ndarray, shape (2, 2) or (0, 2)
        ``P_0``, the initial covariance of the estimate of ``(c, beta)`` (empty without
        the observer).
    """

    kind: Literal["arm", "chained"]
    plan: ArmPlan | ChainedMotion
    rate: float
    t: FloatArray
    dt: FloatArray
    state_ref: FloatArray
    final_state: FloatArray
    tau_ref: FloatArray
    gains: FloatArray
    transition: FloatArray
    input_matrix: FloatArray
    cost_to_go: FloatArray
    q: FloatArray
    r: FloatArray
    q_final: FloatArray
    arm: Arm | None
    goal: FloatArray
    start_state: FloatArray
    delay_steps: int
    plan_steps: int
    hold_steps: int
    input_limits: FloatArray
    integral: bool = False
    disturbance_input: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))
    observer_gain: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))
    load_shape: FloatArray = field(default_factory=lambda: np.zeros(0))
    observer_covariance: FloatArray = field(
        default_factory=lambda: np.zeros((0, OBSERVER_PARAMETERS))
    )

    @property
    def disturbance_states(self) -> int:
        """Estimated parameters in the augmented state: 2 (``c``, ``beta``) with the
        observer, else 0."""
        return OBSERVER_PARAMETERS if self.integral else 0

    @property
    def steps(self) -> int:
        """Number of control steps N (the plan's and the hold's)."""
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """The plan's end time, s."""
        end = self.plan_steps - 1
        return float(self.t[end] + self.dt[end])

    @property
    def horizon(self) -> float:
        """The end of the hold, s."""
        return float(self.t[-1] + self.dt[-1])

    @property
    def hold(self) -> float:
        """The hold's length, s (whole steps)."""
        return self.horizon - self.duration
