"""The tracking controller checked on the true nonlinear system: one run closed loop and
one open loop (:func:`closed_loop_check`, on the kernel of
:mod:`planner.options.feedback.simulation`), and the reports of runs against the plan
(:class:`LoopReport`, the final pose errors on the true arm), which the Monte Carlo of
:mod:`planner.options.robustness` reads too."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.charts import wrap_angle
from planner.arm.kinematics import task_pose
from planner.arm.manipulator import PARAMETER_COUNT, Arm, Link
from planner.core.deadline import Deadline
from planner.errors import InvalidInputError
from planner.options.feedback.controller import Feedback
from planner.options.feedback.discretise import Backend
from planner.options.feedback.simulation import (
    DEFAULT_MAX_SUBSTEP,
    SimulationBatch,
    arm_parameters,
    simulate_batch,
)

__all__ = [
    "LoopReport",
    "closed_loop_check",
    "final_errors",
    "kinematic_arm",
    "loop_report",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LoopReport:
    """One simulated run against the plan.

    Attributes
    ----------
    closed : bool
        Feedback on (else the feedforward alone, under the same hold).
    final_pose_error : ndarray, shape (3,)
        Arm: ``(x, y, theta)`` at the end time minus the goal (m, m, rad; theta
        wrapped), of the plan's tool point (``K`` of the nominal arm from joint 3) on the
        true arm's lengths. Chained: ``xi`` at the end time minus the goal.
    final_pose_error_max : float
        Max-norm of ``final_pose_error`` (m and rad together).
    final_speeds : ndarray, shape (3,)
        Joint rates at the end time (rad/s), or ``xi'``.
    final_speed_max : float
        Their max-norm.
    max_deviation : ndarray, shape (6,)
        Max over the ``t_k`` (and the end of the hold) of ``|x_k - x_ref_k|`` per
        component (the reference is the final state on the hold).
    max_position_deviation, max_rate_deviation : float
        Max-norms of its first and last three components (rad, rad/s).
    peak_torques : ndarray, shape (2,)
        Largest ``|tau1|``, ``|tau2|`` applied (N m), or ``|u1|``, ``|u2|``.
    states : ndarray, shape (N + 1, 6)
        State at each ``t_k`` and at the end of the hold.
    torques : ndarray, shape (N, 2)
        Applied (held) inputs, clipped at the limits.
    hold_pose_error : ndarray, shape (3,)
        As ``final_pose_error``, at the end of the hold (the end time without hold).
    hold_pose_error_max, hold_speed_max : float
        Max-norms of ``hold_pose_error`` and of the rates at the end of the hold.
    hold_speeds : ndarray, shape (3,)
        Joint rates at the end of the hold (rad/s), or ``xi'``.
    peak_demanded_torque : ndarray, shape (2,)
        Largest ``|tau1|``, ``|tau2|`` the controller demanded, before clipping (N m);
        ``peak_torques`` without limits.
    saturated_fraction : float
        Fraction of the steps (plan and hold) on which an input was clipped.
    """

    closed: bool
    final_pose_error: FloatArray
    final_pose_error_max: float
    final_speeds: FloatArray
    final_speed_max: float
    max_deviation: FloatArray
    max_position_deviation: float
    max_rate_deviation: float
    peak_torques: FloatArray
    states: FloatArray
    torques: FloatArray
    hold_pose_error: FloatArray
    hold_pose_error_max: float
    hold_speeds: FloatArray
    hold_speed_max: float
    peak_demanded_torque: FloatArray
    saturated_fraction: float


def kinematic_arm(true_arm: Arm, nominal: Arm) -> Arm:
    """The true arm's lengths and base with the nominal link 3 inertial parameters: its
    centre of percussion is the plan's tool point (``K`` of the nominal arm)."""
    l1, l2, l3 = true_arm.links
    n3 = nominal.links[2]
    tool = Link(length=l3.length, mass=n3.mass, com=n3.com, inertia=n3.inertia)
    return Arm(links=(l1, l2, tool), base=true_arm.base)


def final_errors(
    feedback: Feedback, final: FloatArray, true_arms: Sequence[Arm] | None
) -> FloatArray:
    """Final pose errors (S, 3) of final states (S, 6) (see :class:`LoopReport`); inf for
    a run that diverged (non-finite state)."""
    if feedback.kind == "chained" or feedback.arm is None or true_arms is None:
        chained: FloatArray = final[:, :3] - feedback.goal
        return np.where(np.isfinite(chained), chained, np.inf)
    errors = np.full((final.shape[0], 3), np.inf)  # a run that diverged: inf
    for s, true_arm in enumerate(true_arms):
        if np.all(np.isfinite(final[s, :3])):
            pose = task_pose(kinematic_arm(true_arm, feedback.arm), final[s, :3])
            errors[s] = pose - feedback.goal
            errors[s, 2] = wrap_angle(errors[s, 2])
    return errors


def loop_report(
    feedback: Feedback,
    states: FloatArray,
    applied: FloatArray,
    error: FloatArray,
    closed: bool,
    *,
    hold_error: FloatArray | None = None,
    demanded: FloatArray | None = None,
    saturated_steps: int = 0,
) -> LoopReport:
    """:class:`LoopReport` of one run: states (N + 1, 6), inputs (N, 2), pose error (3,)
    at the end time and ``hold_error`` (3,) at the end of the hold (default ``error``),
    ``demanded`` (2,) peak before clipping (default the applied peak)."""
    reference = np.vstack([feedback.state_ref, feedback.final_state])
    deviation = np.max(np.abs(states - reference), axis=0)
    speeds = states[feedback.plan_steps, 3:].copy()
    held = states[-1, 3:].copy()
    hold_error = error if hold_error is None else hold_error
    peaks = np.max(np.abs(applied), axis=0)
    return LoopReport(
        closed=closed,
        final_pose_error=error,
        final_pose_error_max=float(np.max(np.abs(error))),
        final_speeds=speeds,
        final_speed_max=float(np.max(np.abs(speeds))),
        max_deviation=deviation,
        max_position_deviation=float(np.max(deviation[:3])),
        max_rate_deviation=float(np.max(deviation[3:])),
        peak_torques=peaks,
        states=states,
        torques=applied,
        hold_pose_error=hold_error,
        hold_pose_error_max=float(np.max(np.abs(hold_error))),
        hold_speeds=held,
        hold_speed_max=float(np.max(np.abs(held))),
        peak_demanded_torque=peaks if demanded is None else np.asarray(demanded).copy(),
        saturated_fraction=float(saturated_steps) / max(1, applied.shape[0]),
    )


def closed_loop_check(
    feedback: Feedback,
    *,
    arm: Arm | None = None,
    state_error: ArrayLike | None = None,
    input_gain: ArrayLike | None = None,
    noise: float = 0.0,
    seed: int = 0,
    delay_steps: int = 0,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> tuple[LoopReport, LoopReport]:
    """Simulate the true nonlinear system with the controller, and without it.

    Parameters
    ----------
    feedback : Feedback
    arm : Arm, optional
        The true arm (default the nominal one); not for the chained form.
    state_error : array_like, shape (6,), optional
        Added to the planned start state (rad, rad/s, or chained units).
    input_gain : array_like, shape (2,), optional
        Relative input error: ``(1 + g) tau`` is applied.
    noise : float, default 0
        Standard deviation of the Gaussian measurement error per state component and
        step (closed loop only), from ``numpy.random.default_rng(seed)``.
    seed : int
    delay_steps : int
        Whole control steps of measurement delay beyond the design's
        (:func:`simulate_batch`).
    max_substep : float, s
        Longest RK4 substep of the simulation.
    backend : {"numba", "numpy"}
    deadline : Deadline, optional

    Returns
    -------
    closed, open : LoopReport
        The same hold, disturbances and true system, feedback on and off.
    """
    if arm is not None and feedback.kind != "arm":
        raise InvalidInputError("the chained form has no arm", argument="arm")
    true_arm = arm if arm is not None else feedback.arm
    params = np.zeros((2, PARAMETER_COUNT))
    if true_arm is not None:
        params[:] = arm_parameters(true_arm)
    start = feedback.start_state + (
        np.zeros(6) if state_error is None else np.asarray(state_error, dtype=np.float64)
    )
    gain = np.zeros(2) if input_gain is None else np.asarray(input_gain, dtype=np.float64)
    noise_array = None
    if noise > 0.0:
        rng = np.random.default_rng(seed)
        noise_array = np.zeros((2, feedback.steps, 6))
        noise_array[0] = noise * rng.standard_normal((feedback.steps, 6))
    batch = simulate_batch(
        feedback,
        params,
        np.vstack([start, start]),
        np.array([True, False]),
        input_gain=np.vstack([gain, gain]),
        noise=noise_array,
        delay_steps=delay_steps,
        max_substep=max_substep,
        backend=backend,
        deadline=deadline,
    )
    arms = None if true_arm is None else [true_arm, true_arm]
    errors = final_errors(feedback, batch.states[:, feedback.plan_steps], arms)
    held = final_errors(feedback, batch.states[:, -1], arms)
    return (
        _report(feedback, batch, 0, errors, held, True),
        _report(feedback, batch, 1, errors, held, False),
    )


def _report(
    feedback: Feedback,
    batch: SimulationBatch,
    row: int,
    errors: FloatArray,
    held: FloatArray,
    closed: bool,
) -> LoopReport:
    return loop_report(
        feedback,
        batch.states[row],
        batch.applied[row],
        errors[row],
        closed,
        hold_error=held[row],
        demanded=batch.demanded[row],
        saturated_steps=int(batch.saturated_steps[row]),
    )
