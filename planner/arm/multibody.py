"""Independent check of an arm plan: integrate the full multibody dynamics (66).

``M(q) q'' + c(q, q') = (tau1(t), tau2(t), 0)`` is integrated with DOP853 from the start
configuration at rest, with the torques of the plan evaluated exactly at the
integrator's own times (never interpolated from samples), restarting at every segment
boundary where the inputs (and so the torques) may jump. The passive joint gets no
torque at all, so landing on the goal checks the transforms (68)-(69), the kinematics
and the dynamics together.

The right-hand side runs in Python floats: the torques come from
:class:`planner.arm.pointwise.PointwiseArmPlan` (the same kernels as
:meth:`ArmPlan.evaluate`, without numpy's per-call overhead, on the chained motion's own
``state_at``), the dynamics (66) from :func:`planner.arm.pointwise.pointwise_forward_dynamics`.
The restarts are the chained motion's :meth:`~planner.core.motion.ChainedMotion.input_pieces`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.charts import wrap_angle
from planner.arm.manipulator import jacobian, task_pose
from planner.arm.pointwise import PointwiseArmPlan, pointwise_forward_dynamics
from planner.core.deadline import Deadline
from planner.core.simulate import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    IntegrationStoppedError,
    integrate_pieces,
    tolerance,
)
from planner.core.trajectory import evaluation_times
from planner.errors import PlannerError

__all__ = [
    "DEFAULT_MAX_NFEV",
    "ArmSimulationResult",
    "simulate_arm",
]

FloatArray = NDArray[np.float64]

DEFAULT_MAX_NFEV = 100_000
"""Right-hand-side evaluations after which the integration gives up (near-singular arms
make the dynamics stiff and DOP853 would otherwise crawl for minutes)."""


@dataclass(frozen=True, eq=False)
class ArmSimulationResult:
    """Outcome of the full-dynamics integration under the planned torques.

    Attributes
    ----------
    success : bool
    message : str
    t : ndarray, shape (N,)
        Comparison times, s.
    q, q_dot : ndarray, shape (N, 3)
        Simulated joint angles (rad) and rates at ``t``.
    final_error_chi, final_error_chi_dot : float
        Max-norm of the simulated final task pose (theta difference wrapped) and task
        velocity against the goal at rest.
    final_error_q, final_error_q_dot : float
        Max-norm against the plan's final joint angles and zero.
    max_deviation_chi : float
        Max over ``t`` of the max-norm between simulated and planned task pose.
    max_passive_residual : float
        Max over ``t`` of ``|tau3|`` from inverse dynamics along the plan, N m.
    nfev : int
    """

    success: bool
    message: str
    t: FloatArray
    q: FloatArray
    q_dot: FloatArray
    final_error_chi: float
    final_error_chi_dot: float
    final_error_q: float
    final_error_q_dot: float
    max_deviation_chi: float
    max_passive_residual: float
    nfev: int


def _chi_error(a: FloatArray, b: FloatArray) -> FloatArray:
    diff = a - b
    diff[..., 2] = wrap_angle(diff[..., 2])
    return np.abs(diff)


def _torques(plan: ArmPlan) -> Callable[[float], tuple[float, float]]:
    """``t -> (tau1, tau2)`` of the plan (N m), pointwise in floats.

    A time at which the pointwise path raises is re-evaluated by ``plan.evaluate`` so
    the caller sees the plan's own error (or its value, should rounding have tipped a
    check).
    """
    evaluate = PointwiseArmPlan(plan).evaluate

    def pointwise(t: float) -> tuple[float, float]:
        try:
            tau = evaluate(t).tau
        except PlannerError:
            tau_array = plan.evaluate(t).tau[0]
            return float(tau_array[0]), float(tau_array[1])
        return tau[0], tau[1]

    return pointwise


def simulate_arm(
    plan: ArmPlan,
    times: ArrayLike | None = None,
    *,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_nfev: int = DEFAULT_MAX_NFEV,
    deadline: Deadline | None = None,
) -> ArmSimulationResult:
    """Integrate (66) under the plan's torques and compare with its claims.

    Parameters
    ----------
    plan : ArmPlan
    times : array_like, shape (N,), optional
        Comparison times in [0, duration], s; default the segment boundaries.
    rtol, atol : float
        DOP853 tolerances.
    max_nfev : int
        Evaluation budget; when spent the result reports failure (``success=False``).
    deadline : Deadline, optional
        Past it (or once cancelled) the integration stops with
        :class:`~planner.errors.DeadlineExceededError` (machine speed never changes a
        result: it either completes or raises).

    Returns
    -------
    ArmSimulationResult
    """
    rtol = tolerance(rtol, "rtol")
    atol = tolerance(atol, "atol")
    chained = plan.chained
    t_out = np.sort(chained.boundaries if times is None else evaluation_times(times, plan.duration))
    arm = plan.arm
    constants = arm.constants
    duration = plan.duration
    torques = _torques(plan)
    calls = [0]

    def rhs(t: float, y: FloatArray) -> FloatArray:
        calls[0] += 1
        if calls[0] > max_nfev:
            raise IntegrationStoppedError(f"gave up after {max_nfev} evaluations")
        tau1, tau2 = torques(min(max(t, 0.0), duration))
        q1, q2, q3, w1, w2, w3 = y.tolist()
        a1, a2, a3 = pointwise_forward_dynamics(
            constants, (q1, q2, q3), (w1, w2, w3), (tau1, tau2, 0.0)
        )
        return np.array([w1, w2, w3, a1, a2, a3])

    run = integrate_pieces(
        [(piece.name, piece.t_start, piece.t_end, rhs) for piece in chained.input_pieces()],
        np.concatenate([plan.start_q, np.zeros(3)]),
        t_out,
        rtol=rtol,
        atol=atol,
        deadline=deadline,
        what="the full-dynamics validation",
    )
    success = run.failure is None
    message = run.failure or "ok"
    out, y = run.states, run.final
    nfev = max_nfev if calls[0] > max_nfev else run.nfev  # a budget stop: all of it
    planned = plan.evaluate(t_out)
    passive = float(np.max(np.abs(planned.tau[:, 2])))
    if not success:
        inf = math.inf
        return ArmSimulationResult(
            False, message, t_out, out[:, :3], out[:, 3:], inf, inf, inf, inf, inf, passive, nfev
        )
    q_end, q_dot_end = y[:3], y[3:]
    chi_end = task_pose(arm, q_end)
    chi_dot_end = jacobian(arm, q_end) @ q_dot_end
    final_q = planned.q[-1] if t_out[-1] == plan.duration else plan.goal_q
    return ArmSimulationResult(
        success=True,
        message=message,
        t=t_out,
        q=out[:, :3],
        q_dot=out[:, 3:],
        final_error_chi=float(np.max(_chi_error(chi_end, plan.goal_chi))),
        final_error_chi_dot=float(np.max(np.abs(chi_dot_end))),
        final_error_q=float(np.max(np.abs(q_end - final_q))),
        final_error_q_dot=float(np.max(np.abs(q_dot_end))),
        max_deviation_chi=float(np.max(_chi_error(task_pose(arm, out[:, :3]), planned.chi))),
        max_passive_residual=passive,
        nfev=nfev,
    )
