"""A solution's MCAP log: which of its signals go on which topic, and its summary.

Topics: ``/inputs`` (u1, u2), ``/chained_state`` (xi, xi'); the arm's ``/task_state``,
``/joints``, ``/torques`` and ``/scene`` (links and obstacles); with feedback,
``/feedback`` (reference, feedforward, gains per control step), ``/closed_loop``
(the nominal closed loop, its tracking error and the open loop's, and the worst Monte
Carlo sample) and with robustness ``/feedback/envelope`` (the Monte Carlo's tracking-error
envelope); the arm's ROS 2 channels (``/joint_states``, ``/tf``, ``/tf_static``,
``/robot_description``, ``/joint_trajectory``: service.artefacts.ros2). See docs/mcap.md
and README.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

import planner
from service.artefacts import ros2
from service.artefacts.plan_log import write_plan_log
from service.contract.responses import reported

__all__ = ["CIRCLE_OUTLINE_POINTS", "solution_log"]

FloatArray = NDArray[np.float64]
Series = dict[str, dict[str, FloatArray]]
TimedSeries = list[tuple[FloatArray, Series]]

CIRCLE_OUTLINE_POINTS = 48
"""Vertices of the polygon that draws a circular obstacle in the log's 3D scene."""


def _state_fields(x: FloatArray, x_dot: FloatArray, prefix: str) -> dict[str, FloatArray]:
    fields: dict[str, FloatArray] = {}
    for i in range(x.shape[1]):
        fields[f"{prefix}{i + 1}"] = x[:, i]
    for i in range(x.shape[1]):
        fields[f"{prefix}{i + 1}_dot"] = x_dot[:, i]
    return fields


def _summary(
    pid: str,
    system: str,
    version: str,
    solution: planner.SolutionBase,
    validation: planner.Validation,
) -> dict[str, str]:
    """The metadata record ``plan``: the figures a reader wants without the channels."""
    seed, final = solution.seed, solution.plan
    selection = solution.selection
    return {
        "id": pid,
        "system": system,
        "duration": repr(float(final.duration)),
        "period": repr(float(seed.period)),
        "form": seed.form.name,
        "sign": seed.sign,
        "ratio": repr(float(seed.ratio)),
        "phase_order": ",".join(seed.phase_order),
        "final_error": repr(reported(float(validation.chained.final_error))),
        "select": str(selection.criterion) if selection else "none",
        "refined": str(solution.refined is not None).lower(),
        "continuous_inputs": str(not solution.input_jumps).lower(),
        "effort": repr(float(final.effort)),
        "validation_passed": str(validation.passed).lower(),
        "holoplan_version": version,
    }


def _held(torques: FloatArray) -> FloatArray:
    """Step torques (N, 2) at the N step starts and at t_f (the last step's, still held)."""
    return np.vstack([torques, torques[-1:]])


def _finite(values: FloatArray) -> FloatArray:
    """An error curve for JSON: a diverged run's inf (or its percentiles' NaN) is sent as
    the largest float, as the response sends inf."""
    out: FloatArray = np.where(np.isfinite(values), values, sys.float_info.max)
    return out


def _position_error(states: FloatArray, fb: planner.Feedback) -> FloatArray:
    """Max-norm position error (N + 1,) of a run's states against x_ref and the goal."""
    reference = np.vstack([fb.state_ref, fb.final_state])[:, :3]
    return _finite(np.max(np.abs(states[:, :3] - reference), axis=1))


def _envelope_topics(report: planner.RobustnessReport | None) -> TimedSeries:
    """``/feedback/envelope`` at the envelope's times: p50, p95 and the worst sample of
    the Monte Carlo's tracking error, closed and open loop."""
    if report is None:
        return []
    env = report.envelope
    fields: dict[str, FloatArray] = {}
    for name, loop in (("closed", env.closed_loop), ("open", env.open_loop)):
        fields |= {
            f"{name}_p50": _finite(loop.p50),
            f"{name}_p95": _finite(loop.p95),
            f"{name}_worst": _finite(loop.worst),
        }
    return [(env.t, {"/feedback/envelope": fields})]


def _feedback_topics(
    tracking: planner.Tracking | None, names: tuple[str, ...], inputs: tuple[str, str]
) -> TimedSeries:
    """The controller's topics, on its own time base: ``/feedback`` at every step start
    (reference x_ref, feedforward, gains K[i][j]) and ``/closed_loop`` at every step start
    and the end of the hold (the nominal closed-loop state and held torques, its max-norm
    position error ``error`` and the open loop's ``open_error``, and the worst Monte Carlo sample's
    state and torques), so Foxglove plots reference against closed loop; with robustness,
    ``/feedback/envelope`` (:func:`_envelope_topics`)."""
    if tracking is None:
        return []
    fb = tracking.feedback
    reference: dict[str, FloatArray] = {f"{n}_ref": fb.state_ref[:, i] for i, n in enumerate(names)}
    reference |= {f"{n}_ref": fb.tau_ref[:, i] for i, n in enumerate(inputs)}
    width = fb.gains.shape[2]  # 6 + 2 d: k1_7.. weigh the pending corrections
    reference |= {f"k{i + 1}_{j + 1}": fb.gains[:, i, j] for i in range(2) for j in range(width)}
    closed = tracking.closed_loop
    loop: dict[str, FloatArray] = {n: closed.states[:, i] for i, n in enumerate(names)}
    held = _held(closed.torques)
    loop |= {n: held[:, i] for i, n in enumerate(inputs)}
    loop["error"] = _position_error(closed.states, fb)
    loop["open_error"] = _position_error(tracking.open_loop.states, fb)
    worst = tracking.worst_closed_loop
    if worst is not None:
        loop |= {f"worst_{n}": worst.states[:, i] for i, n in enumerate(names)}
        worst_held = _held(worst.torques)
        loop |= {f"worst_{n}": worst_held[:, i] for i, n in enumerate(inputs)}
    ends = np.append(fb.t, fb.horizon)  # the end of the hold
    return [
        (fb.t, {"/feedback": reference}),
        (ends, {"/closed_loop": loop}),
        *_envelope_topics(tracking.robustness),
    ]


def _chained_series(traj: planner.Trajectory | planner.ArmTrajectory) -> Series:
    return {
        "/inputs": {"u1": traj.u[:, 0], "u2": traj.u[:, 1]},
        "/chained_state": _state_fields(traj.xi, traj.xi_dot, "xi"),
    }


CHAINED_STATE_NAMES = ("xi1", "xi2", "xi3", "xi1_dot", "xi2_dot", "xi3_dot")
ARM_STATE_NAMES = ("q1", "q2", "q3", "q1_dot", "q2_dot", "q3_dot")


def solution_log(
    *,
    pid: str,
    request: Mapping[str, Any],
    version: str,
    solution: planner.Solution,
    validation: planner.Validation,
    deadline: planner.Deadline | None = None,
) -> bytes:
    """The MCAP log of a validated solution.

    Parameters
    ----------
    pid : str
        The plan id.
    request : mapping
        The canonical request (JSON values), attached as ``request.json``; its
        ``system`` names the system in the summary.
    version : str
        holoplan's version, in the summary.
    solution, validation
        The plan and its independent simulation.
    deadline : Deadline, optional
        Checked as the log is written.
    """
    metadata = _summary(pid, str(request["system"]), version, solution, validation)
    if isinstance(solution, planner.ChainedSolution):
        traj = solution.trajectory
        return write_plan_log(
            request=request,
            metadata=metadata,
            t=traj.t,
            series=_chained_series(traj),
            deadline=deadline,
            timed_series=_feedback_topics(solution.tracking, CHAINED_STATE_NAMES, ("u1", "u2")),
        )
    return _arm_log(request, metadata, solution, deadline)


def _arm_log(
    request: Mapping[str, Any],
    metadata: dict[str, str],
    solution: planner.ArmSolution,
    deadline: planner.Deadline | None,
) -> bytes:
    traj = solution.trajectory
    arm_plan = solution.arm_plan
    obstacles = solution.problem.obstacles
    series = _chained_series(traj) | {
        "/task_state": {
            "x": traj.chi[:, 0],
            "y": traj.chi[:, 1],
            "theta": traj.chi[:, 2],
            "x_dot": traj.chi_dot[:, 0],
            "y_dot": traj.chi_dot[:, 1],
            "theta_dot": traj.chi_dot[:, 2],
        },
        "/joints": _state_fields(traj.q, traj.q_dot, "q"),
        "/torques": {
            "tau1": traj.tau[:, 0],
            "tau2": traj.tau[:, 1],
            "tau3_residual": traj.tau[:, 2],
        },
    }
    clearance = solution.clearance
    per_sample, once = ros2.arm_channels(
        arm_plan.arm, traj.t, traj.q, traj.q_dot, traj.q_ddot, traj.tau
    )
    return write_plan_log(
        request=request,
        metadata=metadata
        | {
            "elbow": arm_plan.elbow,
            "chart_rotation": repr(float(arm_plan.chart_rotation)),
            "obstacles": str(len(obstacles)),
            "clearance": "none" if clearance is None else repr(float(clearance.distance)),
        },
        t=traj.t,
        series=series,
        arm_points=planner.arm_points(arm_plan.arm, traj.q),
        outlines=[planner.outline(o, CIRCLE_OUTLINE_POINTS) for o in obstacles],
        deadline=deadline,
        timed_series=_feedback_topics(solution.tracking, ARM_STATE_NAMES, ("tau1", "tau2")),
        binary_series=[(traj.t, per_sample), (np.zeros(1), once)],
    )
