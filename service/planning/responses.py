"""A solution as the response model: plain copies are filled by pydantic from the
planner's result objects (``from_attributes``); the rest is assembled here.

The sampled signals stay the planner's numpy arrays (:func:`_sampled`), written once by
:func:`service.planning.encoding.encode`.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel

import planner
from service.contract import requests as rq
from service.contract import responses as rs
from service.planning.problems import arm as planner_arm
from service.planning.problems import arm_spec

__all__ = ["arm_response", "chained_response", "figure_url", "log_url"]

Sampled = TypeVar("Sampled", bound=BaseModel)


def log_url(pid: str) -> str:
    """Where a plan's MCAP log is served."""
    return f"/plans/{pid}/log.mcap"


def figure_url(pid: str) -> str:
    """Where a plan's figure is served (PNG; ``.svg`` for SVG)."""
    return f"/plans/{pid}/figure.png"


def _sampled(model: type[Sampled], **arrays: Any) -> Sampled:
    """A response model holding the planner's sample arrays themselves (no list copies).

    Built without validation: the arrays come from the planner, shape (N,) or (N, k),
    finite float64, and :func:`~service.planning.encoding.encode` writes them; the tests
    read them back through the model's schema.
    """
    built: Sampled = model.model_construct(None, **arrays)
    return built


def _schedule(solution: planner.SolutionBase) -> rs.Schedule:
    seed, refined = solution.seed, solution.refined
    return rs.Schedule(
        chebyshev=None
        if refined is None
        else rs.ChebyshevSchedule(
            degree=refined.degree,
            u1=refined.input_coefficients[0].tolist(),
            u2=refined.input_coefficients[1].tolist(),
        ),
        omega=seed.omega,
        period=seed.period,
        form=seed.form.name,  # a name of the table
        sign=seed.sign,
        ratio=seed.ratio,
        phase_order=list(seed.phase_order),
        amplitudes=rs.Amplitudes.model_validate(seed.amplitudes),
        phases=[
            rs.SchedulePhase(
                name=k.name,
                phase=k.phase,
                t_start=k.t_start,
                t_end=k.t_end,
                u1=rs.InputTerm(sin=k.u_sin[0], cos=k.u_cos[0]),
                u2=rs.InputTerm(sin=k.u_sin[1], cos=k.u_cos[1]),
            )
            for k in (seed.segments if refined is None else ())
        ],
    )


def _selection(choice: planner.Choice | None) -> rs.SelectionReport | None:
    if choice is None:
        return None
    clearances = choice.clearances or (None,) * len(choice.candidates)
    return rs.SelectionReport(
        criterion=choice.criterion,
        chosen=choice.chosen,
        candidates=[
            rs.CandidateReport.model_validate(c).model_copy(update={"clearance": d})
            for c, d in zip(choice.candidates, clearances, strict=True)
        ],
    )


def _limits(solution: planner.SolutionBase) -> rs.LimitsReport | None:
    report = solution.limits
    if report is None:
        return None
    return rs.LimitsReport(
        satisfied=report.satisfied,
        shortest_duration=report.shortest_duration,
        binding=report.binding,
        duration_from_limits=solution.duration_from_limits,
        bounds=[rs.BoundReport.model_validate(b) for b in report.bounds],
    )


def _refinement(
    solution: planner.SolutionBase, criterion: str | None
) -> rs.RefinementReport | None:
    refined = solution.refined
    if refined is None:
        return None
    return rs.RefinementReport(
        seed_effort=refined.seed_effort,
        effort=refined.effort,
        effort_ratio=refined.effort / refined.seed_effort if refined.seed_effort > 0 else 1.0,
        seed_peak_u=list(solution.seed.peak_input),
        degree=refined.degree,
        smooth=refined.smooth,
        criterion=criterion,
    )


def _jumps(jumps: list[planner.InputJump]) -> list[rs.InputJump]:
    return [rs.InputJump.model_validate(j) for j in jumps]


def _validation(validation: planner.Validation) -> dict[str, Any]:
    """The chained simulation's report with the verdict."""
    return rs.SimulationReport.model_validate(validation.chained).model_dump() | {
        "passed": validation.passed,
        "tolerance": validation.tolerance,
    }


def _loop(report: planner.LoopReport) -> rs.LoopReport:
    return _sampled(
        rs.LoopReport,
        final_pose_error=report.final_pose_error.tolist(),
        final_pose_error_max=report.final_pose_error_max,
        final_speeds=report.final_speeds.tolist(),
        final_speed_max=report.final_speed_max,
        hold_pose_error=report.hold_pose_error.tolist(),
        hold_pose_error_max=report.hold_pose_error_max,
        hold_speeds=report.hold_speeds.tolist(),
        hold_speed_max=report.hold_speed_max,
        max_deviation=report.max_deviation.tolist(),
        max_position_deviation=report.max_position_deviation,
        max_rate_deviation=report.max_rate_deviation,
        peak_torques=report.peak_torques.tolist(),
        peak_demanded_torque=report.peak_demanded_torque.tolist(),
        saturated_fraction=report.saturated_fraction,
        states=report.states,
        torques=report.torques,
    )


def _tracking(
    tracking: planner.Tracking | None, robustness: planner.RobustnessOptions | None
) -> dict[str, Any]:
    if tracking is None:
        return {"feedback": None, "robustness": None}
    fb = tracking.feedback
    feedback = _sampled(
        rs.FeedbackReport,
        rate=fb.rate,
        delay_steps=fb.delay_steps,
        hold=fb.hold,
        hold_steps=fb.hold_steps,
        integral=fb.integral,
        delay_margin=tracking.delay_margin.seconds,
        delay_margin_capped=tracking.delay_margin.capped,
        t=fb.t,
        state_ref=fb.state_ref,
        tau_ref=fb.tau_ref,
        gains=fb.gains,
        observer=None
        if not fb.integral
        else _sampled(
            rs.ObserverReport,
            transition=fb.transition,
            input_matrix=fb.input_matrix,
            disturbance_input=fb.disturbance_input,
            observer_gain=fb.observer_gain,
            load_shape=fb.load_shape,
            observer_covariance=fb.observer_covariance,
        ),
        closed_loop=_loop(tracking.closed_loop),
        open_loop=_loop(tracking.open_loop),
    )
    report = tracking.robustness
    monte_carlo = None
    if report is not None and robustness is not None:
        monte_carlo = rs.RobustnessReport(
            samples=report.samples,
            seed=robustness.seed,
            closed_loop=rs.RunReport.model_validate(report.closed_loop),
            open_loop=rs.RunReport.model_validate(report.open_loop),
            worst=rs.WorstSample.model_validate(report.worst),
        )
    return {"feedback": feedback, "robustness": monte_carlo}


def _common(
    pid: str,
    solution: planner.SolutionBase,
    options: planner.PlanOptions,
    torque_effort: float | None,
) -> dict[str, Any]:
    """The fields both systems' responses have (``options``: the solution's problem)."""
    final = solution.plan
    jumps = _jumps(solution.input_jumps)
    return {
        "id": pid,
        "duration": final.duration,
        "period": solution.seed.period,
        "schedule": _schedule(solution),
        "effort": rs.Effort(
            effort=final.effort, peak_u=list(final.peak_input), torque_effort=torque_effort
        ),
        "log_url": log_url(pid),
        "figure_url": figure_url(pid),
        "smoothness": rs.Smoothness(continuous=not jumps, input_jumps=jumps),
        "selection": _selection(solution.selection),
        "limits": _limits(solution),
        "refinement": _refinement(solution, options.refine_criterion),
        **_tracking(solution.tracking, options.robustness),
        "form_choice": rs.FormChoiceReport.model_validate(solution.form),
    }


def chained_response(
    pid: str, solution: planner.ChainedSolution, validation: planner.Validation
) -> rs.ChainedPlanResponse:
    """The response of a chained-form plan."""
    traj = solution.trajectory
    end = solution.plan.final_state
    return rs.ChainedPlanResponse(
        system="chained_form",
        trajectory=_sampled(
            rs.ChainedTrajectory, t=traj.t, xi=traj.xi, xi_dot=traj.xi_dot, u=traj.u
        ),
        final_state=rs.ChainedFinalState(xi=end[:3].tolist(), xi_dot=end[3:].tolist()),
        validation=rs.ChainedValidation(**_validation(validation)),
        singularity=rs.ChainedSingularity.model_validate(solution.orientation),
        **_common(pid, solution, solution.problem, None),
    )


def arm_response(
    pid: str,
    request: rq.ManipulatorRequest,
    solution: planner.ArmSolution,
    validation: planner.ArmValidation,
) -> rs.ManipulatorPlanResponse:
    """The response of an arm plan (``request`` for the echo of the arm and obstacles)."""
    traj = solution.trajectory
    arm_plan = solution.arm_plan
    check = solution.arm_check
    clearance = solution.clearance
    end = len(traj.t) - 1
    return rs.ManipulatorPlanResponse(
        system="manipulator",
        arm=rs.ArmEcho(
            **arm_spec(request.arm).model_dump(),
            percussion=planner_arm(request.arm).percussion,
            conventions=rs.ARM_CONVENTIONS,
        ),
        obstacles=request.obstacles,
        elbow=arm_plan.elbow,
        chart_rotation=arm_plan.chart_rotation,
        clearance=None if clearance is None else rs.ClearanceReport.model_validate(clearance),
        trajectory=_sampled(
            rs.ManipulatorTrajectory,
            t=traj.t,
            xi=traj.xi,
            xi_dot=traj.xi_dot,
            u=traj.u,
            chi=traj.chi,
            chi_dot=traj.chi_dot,
            q=traj.q,
            q_dot=traj.q_dot,
            tau=np.ascontiguousarray(traj.tau[:, :2]),
        ),
        final_state=rs.ManipulatorFinalState(
            **{
                key: getattr(traj, key)[end].tolist()
                for key in ("xi", "xi_dot", "chi", "chi_dot", "q", "q_dot")
            }
        ),
        validation=rs.ManipulatorValidation(
            **_validation(validation),
            full_dynamics=rs.FullDynamicsReport.model_validate(validation.full_dynamics),
        ),
        singularity=rs.ManipulatorSingularity(
            **(
                rs.ChainedSingularity.model_validate(check.orientation).model_dump()
                | {"ok": check.ok}
            ),
            reachable=True,  # solve() raised motion_unreachable otherwise
            min_arm_margin=check.min_arm_margin,
            min_arm_margin_time=check.min_arm_margin_time,
            peak_tau=list(check.peak_tau),
            input_jumps=_jumps(solution.input_jumps),
        ),
        model_correction=(
            None
            if solution.model_correction is None
            else rs.ModelCorrectionReport.model_validate(solution.model_correction)
        ),
        **_common(pid, solution, solution.problem, solution.torque_effort),
    )
