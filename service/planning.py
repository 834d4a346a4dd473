"""The mapping between HTTP and the planner: request -> Problem, Solution -> response.

Everything numerical and every rule (defaults, conflicts, feasibility, pass/fail) is
:func:`planner.solve`'s; this module converts types, fills the response models, and
hands the sampled signals to the MCAP writer.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Literal, TypeVar

import numpy as np
import orjson
from numpy.typing import NDArray
from pydantic import BaseModel, TypeAdapter

from planner.arm.arm_plan import ArmTrajectory
from planner.arm.arm_plan import JointPose as ArmJointPose
from planner.arm.arm_plan import TaskPose as ArmTaskPose
from planner.arm.manipulator import Arm, Link, arm_points
from planner.core import compiled
from planner.core.deadline import Deadline, check
from planner.core.motion import ChainedMotion
from planner.core.plan import plan
from planner.core.sampling import grid_with_boundaries, sample_count
from planner.core.simulate import SimulationResult
from planner.options import feedback as feedback_kernels
from planner.options.checks import InputJump as PlannerJump
from planner.options.checks import OrientationCheck
from planner.options.feedback import FeedbackOptions, LoopReport
from planner.options.limits import LimitReport
from planner.options.obstacles import Circle, ConvexPolygon, Obstacle, outline
from planner.options.refine import RefinedPlan
from planner.options.robustness import Percentiles, RobustnessOptions, RunStatistics
from planner.options.selection import Candidate
from planner.solver import (
    Bounds,
    Choice,
    Holonomy,
    Limits,
    Problem,
    Solution,
    Validation,
    ValidationOptions,
    check_problem,
    refine_criterion,
    solve,
)
from service import schemas as s
from service.errors import ServiceError
from service.figure import Dense, render_figure
from service.mcap_log import write_plan_log
from service.settings import Settings

FloatArray = NDArray[np.float64]
Request = s.ChainedFormRequest | s.ManipulatorRequest
Response = s.ChainedPlanResponse | s.ManipulatorPlanResponse


@functools.cache
def holoplan_version() -> str:
    """Installed distribution version (part of every plan id); read once per process."""
    try:
        return version("holoplan")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "0+unknown"


def canonical_json(value: Any) -> bytes:
    """Compact, key-sorted JSON; the one serialisation used for ids, bodies and logs."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def plan_id(request: Request) -> str:
    """sha256 of the holoplan version and the canonical request with defaults filled."""
    body = canonical_json(
        {"holoplan": holoplan_version(), "request": request.model_dump(mode="json")}
    )
    return hashlib.sha256(body).hexdigest()


@dataclass(frozen=True)
class PlanOutcome:
    """A finished plan: its id, the response model, its JSON body and the MCAP log."""

    plan_id: str
    response: Response
    body: bytes
    log: bytes

    def data(self) -> dict[str, Any]:
        """The body parsed (for callers that want Python values)."""
        parsed: dict[str, Any] = orjson.loads(self.body)
        return parsed

    def without_log(self) -> bytes:
        """The body with ``log_url`` null (when the log could not be stored)."""
        return encode(self.response.model_copy(update={"log_url": None}))


def _fields(value: Any) -> Any:
    """orjson's fallback: a response model as its fields (models nest, arrays stay), a
    strided array (a column slice) as a C-contiguous copy."""
    if isinstance(value, BaseModel):
        return {name: getattr(value, name) for name in type(value).model_fields}
    if isinstance(value, np.ndarray):
        return np.ascontiguousarray(value, dtype=np.float64)
    raise TypeError(f"not JSON: {type(value).__name__}")


JSON_OPTIONS = orjson.OPT_SORT_KEYS | orjson.OPT_SERIALIZE_NUMPY
"""Sorted keys (deterministic bytes); numpy arrays written straight from their buffers."""


def encode(response: Response) -> bytes:
    """The response body: compact JSON, keys sorted, floats in shortest round-trip form.

    The sampled trajectory is held as numpy arrays (see :func:`_trajectory`) and written
    from them, so a large body exists once, as these bytes.
    """
    return orjson.dumps(response, default=_fields, option=JSON_OPTIONS)


RESPONSE_BYTES_PER_SAMPLE = {"chained_form": 140, "manipulator": 420}
"""Upper JSON size of one trajectory sample (every channel, shortest floats), bytes."""
RESPONSE_BYTES_FIXED = 1_000_000
"""Upper size of the rest of a response (schedule, up to 1404 candidates), bytes."""
RESPONSE_BYTES_PER_STEP = 1_000
"""Upper JSON size of one feedback step (reference, gains, both loops), bytes."""


def check_response_size(system: str, samples: int, settings: Settings, steps: int = 0) -> None:
    """422 ``response_too_large`` if the body would exceed ``max_response_bytes``
    (``samples`` trajectory samples, ``steps`` feedback control steps)."""
    size = (
        RESPONSE_BYTES_FIXED
        + samples * RESPONSE_BYTES_PER_SAMPLE[system]
        + steps * RESPONSE_BYTES_PER_STEP
    )
    if size > settings.max_response_bytes:
        fits = (settings.max_response_bytes - RESPONSE_BYTES_FIXED) // RESPONSE_BYTES_PER_SAMPLE[
            system
        ]
        raise ServiceError(
            422,
            "response_too_large",
            f"{samples} samples and {steps} feedback steps make a response of about "
            f"{size / 2**20:.0f} MiB, over the "
            f"{settings.max_response_bytes / 2**20:.0f} MiB limit: at most {fits} samples "
            "(lower sample_rate or duration)",
            argument="sample_rate",
        )


# ---------------------------------------------------------------------------- request


def bounds(settings: Settings) -> Bounds:
    """The service's limits as the planner's :class:`Bounds`."""
    return Bounds(
        min_duration=settings.min_duration,
        max_duration=settings.max_duration,
        max_sample_rate=settings.max_sample_rate,
        max_samples=settings.max_samples,
        max_input=settings.max_input,
        max_cost=settings.max_cost,
        max_feedback_rate=settings.max_feedback_rate,
        max_robustness_samples=settings.max_robustness_samples,
    )


def _pose(value: s.TaskPose | s.JointPose) -> ArmTaskPose | ArmJointPose:
    if isinstance(value, s.TaskPose):
        return ArmTaskPose(value.x, value.y, value.theta)
    return ArmJointPose((value.q[0], value.q[1], value.q[2]))


def _arm(spec: s.ArmSpec) -> Arm:
    links = tuple(
        Link(length=k.length, mass=k.mass, com=k.com, inertia=k.inertia) for k in spec.links
    )
    return Arm(links=(links[0], links[1], links[2]), base=(spec.base[0], spec.base[1]))


def _obstacle(spec: s.CircleObstacle | s.PolygonObstacle) -> Obstacle:
    if isinstance(spec, s.CircleObstacle):
        return Circle(center=(spec.center[0], spec.center[1]), radius=spec.radius)
    return ConvexPolygon(vertices=tuple((v[0], v[1]) for v in spec.vertices))


def _limits(spec: s.ChainedLimits | s.ArmLimits | None) -> Limits | None:
    return None if spec is None else Limits(**spec.model_dump())


def problem(request: Request) -> Problem:
    """The planner's :class:`Problem` for a validated request (same field names)."""
    common: dict[str, Any] = {
        "duration": request.duration,
        "holonomy": Holonomy(form=request.holonomy.form, sign=request.holonomy.sign),
        "ratio": request.ratio,
        "phase_order": None if request.phase_order is None else tuple(request.phase_order),
        "select": request.select,
        "refine": request.refine,
        "smooth": request.smooth,
        "limits": _limits(request.limits),
        "sample_rate": request.sample_rate,
        "validation": ValidationOptions(**request.validation.model_dump()),
        "feedback": None
        if request.feedback is None
        else FeedbackOptions(
            rate=request.feedback.rate,
            q=request.feedback.q,
            r=request.feedback.r,
            q_final=request.feedback.q_final,
        ),
        "robustness": None
        if request.robustness is None
        else RobustnessOptions(**request.robustness.model_dump()),
    }
    if isinstance(request, s.ChainedFormRequest):
        return Problem(start=tuple(request.start), goal=tuple(request.goal), **common)
    return Problem(
        start=_pose(request.start),
        goal=_pose(request.goal),
        arm=_arm(request.arm),
        chart_rotation=request.chart_rotation,
        obstacles=tuple(_obstacle(o) for o in request.obstacles),
        clearance_margin=request.clearance_margin,
        elbow=request.elbow,
        theta_margin=request.theta_margin,
        **common,
    )


# ---------------------------------------------------------------------------- response


def _finite(value: float) -> float:
    """Solver failures report inf; JSON has no inf, so they become the largest float."""
    return value if math.isfinite(value) else sys.float_info.max


Sampled = TypeVar("Sampled", bound=BaseModel)


def _trajectory(model: type[Sampled], **arrays: Any) -> Sampled:
    """A response model holding the planner's sample arrays themselves (no list copies).

    Built without validation: the arrays come from the planner, shape (N,) or (N, k),
    finite float64, and :func:`encode` writes them; :class:`PlanOutcome.data` and the
    tests read them back through the model's schema.
    """
    built: Sampled = model.model_construct(None, **arrays)
    return built


def _schedule(solution: Solution) -> s.Schedule:
    seed, refined = solution.seed, solution.refined
    amp = seed.amplitudes
    return s.Schedule(
        chebyshev=None
        if refined is None
        else s.ChebyshevSchedule(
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
        amplitudes=s.Amplitudes(
            a_xi1=amp.a_xi1,
            b_xi2=amp.b_xi2,
            a_holonomy=amp.a_holonomy,
            b_holonomy=amp.b_holonomy,
            holonomy_displacement=amp.holonomy_displacement,
        ),
        phases=[
            s.SchedulePhase(
                name=k.name,
                phase=k.phase,
                t_start=k.t_start,
                t_end=k.t_end,
                u1=s.InputTerm(sin=k.u_sin[0], cos=k.u_cos[0]),
                u2=s.InputTerm(sin=k.u_sin[1], cos=k.u_cos[1]),
            )
            for k in (seed.segments if refined is None else ())
        ],
    )


def _candidate(c: Candidate, clearance: float | None = None) -> s.CandidateReport:
    return s.CandidateReport(
        form=c.form,
        sign=c.sign,
        phase_order=list(c.phase_order),
        ratio=c.ratio,
        effort=c.effort,
        peak_u=list(c.peak_input),
        feasible=c.feasible,
        torque_effort=c.torque_effort,
        clearance=clearance,
    )


def _selection(choice: Choice | None) -> s.SelectionReport | None:
    if choice is None:
        return None
    clearances = choice.clearances or (None,) * len(choice.candidates)
    return s.SelectionReport(
        criterion=choice.criterion,
        chosen=choice.chosen,
        candidates=[_candidate(c, d) for c, d in zip(choice.candidates, clearances, strict=True)],
    )


def _limits_report(report: LimitReport | None, open_duration: bool) -> s.LimitsReport | None:
    if report is None:
        return None
    return s.LimitsReport(
        satisfied=report.satisfied,
        shortest_duration=report.shortest_duration,
        binding=report.binding,
        duration_from_limits=open_duration,
        bounds=[
            s.BoundReport(
                name=b.name,
                limit=b.limit,
                peak=b.peak,
                peak_time=b.peak_time,
                utilization=b.utilization,
                satisfied=b.satisfied,
            )
            for b in report.bounds
        ],
    )


def _refinement(solution: Solution) -> s.RefinementReport | None:
    refined = solution.refined
    if refined is None:
        return None
    return s.RefinementReport(
        seed_effort=refined.seed_effort,
        effort=refined.effort,
        effort_ratio=refined.effort / refined.seed_effort if refined.seed_effort > 0 else 1.0,
        seed_peak_u=list(solution.seed.peak_input),
        degree=refined.degree,
        smooth=refined.smooth,
        criterion=refine_criterion(solution.problem),
    )


def _jumps(jumps: list[PlannerJump]) -> list[s.InputJump]:
    return [s.InputJump(t=j.t, du1=j.du1, du2=j.du2) for j in jumps]


def _orientation(check: OrientationCheck) -> dict[str, Any]:
    return {
        "ok": check.ok,
        "min_margin": check.min_margin,
        "min_margin_time": check.min_margin_time,
        "max_sec_theta": check.max_sec_theta,
    }


def _simulation(sim: SimulationResult, validation: Validation) -> dict[str, Any]:
    return {
        "success": sim.success,
        "message": sim.message,
        "final_error": _finite(sim.final_error),
        "max_deviation": _finite(sim.max_deviation),
        "nfev": sim.nfev,
        "rtol": sim.rtol,
        "atol": sim.atol,
        "passed": validation.passed,
        "tolerance": validation.tolerance,
    }


def _loop(report: LoopReport) -> s.LoopReport:
    return _trajectory(
        s.LoopReport,
        final_pose_error=report.final_pose_error.tolist(),
        final_pose_error_max=report.final_pose_error_max,
        final_speeds=report.final_speeds.tolist(),
        final_speed_max=report.final_speed_max,
        max_deviation=report.max_deviation.tolist(),
        max_position_deviation=report.max_position_deviation,
        max_rate_deviation=report.max_rate_deviation,
        peak_torques=report.peak_torques.tolist(),
        states=report.states,
        torques=report.torques,
    )


def _spread(p: Percentiles) -> s.Spread:
    return s.Spread(p50=p.p50, p95=p.p95, max=p.max)


def _run(stats: RunStatistics) -> s.RunReport:
    return s.RunReport(
        final_pose_error=_spread(stats.final_pose_error),
        final_speed=_spread(stats.final_speed),
        peak_torque1=_spread(stats.peak_torque1),
        peak_torque2=_spread(stats.peak_torque2),
    )


def _tracking(solution: Solution) -> dict[str, Any]:
    tracking = solution.tracking
    if tracking is None:
        return {"feedback": None, "robustness": None}
    fb = tracking.feedback
    feedback = _trajectory(
        s.FeedbackReport,
        rate=fb.rate,
        t=fb.t,
        state_ref=fb.state_ref,
        tau_ref=fb.tau_ref,
        gains=fb.gains,
        closed_loop=_loop(tracking.closed_loop),
        open_loop=_loop(tracking.open_loop),
    )
    report = tracking.robustness
    robustness = None
    if report is not None:
        options = solution.problem.robustness
        assert options is not None
        w = report.worst
        robustness = s.RobustnessReport(
            samples=report.samples,
            seed=options.seed,
            closed_loop=_run(report.closed_loop),
            open_loop=_run(report.open_loop),
            worst=s.WorstSample(
                index=w.index,
                mass=w.mass.tolist(),
                inertia=w.inertia.tolist(),
                com=w.com.tolist(),
                com_offset=w.com_offset.tolist(),
                length=w.length.tolist(),
                q0=w.q0.tolist(),
                q_dot0=w.q_dot0.tolist(),
                input_gain=w.input_gain.tolist(),
            ),
        )
    return {"feedback": feedback, "robustness": robustness}


def _common(pid: str, solution: Solution) -> dict[str, Any]:
    """The fields both systems' responses have."""
    final = solution.plan
    jumps = _jumps(solution.input_jumps)
    form = solution.form
    return {
        "id": pid,
        "duration": final.duration,
        "period": solution.seed.period,
        "schedule": _schedule(solution),
        "effort": s.Effort(
            effort=final.effort,
            peak_u=list(final.peak_input),
            torque_effort=solution.torque_effort,
        ),
        "log_url": f"/plans/{pid}/log.mcap",
        "figure_url": f"/plans/{pid}/figure.png",
        "smoothness": s.Smoothness(continuous=not jumps, input_jumps=jumps),
        "selection": _selection(solution.selection),
        "limits": _limits_report(solution.limits, solution.duration_from_limits),
        "refinement": _refinement(solution),
        **_tracking(solution),
        "form_choice": s.FormChoiceReport(
            form=form.form,
            sign=form.sign,
            rule=form.rule,
            tried=list(form.tried),
        ),
    }


def _chained_response(
    pid: str, request: Request, solution: Solution, validation: Validation
) -> Response:
    traj = solution.trajectory
    end = solution.plan.final_state
    return s.ChainedPlanResponse(
        system="chained_form",
        trajectory=_trajectory(
            s.ChainedTrajectory, t=traj.t, xi=traj.xi, xi_dot=traj.xi_dot, u=traj.u
        ),
        final_state=s.ChainedFinalState(xi=end[:3].tolist(), xi_dot=end[3:].tolist()),
        validation=s.ChainedValidation(**_simulation(validation.chained, validation)),
        singularity=s.ChainedSingularity(**_orientation(solution.orientation)),
        **_common(pid, solution),
    )


def _arm_response(
    pid: str, request: Request, solution: Solution, validation: Validation
) -> Response:
    traj = solution.trajectory
    arm_plan = solution.arm_plan
    check = solution.arm_check
    full = validation.full_dynamics
    assert isinstance(traj, ArmTrajectory) and arm_plan is not None
    assert check is not None and full is not None
    clearance = solution.clearance
    end = len(traj.t) - 1
    assert isinstance(request, s.ManipulatorRequest)
    return s.ManipulatorPlanResponse(
        system="manipulator",
        arm=request.arm,
        obstacles=request.obstacles,
        elbow=arm_plan.elbow,
        chart_rotation=arm_plan.chart_rotation,
        clearance=None
        if clearance is None
        else s.ClearanceReport(
            distance=clearance.distance,
            lower_bound=clearance.lower_bound,
            time=clearance.time,
            link=clearance.link,
            obstacle=clearance.obstacle,
        ),
        trajectory=_trajectory(
            s.ManipulatorTrajectory,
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
        final_state=s.ManipulatorFinalState(
            **{
                key: getattr(traj, key)[end].tolist()
                for key in ("xi", "xi_dot", "chi", "chi_dot", "q", "q_dot")
            }
        ),
        validation=s.ManipulatorValidation(
            **_simulation(validation.chained, validation),
            full_dynamics=s.FullDynamicsReport(
                success=full.success,
                message=full.message,
                final_error_chi=_finite(full.final_error_chi),
                final_error_chi_dot=_finite(full.final_error_chi_dot),
                final_error_q=_finite(full.final_error_q),
                final_error_q_dot=_finite(full.final_error_q_dot),
                max_deviation_chi=_finite(full.max_deviation_chi),
                max_passive_residual=full.max_passive_residual,
                nfev=full.nfev,
            ),
        ),
        singularity=s.ManipulatorSingularity(
            **(_orientation(check.orientation) | {"ok": check.ok}),
            reachable=True,  # solve() raised motion_unreachable otherwise
            min_arm_margin=check.min_arm_margin,
            min_arm_margin_time=check.min_arm_margin_time,
            peak_tau=list(check.peak_tau),
            input_jumps=_jumps(solution.input_jumps),
        ),
        **_common(pid, solution),
    )


# ---------------------------------------------------------------------------- log


def _metadata(response: Response) -> dict[str, str]:
    schedule = response.schedule
    validation = response.validation
    return {
        "id": response.id,
        "system": response.system,
        "duration": repr(response.duration),
        "period": repr(response.period),
        "form": schedule.form,
        "sign": schedule.sign,
        "ratio": repr(schedule.ratio),
        "phase_order": ",".join(schedule.phase_order),
        "final_error": repr(validation.final_error),
        "select": str(response.selection.criterion) if response.selection else "none",
        "refined": str(response.refinement is not None).lower(),
        "continuous_inputs": str(response.smoothness.continuous).lower(),
        "effort": repr(response.effort.effort),
        "validation_passed": str(validation.passed).lower(),
        "holoplan_version": holoplan_version(),
    }


def _state_fields(x: FloatArray, x_dot: FloatArray, prefix: str) -> dict[str, FloatArray]:
    fields: dict[str, FloatArray] = {}
    for i in range(x.shape[1]):
        fields[f"{prefix}{i + 1}"] = x[:, i]
    for i in range(x.shape[1]):
        fields[f"{prefix}{i + 1}_dot"] = x_dot[:, i]
    return fields


CIRCLE_OUTLINE_POINTS = 48
"""Vertices of the polygon that draws a circular obstacle in the log's 3D scene."""


def _log(request: Request, solution: Solution, response: Response, deadline: Deadline) -> bytes:
    traj = solution.trajectory
    series: dict[str, dict[str, FloatArray]] = {
        "/inputs": {"u1": traj.u[:, 0], "u2": traj.u[:, 1]},
        "/chained_state": _state_fields(traj.xi, traj.xi_dot, "xi"),
    }
    metadata = _metadata(response)
    timed = _feedback_channels(solution)
    if not isinstance(traj, ArmTrajectory):
        return write_plan_log(
            request=request.model_dump(mode="json"),
            metadata=metadata,
            t=traj.t,
            series=series,
            deadline=deadline,
            timed_series=timed,
        )
    arm_plan = solution.arm_plan
    assert arm_plan is not None and isinstance(response, s.ManipulatorPlanResponse)
    obstacles = solution.problem.obstacles
    series |= {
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
    clearance = response.clearance
    return write_plan_log(
        request=request.model_dump(mode="json"),
        metadata=metadata
        | {
            "elbow": arm_plan.elbow,
            "chart_rotation": repr(arm_plan.chart_rotation),
            "obstacles": str(len(obstacles)),
            "clearance": "none" if clearance is None else repr(clearance.distance),
        },
        t=traj.t,
        series=series,
        arm_points=arm_points(arm_plan.arm, traj.q),
        outlines=[outline(o, CIRCLE_OUTLINE_POINTS) for o in obstacles],
        deadline=deadline,
        timed_series=timed,
    )


def _held(torques: FloatArray) -> FloatArray:
    """Step torques (N, 2) at the N step starts and at t_f (the last step's, still held)."""
    return np.vstack([torques, torques[-1:]])


TimedSeries = list[tuple[FloatArray, dict[str, dict[str, FloatArray]]]]


def _feedback_channels(solution: Solution) -> TimedSeries:
    """The controller's channels, on its own time base: ``/feedback`` at every step start
    (reference x_ref, feedforward, gains K[i][j]) and ``/closed_loop`` at every step start
    and t_f (the nominal closed-loop state and held torques, and the worst Monte Carlo
    sample's), so Foxglove plots reference against closed loop."""
    tracking = solution.tracking
    if tracking is None:
        return []
    fb = tracking.feedback
    names = ("q1", "q2", "q3", "q1_dot", "q2_dot", "q3_dot")
    if solution.arm_plan is None:
        names = ("xi1", "xi2", "xi3", "xi1_dot", "xi2_dot", "xi3_dot")
    inputs = ("tau1", "tau2") if solution.arm_plan is not None else ("u1", "u2")
    reference: dict[str, FloatArray] = {f"{n}_ref": fb.state_ref[:, i] for i, n in enumerate(names)}
    reference |= {f"{n}_ref": fb.tau_ref[:, i] for i, n in enumerate(inputs)}
    reference |= {f"k{i + 1}_{j + 1}": fb.gains[:, i, j] for i in range(2) for j in range(6)}
    closed = tracking.closed_loop
    loop: dict[str, FloatArray] = {n: closed.states[:, i] for i, n in enumerate(names)}
    held = _held(closed.torques)
    loop |= {n: held[:, i] for i, n in enumerate(inputs)}
    worst = tracking.worst_closed_loop
    if worst is not None:
        loop |= {f"worst_{n}": worst.states[:, i] for i, n in enumerate(names)}
        worst_held = _held(worst.torques)
        loop |= {f"worst_{n}": worst_held[:, i] for i, n in enumerate(inputs)}
    ends = np.append(fb.t, fb.duration)
    return [(fb.t, {"/feedback": reference}), (ends, {"/closed_loop": loop})]


def figure(data: Mapping[str, Any], fmt: Literal["png", "svg"]) -> bytes:
    """The figure of a plan from its response alone (``data``, parsed): the arm and the
    obstacles are the response's own echo of the request."""
    arm_points_: FloatArray | None = None
    outlines: list[FloatArray] = []
    if data.get("system") == "manipulator":
        arm = _arm(s.ArmSpec.model_validate(data["arm"]))
        q = np.asarray(data["trajectory"]["q"], dtype=np.float64)
        arm_points_ = arm_points(arm, q)
        adapter: TypeAdapter[list[s.CircleObstacle | s.PolygonObstacle]] = TypeAdapter(
            list[s.Obstacle]
        )
        outlines = [
            outline(_obstacle(o), CIRCLE_OUTLINE_POINTS)
            for o in adapter.validate_python(data["obstacles"])
        ]
    return render_figure(data, fmt, arm_points=arm_points_, obstacles=outlines, dense=_dense(data))


FIGURE_GRID = 2401
"""Times (plus every boundary) at which a figure's curves are evaluated."""


def _dense(data: Mapping[str, Any]) -> Dense:
    """The plan's chained samples on a fine grid, evaluated by the planner from the
    response's own schedule (the same form, sign, ratio, order, ends and duration give
    the same plan); a refined plan's from its Chebyshev series."""
    schedule = data["schedule"]
    duration = float(data["duration"])
    start = data["trajectory"]["xi"][0]
    goal = data["final_state"]["xi"]
    seed = plan(
        start,
        goal,
        duration,
        form=schedule["form"],
        sign=schedule["sign"],
        ratio=schedule["ratio"],
        phase_order=schedule["phase_order"],
    )
    motion: ChainedMotion = seed
    cheb = schedule.get("chebyshev")
    if cheb is not None:
        motion = RefinedPlan.from_inputs(seed, cheb["u1"], cheb["u2"])
    traj = motion.evaluate(grid_with_boundaries(motion, FIGURE_GRID))
    return Dense(traj.t, traj.u, traj.xi, traj.xi_dot)


def warm_up() -> float:
    """Compile (or load from the cache) every compiled kernel: the validations' and the
    feedback's; seconds it took. The app calls it at startup, before serving."""
    start = time.perf_counter()
    compiled.warm_up()
    feedback_kernels.warm_up()
    return time.perf_counter() - start


# ---------------------------------------------------------------------------- entry


def check_request(request: Request, settings: Settings) -> None:
    """Refuse at once what :func:`plan_request` would refuse before planning, and a
    response over ``max_response_bytes`` (for a given duration; an open one is checked
    once computed)."""
    check_problem(problem(request), bounds(settings))
    if request.duration is not None:
        tracked = request.feedback is not None or request.robustness is not None
        rate = request.feedback.rate if request.feedback is not None else 1000.0
        check_response_size(
            request.system,
            sample_count(request.duration, request.sample_rate),
            settings,
            math.ceil(request.duration * rate) if tracked else 0,
        )


def plan_request(
    request: Request, settings: Settings, pid: str, deadline: Deadline | None = None
) -> PlanOutcome:
    """Solve, validate and log a request (``pid`` from :func:`plan_id`).

    The whole work must finish by ``deadline`` (default ``settings.request_timeout`` s
    from now); otherwise DeadlineExceededError (503, nothing stored).
    """
    if deadline is None:
        deadline = Deadline(settings.request_timeout)
    solution = solve(problem(request), bounds=bounds(settings), deadline=deadline)
    steps = 0 if solution.tracking is None else solution.tracking.feedback.t.size
    check_response_size(request.system, solution.times.size, settings, steps)
    validation = solution.validate(deadline=deadline)
    build = _arm_response if solution.arm_plan is not None else _chained_response
    response = build(pid, request, solution, validation)
    log = _log(request, solution, response, deadline)
    check(deadline, "the response")
    return PlanOutcome(pid, response, encode(response), log)
