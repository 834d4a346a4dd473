"""A validated request as the planner's problem, and the settings as its bounds."""

from __future__ import annotations

from typing import Any, Literal, TypedDict

import planner
from service.contract import PlanRequestModel
from service.contract import requests as rq
from service.settings import Settings

__all__ = ["arm", "arm_spec", "bounds", "problem"]


def bounds(settings: Settings) -> planner.Bounds:
    """The service's limits as the planner's :class:`~planner.Bounds`."""
    return planner.Bounds(
        min_duration=settings.min_duration,
        max_duration=settings.max_duration,
        max_sample_rate=settings.max_sample_rate,
        max_samples=settings.max_samples,
        max_input=settings.max_input,
        max_cost=settings.max_cost,
        max_memory=settings.max_plan_memory,
        max_feedback_rate=settings.max_feedback_rate,
        max_robustness_samples=settings.max_robustness_samples,
    )


def _pose(value: rq.TaskPose | rq.JointPose) -> planner.TaskPose | planner.JointPose:
    if isinstance(value, rq.TaskPose):
        return planner.TaskPose(value.x, value.y, value.theta)
    return planner.JointPose((value.q[0], value.q[1], value.q[2]))


def arm_spec(spec: rq.ArmSpec | rq.UrdfArmSpec) -> rq.ArmSpec:
    """The link-list spec of an arm spec: itself, or its URDF read
    (:func:`service.planning.urdf.arm_spec_from_urdf`; 422 ``urdf_invalid``)."""
    if isinstance(spec, rq.ArmSpec):
        return spec
    from service.planning.urdf import arm_spec_from_urdf  # the parser only when used

    return arm_spec_from_urdf(spec.urdf, (spec.gravity[0], spec.gravity[1]))


def arm(spec: rq.ArmSpec | rq.UrdfArmSpec) -> planner.Arm:
    """The planner's arm of an arm spec (a URDF read by :func:`arm_spec`)."""
    spec = arm_spec(spec)
    links = tuple(
        planner.Link(
            length=k.length,
            mass=k.mass,
            com=k.com,
            inertia=k.inertia,
            damping=k.damping,
            friction=k.friction,
        )
        for k in spec.links
    )
    return planner.Arm(
        links=(links[0], links[1], links[2]),
        base=(spec.base[0], spec.base[1]),
        gravity=(spec.gravity[0], spec.gravity[1]),
    )


def _obstacle(spec: rq.CircleObstacle | rq.PolygonObstacle) -> planner.Obstacle:
    if isinstance(spec, rq.CircleObstacle):
        return planner.Circle(center=(spec.center[0], spec.center[1]), radius=spec.radius)
    return planner.ConvexPolygon(vertices=tuple((v[0], v[1]) for v in spec.vertices))


class _Options(TypedDict):
    """The fields every problem type shares (:class:`~planner.PlanOptions`)."""

    duration: float | None
    holonomy: planner.Holonomy
    ratio: float | None
    phase_order: tuple[str, ...] | None
    select: str | None
    refine: bool | Literal["effort", "torque"]
    smooth: bool
    sample_rate: float
    validation: planner.ValidationOptions
    feedback: planner.FeedbackOptions | None
    robustness: planner.RobustnessOptions | None


def _options(request: PlanRequestModel) -> _Options:
    fb = request.feedback
    return {
        "duration": request.duration,
        "holonomy": planner.Holonomy(form=request.holonomy.form, sign=request.holonomy.sign),
        "ratio": request.ratio,
        "phase_order": None if request.phase_order is None else tuple(request.phase_order),
        "select": request.select,
        "refine": request.refine,
        "smooth": request.smooth,
        "sample_rate": request.sample_rate,
        "validation": planner.ValidationOptions(**request.validation.model_dump()),
        "feedback": None
        if fb is None
        else planner.FeedbackOptions(
            rate=fb.rate,
            q=fb.q,
            r=fb.r,
            q_final=fb.q_final,
            delay_steps=fb.delay_steps,
            hold=fb.hold,
            integral=fb.integral,
            feedforward=fb.feedforward,
        ),
        "robustness": None
        if request.robustness is None
        else planner.RobustnessOptions(**_robustness(request.robustness)),
    }


def _robustness(spec: rq.RobustnessSpec) -> dict[str, Any]:
    """The Monte Carlo's options (per-joint magnitudes as tuples)."""
    values = spec.model_dump()
    for name in ("damping", "friction"):
        if isinstance(values[name], list):
            values[name] = tuple(values[name])
    return values


def chained_problem(request: rq.ChainedFormRequest) -> planner.ChainedProblem:
    """The planner's problem of a chained-form request (same field names)."""
    limits = request.limits
    return planner.ChainedProblem(
        start=tuple(request.start),
        goal=tuple(request.goal),
        limits=None if limits is None else planner.ChainedLimits(**limits.model_dump()),
        **_options(request),
    )


def arm_problem(request: rq.ManipulatorRequest) -> planner.ArmProblem:
    """The planner's problem of an arm request (same field names)."""
    limits = request.limits
    return planner.ArmProblem(
        start=_pose(request.start),
        goal=_pose(request.goal),
        arm=arm(request.arm),
        limits=None if limits is None else planner.ArmLimits(**limits.model_dump()),
        chart_rotation=request.chart_rotation,
        obstacles=tuple(_obstacle(o) for o in request.obstacles),
        clearance_margin=request.clearance_margin,
        elbow=request.elbow,
        theta_margin=request.theta_margin,
        **_options(request),
    )


def problem(request: PlanRequestModel) -> planner.Problem:
    """The planner's problem for a validated request."""
    if isinstance(request, rq.ChainedFormRequest):
        return chained_problem(request)
    return arm_problem(request)
