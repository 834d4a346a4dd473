"""Turn a validated request into planner calls, and planner results into the response.

Everything numerical happens in :mod:`planner`; this module only checks the service's
limits, assembles the JSON body, and samples the signals for the MCAP log.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from planner import ChainedPlan, plan, simulate
from planner.arm.arm_plan import (
    ArmEndpoints,
    ArmPlan,
    Pose,
    arm_endpoints,
    assemble,
    chained_endpoints,
    resolve_chart,
)
from planner.arm.arm_plan import JointPose as ArmJointPose
from planner.arm.arm_plan import TaskPose as ArmTaskPose
from planner.options.avoidance import Avoidance, avoid_obstacles, certified_clearance
from planner.options.checks import OrientationCheck, arm_check, input_jumps, orientation_check
from planner.errors import CollisionError
from planner.core.holonomy import HOLONOMY_FORMS, SMOOTH_FORMS
from planner.options.limits import LimitReport, arm_limits, chained_limits
from planner.arm.manipulator import Arm, Link
from planner.arm.multibody import simulate_arm
from planner.options.obstacles import Circle, ConvexPolygon, Obstacle
from planner.options.refine import RefinedPlan, refine
from planner.core.sampling import sample_count
from planner.options.selection import PHASE_ORDERS, Candidate, Selection, select_plan
from service.errors import ServiceError
from service.mcap_log import write_plan_log
from service.schemas import (
    ArmSpec,
    ChainedFormRequest,
    CircleObstacle,
    JointPose,
    ManipulatorRequest,
    PolygonObstacle,
    TaskPose,
)
from service.settings import Settings

FloatArray = NDArray[np.float64]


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


def plan_id(request: ChainedFormRequest | ManipulatorRequest) -> str:
    """sha256 of the holoplan version and the canonical request with defaults filled."""
    body = canonical_json(
        {"holoplan": holoplan_version(), "request": request.model_dump(mode="json")}
    )
    return hashlib.sha256(body).hexdigest()


@dataclass(frozen=True)
class PlanOutcome:
    """A finished plan: its id, the response body (bytes) and the MCAP log."""

    plan_id: str
    body: dict[str, Any]
    log: bytes


def check_limits(
    request: ChainedFormRequest | ManipulatorRequest, settings: Settings, duration: float
) -> None:
    """Refuse requests outside the configured limits, naming the field (422)."""
    if not settings.min_duration <= duration <= settings.max_duration:
        raise ServiceError(
            422,
            "duration_out_of_range",
            f"duration must lie in [{settings.min_duration}, {settings.max_duration}] s; "
            f"got {duration}",
            argument="duration",
        )
    if request.sample_rate > settings.max_sample_rate:
        raise ServiceError(
            422,
            "sample_rate_out_of_range",
            f"sample_rate must be <= {settings.max_sample_rate} Hz; got {request.sample_rate}",
            argument="sample_rate",
        )
    n = sample_count(duration, request.sample_rate)
    if n > settings.max_samples:
        raise ServiceError(
            422,
            "too_many_samples",
            f"duration * sample_rate gives {n} samples; the limit is {settings.max_samples}",
            argument="sample_rate",
        )


def _conflict(detail: str, argument: str) -> ServiceError:
    return ServiceError(422, "conflicting_options", detail, argument=argument)


def check_options(request: ChainedFormRequest | ManipulatorRequest) -> None:
    """Refuse option combinations that contradict each other (422 conflicting_options).

    Only refusals depend on which fields were sent; what is planned depends on the
    request with its defaults filled, so equal plan ids always mean equal plans.
    """
    sent = request.model_fields_set
    if request.select is not None:
        for name in ("holonomy", "ratio", "phase_order"):
            if name in sent:
                raise _conflict(
                    f"'select' chooses {name} itself: leave '{name}' out of the request", name
                )
    elif (
        request.smooth
        and not request.refine
        and _form_sent(request)
        and request.holonomy.form not in SMOOTH_FORMS
    ):
        raise _conflict(
            f"form {request.holonomy.form!r} has input jumps; 'smooth' needs one of "
            f"{list(SMOOTH_FORMS)} (or 'select', or 'refine')",
            "holonomy",
        )
    if isinstance(request, ManipulatorRequest) and request.obstacles:
        sign_sent = "holonomy" in sent and "sign" in request.holonomy.model_fields_set
        for name, given in (("ratio", "ratio" in sent), ("holonomy", sign_sent)):
            if given:
                raise _conflict(
                    "with obstacles the ratio and the sign are chosen for clearance: leave "
                    f"'{'holonomy.sign' if name == 'holonomy' else name}' out of the request",
                    name,
                )
    bounded = request.limits is not None and any(
        v is not None for v in request.limits.model_dump().values()
    )
    if request.duration is None and not bounded:
        raise ServiceError(
            422,
            "duration_required",
            "give a duration, or limits (at least one bound) from which the shortest "
            "duration is computed",
            argument="duration",
        )


def _form_sent(request: ChainedFormRequest | ManipulatorRequest) -> bool:
    return "holonomy" in request.model_fields_set and "form" in request.holonomy.model_fields_set


def _selectable(request: ChainedFormRequest | ManipulatorRequest) -> tuple[str, ...]:
    """The forms 'select' (and the obstacle search with it) may choose from."""
    return SMOOTH_FORMS if request.smooth and not request.refine else tuple(HOLONOMY_FORMS)


def _form(request: ChainedFormRequest | ManipulatorRequest) -> str:
    """The holonomy form to plan with when nothing is selected."""
    if request.smooth and not request.refine and not _form_sent(request):
        return SMOOTH_FORMS[0]
    return request.holonomy.form


@dataclass(frozen=True, eq=False)
class _Built:
    """A plan built for one duration: the holonomy seed, the final plan, how chosen."""

    seed: ChainedPlan
    final: ChainedPlan | RefinedPlan
    selection: dict[str, Any] | None


def _candidate_body(c: Candidate, distance: float | None = None) -> dict[str, Any]:
    return {
        "form": c.form,
        "sign": c.sign,
        "phase_order": list(c.phase_order),
        "ratio": c.ratio,
        "effort": c.effort,
        "peak_u": list(c.peak_input),
        "feasible": c.feasible,
        "clearance": distance,
    }


def _selection_body(selection: Selection) -> dict[str, Any]:
    return {
        "criterion": selection.criterion,
        "chosen": selection.chosen,
        "candidates": [_candidate_body(c) for c in selection.candidates],
    }


def _finish(
    request: ChainedFormRequest | ManipulatorRequest,
    seed: ChainedPlan,
    selection: dict[str, Any] | None,
) -> _Built:
    final: ChainedPlan | RefinedPlan = (
        refine(seed, smooth=request.smooth) if request.refine else seed
    )
    return _Built(seed, final, selection)


def _build_chained(
    request: ChainedFormRequest | ManipulatorRequest,
    start: Any,
    goal: Any,
    duration: float,
    feasible: Callable[[ChainedPlan], bool] | None = None,
) -> _Built:
    """Seed by selection or by the request's parameters, then refine if asked."""
    if request.select is not None:
        selection = select_plan(
            start, goal, duration, request.select, forms=_selectable(request), feasible=feasible
        )
        return _finish(request, selection.plan, _selection_body(selection))
    return _finish(request, _requested_plan(request, start, goal, duration), None)


def _requested_plan(
    request: ChainedFormRequest | ManipulatorRequest, start: Any, goal: Any, duration: float
) -> ChainedPlan:
    """The holonomy plan with the request's own form, sign, ratio and phase order."""
    return plan(
        start,
        goal,
        duration,
        form=_form(request),
        sign=request.holonomy.sign,
        ratio=request.ratio,
        phase_order=request.phase_order,
    )


def _limits_body(report: LimitReport, open_duration: bool) -> dict[str, Any]:
    return {
        "satisfied": report.satisfied,
        "shortest_duration": report.shortest_duration,
        "binding": report.binding,
        "duration_from_limits": open_duration,
        "bounds": [
            {
                "name": b.name,
                "limit": b.limit,
                "peak": b.peak,
                "peak_time": b.peak_time,
                "utilization": b.utilization,
                "satisfied": b.satisfied,
            }
            for b in report.bounds
        ],
    }


SCOUT_DURATION = 1.0
"""s: duration of the first plan when the duration is left to the limits (any would do:
the path does not depend on it, and the peaks scale exactly)."""


def _duration_from(report: LimitReport, settings: Settings) -> float:
    """The shortest duration meeting ``report``'s bounds that the service accepts, s."""
    shortest = report.shortest_duration
    if shortest > settings.max_duration:
        raise ServiceError(
            422,
            "limits_unreachable",
            f"meeting the limits takes {shortest:.6g} s ({report.binding} binds), longer than "
            f"the longest duration served, {settings.max_duration} s",
            argument="limits",
        )
    return max(shortest, settings.min_duration)


def _check_inputs(chained: ChainedPlan | RefinedPlan, settings: Settings) -> None:
    peak = max(chained.peak_input)
    if not peak <= settings.max_input:
        raise ServiceError(
            422,
            "input_overflow",
            f"the plan needs |u| up to {peak:.3g} per s^2, over the limit {settings.max_input:g}: "
            "lengthen the duration or shorten the move",
            argument="duration",
        )


def _rows(array: FloatArray) -> list[list[float]]:
    rows: list[list[float]] = array.tolist()
    return rows


def schedule_body(chained: ChainedPlan, refined: RefinedPlan | None = None) -> dict[str, Any]:
    """The closed-form schedule: per segment, u_i = sin*sin(omega tau) + cos*cos(omega tau).

    With a refined plan the inputs are its Chebyshev series and ``phases`` is empty; the
    other fields describe ``chained``, the holonomy plan it started from.
    """
    amp = chained.amplitudes
    chebyshev = None
    if refined is not None:
        chebyshev = {
            "degree": refined.degree,
            "u1": refined.input_coefficients[0].tolist(),
            "u2": refined.input_coefficients[1].tolist(),
        }
    return {
        "chebyshev": chebyshev,
        "omega": chained.omega,
        "period": chained.period,
        "form": chained.form.name,
        "sign": chained.sign,
        "ratio": chained.ratio,
        "phase_order": list(chained.phase_order),
        "amplitudes": {
            "a_xi1": amp.a_xi1,
            "b_xi2": amp.b_xi2,
            "a_holonomy": amp.a_holonomy,
            "b_holonomy": amp.b_holonomy,
            "holonomy_displacement": amp.holonomy_displacement,
        },
        "phases": [
            {
                "name": s.name,
                "phase": s.phase,
                "t_start": s.t_start,
                "t_end": s.t_end,
                "u1": {"sin": s.u_sin[0], "cos": s.u_cos[0]},
                "u2": {"sin": s.u_sin[1], "cos": s.u_cos[1]},
            }
            for s in (chained.segments if refined is None else ())
        ],
    }


def _orientation(check: OrientationCheck) -> dict[str, Any]:
    return {
        "ok": check.ok,
        "min_margin": check.min_margin,
        "min_margin_time": check.min_margin_time,
        "max_sec_theta": check.max_sec_theta,
    }


def _validation_body(
    chained: ChainedPlan | RefinedPlan,
    t: FloatArray,
    request: ChainedFormRequest | ManipulatorRequest,
) -> dict[str, Any]:
    options = request.validation
    sim = simulate(chained, t, rtol=options.rtol, atol=options.atol)
    move = chained.goal - chained.start
    # xi3 moves by xi2 * d1 while xi1 moves, and by ~d1 d2 in the holonomy loop: a large
    # xi2 or a large move makes xi3 (and the integrator's error on it) that large too
    scale = max(
        1.0,
        float(np.max(np.abs(move))),
        abs(float(chained.start[1] * move[0])),
        abs(float(move[0] * move[1])),
    )
    passed = (
        sim.success
        and sim.final_error <= options.tolerance * scale
        and sim.max_deviation <= options.tolerance * scale
    )
    return {
        "success": sim.success,
        "message": sim.message,
        "final_error": _finite(sim.final_error),
        "max_deviation": _finite(sim.max_deviation),
        "nfev": sim.nfev,
        "rtol": sim.rtol,
        "atol": sim.atol,
        "passed": bool(passed),
        "tolerance": options.tolerance,
    }


def _finite(value: float) -> float:
    """Solver failures report inf; JSON has no inf, so they become the largest float."""
    return value if math.isfinite(value) else float(np.finfo(np.float64).max)


def _metadata(body: dict[str, Any]) -> dict[str, str]:
    schedule = body["schedule"]
    validation = body["validation"]
    return {
        "id": body["id"],
        "system": body["system"],
        "duration": repr(body["duration"]),
        "period": repr(body["period"]),
        "form": schedule["form"],
        "sign": schedule["sign"],
        "ratio": repr(schedule["ratio"]),
        "phase_order": ",".join(schedule["phase_order"]),
        "final_error": repr(validation["final_error"]),
        "select": str(body["selection"]["criterion"]) if body["selection"] else "none",
        "refined": str(body["refinement"] is not None).lower(),
        "continuous_inputs": str(body["smoothness"]["continuous"]).lower(),
        "effort": repr(body["effort"]["effort"]),
        "validation_passed": str(validation["passed"]).lower(),
        "holoplan_version": holoplan_version(),
    }


def _jumps(final: ChainedPlan | RefinedPlan) -> list[dict[str, float]]:
    return [{"t": j.t, "du1": j.du1, "du2": j.du2} for j in input_jumps(final)]


def _body(
    pid: str,
    system: str,
    built: _Built,
    limits: dict[str, Any] | None,
    t: FloatArray,
    xi: FloatArray,
    xi_dot: FloatArray,
    u: FloatArray,
) -> dict[str, Any]:
    """The fields every response has; callers add validation, singularity, final state."""
    seed, final = built.seed, built.final
    refined = final if isinstance(final, RefinedPlan) else None
    jumps = _jumps(final)
    return {
        "id": pid,
        "system": system,
        "duration": final.duration,
        "period": seed.period,
        "schedule": schedule_body(seed, refined),
        "trajectory": {"t": t.tolist(), "xi": _rows(xi), "xi_dot": _rows(xi_dot), "u": _rows(u)},
        "effort": {"effort": final.effort, "peak_u": list(final.peak_input)},
        "log_url": f"/plans/{pid}/log.mcap",
        "smoothness": {"continuous": not jumps, "input_jumps": jumps},
        "selection": built.selection,
        "limits": limits,
        "refinement": None
        if refined is None
        else {
            "seed_effort": refined.seed_effort,
            "effort": refined.effort,
            "effort_ratio": refined.effort / refined.seed_effort
            if refined.seed_effort > 0
            else 1.0,
            "seed_peak_u": list(seed.peak_input),
            "degree": refined.degree,
            "smooth": refined.smooth,
        },
    }


def _chained_series(xi: FloatArray, xi_dot: FloatArray, u: FloatArray) -> dict[str, Any]:
    return {
        "/inputs": {"u1": u[:, 0], "u2": u[:, 1]},
        "/chained_state": _state_fields(xi, xi_dot, "xi"),
    }


def plan_chained(request: ChainedFormRequest, settings: Settings, pid: str) -> PlanOutcome:
    """Plan, sample, validate and log a chained-form request.

    The caller has run :func:`check_options` and computed ``pid`` (:func:`plan_id`).
    """
    u_max = (request.limits.u1_max, request.limits.u2_max) if request.limits is not None else None

    def build(duration: float) -> tuple[_Built, LimitReport | None]:
        built = _build_chained(request, request.start, request.goal, duration)
        return built, None if u_max is None else chained_limits(built.final, u_max)

    built, report, _ = _with_duration(request, settings, build)
    final = built.final
    _check_inputs(final, settings)
    t = final.sample_times(request.sample_rate)
    traj = final.evaluate(t)
    limits = None if report is None else _limits_body(report, request.duration is None)
    body = _body(pid, "chained_form", built, limits, t, traj.xi, traj.xi_dot, traj.u)
    end = final.final_state
    body["final_state"] = {"xi": end[:3].tolist(), "xi_dot": end[3:].tolist()}
    body["validation"] = _validation_body(final, t, request)
    body["singularity"] = _orientation(orientation_check(t, traj.xi[:, 1]))
    log = write_plan_log(
        request=request.model_dump(mode="json"),
        metadata=_metadata(body),
        t=t,
        series=_chained_series(traj.xi, traj.xi_dot, traj.u),
    )
    return PlanOutcome(pid, body, log)


Report = TypeVar("Report")


def _with_duration(
    request: ChainedFormRequest | ManipulatorRequest,
    settings: Settings,
    build: Callable[[float], tuple[Report, LimitReport | None]],
) -> tuple[Report, LimitReport | None, float]:
    """Build at the request's duration or, left open, at the shortest one the limits allow.

    The open case builds once at :data:`SCOUT_DURATION`, computes the shortest duration
    in closed form and builds again there; the limits are then checked on that plan.
    """
    if request.duration is not None:
        check_limits(request, settings, request.duration)
        built, report = build(request.duration)
        return built, report, request.duration
    _, scout = build(SCOUT_DURATION)
    assert scout is not None  # check_options: an open duration comes with limits
    duration = _duration_from(scout, settings)
    check_limits(request, settings, duration)
    built, report = build(duration)
    return built, report, duration


def _state_fields(x: FloatArray, x_dot: FloatArray, prefix: str) -> dict[str, FloatArray]:
    fields: dict[str, FloatArray] = {}
    for i in range(x.shape[1]):
        fields[f"{prefix}{i + 1}"] = x[:, i]
    for i in range(x.shape[1]):
        fields[f"{prefix}{i + 1}_dot"] = x_dot[:, i]
    return fields


def _pose(value: TaskPose | JointPose) -> Pose:
    if isinstance(value, TaskPose):
        return ArmTaskPose(value.x, value.y, value.theta)
    return ArmJointPose((value.q[0], value.q[1], value.q[2]))


def _arm(spec: ArmSpec) -> Arm:
    links = tuple(
        Link(length=k.length, mass=k.mass, com=k.com, inertia=k.inertia) for k in spec.links
    )
    return Arm(links=(links[0], links[1], links[2]), base=(spec.base[0], spec.base[1]))


def _obstacle(spec: CircleObstacle | PolygonObstacle) -> Obstacle:
    if isinstance(spec, CircleObstacle):
        return Circle(center=(spec.center[0], spec.center[1]), radius=spec.radius)
    return ConvexPolygon(vertices=tuple((v[0], v[1]) for v in spec.vertices))


CIRCLE_OUTLINE_POINTS = 48
"""Vertices of the polygon that draws a circular obstacle in the log's 3D scene."""


def _outline(obstacle: Obstacle) -> FloatArray:
    """The obstacle's outline in the task plane, shape (M, 2), m (for the log)."""
    if isinstance(obstacle, Circle):
        angle = np.linspace(0.0, 2.0 * np.pi, CIRCLE_OUTLINE_POINTS, endpoint=False)
        centre = np.array(obstacle.center)
        return centre + obstacle.radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return np.array(obstacle.vertices, dtype=np.float64)


FEASIBILITY_SAMPLES = 129
"""Times at which a selection candidate is checked to be reachable and regular."""


def _arm_feasible(ends: ArmEndpoints, phi: float) -> Callable[[ChainedPlan], bool]:
    def feasible(chained: ChainedPlan) -> bool:
        arm_plan = assemble(ends, phi, chained)
        arm_plan.evaluate(np.linspace(0.0, chained.duration, FEASIBILITY_SAMPLES))
        return True  # evaluate() raised otherwise

    return feasible


def _avoidance_selection(avoidance: Avoidance) -> dict[str, Any]:
    return {
        "criterion": "clearance",
        "chosen": avoidance.chosen,
        "candidates": [
            _candidate_body(c, d)
            for c, d in zip(avoidance.candidates, avoidance.clearances, strict=True)
        ],
    }


def _clearance_body(
    arm_plan: ArmPlan, obstacles: list[Obstacle], t: FloatArray, *, refined: bool
) -> dict[str, Any] | None:
    """The final plan's certified clearance (samples plus a fine grid); 422 unless > 0."""
    if not obstacles:
        return None
    certified = certified_clearance(arm_plan, obstacles, t)
    result, times = certified.clearance, certified.times
    assert result.sample is not None and result.link is not None
    assert result.obstacle is not None
    when = float(times[result.sample])
    if certified.lower_bound <= 0.0:
        what = "touches" if not result.collision_free else "cannot be certified clear of"
        raise CollisionError(
            f"the plan's link {result.link} {what} obstacle {result.obstacle} near t = {when} s"
            + (" (the refinement ignores obstacles: plan without 'refine')" if refined else ""),
            argument="obstacles",
        )
    return {
        "distance": result.distance,
        "lower_bound": certified.lower_bound,
        "time": when,
        "link": result.link,
        "obstacle": result.obstacle,
    }


def plan_manipulator(request: ManipulatorRequest, settings: Settings, pid: str) -> PlanOutcome:
    """Plan, sample, validate (chained form and full dynamics) and log an arm request.

    The caller has run :func:`check_options` and computed ``pid`` (:func:`plan_id`).

    The full-dynamics validation must finish within ``settings.request_timeout`` s;
    otherwise the planner raises ValidationTimeoutError (503, nothing stored).
    """
    deadline = time.monotonic() + settings.request_timeout
    arm = _arm(request.arm)
    ends = arm_endpoints(
        arm,
        _pose(request.start),
        _pose(request.goal),
        elbow=request.elbow,
        theta_margin=request.theta_margin,
    )
    obstacles = [_obstacle(o) for o in request.obstacles]
    limits = request.limits
    tau_max = (None, None) if limits is None else (limits.tau1_max, limits.tau2_max)
    speed_max = (
        (None, None, None)
        if limits is None
        else (limits.q1_dot_max, limits.q2_dot_max, limits.q3_dot_max)
    )
    chart: list[float] = []

    def build(duration: float) -> tuple[tuple[_Built, ArmPlan], LimitReport | None]:
        if not chart:  # the path, so the best chart, does not depend on the duration

            def seed_planner(xi0: FloatArray, xi1: FloatArray) -> ChainedPlan:
                return _requested_plan(request, xi0, xi1, duration)

            chart.append(resolve_chart(ends, request.chart_rotation, seed_planner))
        phi = chart[0]
        if obstacles:
            free = request.select is not None
            avoidance = avoid_obstacles(
                ends,
                phi,
                duration,
                obstacles,
                forms=_selectable(request) if free else (_form(request),),
                orders=PHASE_ORDERS if free else (tuple(request.phase_order),),
            )
            built = _finish(request, avoidance.chained, _avoidance_selection(avoidance))
        else:
            xi0, xi1 = chained_endpoints(ends, phi)
            feasible = _arm_feasible(ends, phi) if request.select is not None else None
            built = _build_chained(request, xi0, xi1, duration, feasible)
        arm_plan = assemble(ends, phi, built.final)
        report = None if limits is None else arm_limits(arm_plan, tau_max, speed_max)
        return (built, arm_plan), report

    (built, arm_plan), report, _ = _with_duration(request, settings, build)
    chained = arm_plan.chained
    _check_inputs(chained, settings)
    t = chained.sample_times(request.sample_rate)
    traj = arm_plan.evaluate(t)
    clearance_body = _clearance_body(arm_plan, obstacles, t, refined=request.refine)
    options = request.validation
    validation = _validation_body(chained, t, request)
    full = simulate_arm(arm_plan, t, rtol=options.rtol, atol=options.atol, deadline=deadline)
    scale = max(1.0, float(np.max(np.abs(arm_plan.goal_chi - arm_plan.start_chi))))
    full_errors = (
        full.final_error_chi,
        full.final_error_chi_dot,
        full.final_error_q,
        full.final_error_q_dot,
        full.max_deviation_chi,
    )
    validation["passed"] = bool(
        validation["passed"]
        and full.success
        and max(full_errors) <= options.tolerance * scale
        and full.max_passive_residual
        <= options.tolerance * max(1.0, float(np.max(np.abs(traj.tau))))
    )
    validation["full_dynamics"] = {
        "success": full.success,
        "message": full.message,
        "final_error_chi": _finite(full.final_error_chi),
        "final_error_chi_dot": _finite(full.final_error_chi_dot),
        "final_error_q": _finite(full.final_error_q),
        "final_error_q_dot": _finite(full.final_error_q_dot),
        "max_deviation_chi": _finite(full.max_deviation_chi),
        "max_passive_residual": full.max_passive_residual,
        "nfev": full.nfev,
    }
    check = arm_check(traj)
    singularity = _orientation(check.orientation) | {
        "ok": check.ok,
        "reachable": True,  # evaluate() raised motion_unreachable otherwise
        "min_arm_margin": check.min_arm_margin,
        "min_arm_margin_time": check.min_arm_margin_time,
        "peak_tau": list(check.peak_tau),
        "input_jumps": _jumps(chained),
    }
    end = len(t) - 1
    limits_body = None if report is None else _limits_body(report, request.duration is None)
    body = _body(pid, "manipulator", built, limits_body, t, traj.xi, traj.xi_dot, traj.u)
    body["elbow"] = arm_plan.elbow
    body["chart_rotation"] = arm_plan.chart_rotation
    body["clearance"] = clearance_body
    body["trajectory"] |= {
        "chi": _rows(traj.chi),
        "chi_dot": _rows(traj.chi_dot),
        "q": _rows(traj.q),
        "q_dot": _rows(traj.q_dot),
        "tau": _rows(traj.tau[:, :2]),
    }
    body["final_state"] = {
        key: getattr(traj, key)[end].tolist()
        for key in ("xi", "xi_dot", "chi", "chi_dot", "q", "q_dot")
    }
    body["validation"] = validation
    body["singularity"] = singularity
    series = _chained_series(traj.xi, traj.xi_dot, traj.u) | {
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
    log = write_plan_log(
        request=request.model_dump(mode="json"),
        metadata=_metadata(body)
        | {
            "elbow": arm_plan.elbow,
            "chart_rotation": repr(arm_plan.chart_rotation),
            "obstacles": str(len(obstacles)),
            "clearance": "none" if clearance_body is None else repr(clearance_body["distance"]),
        },
        t=t,
        series=series,
        arm_points=arm_points(arm, traj.q),
        outlines=[_outline(o) for o in obstacles],
    )
    return PlanOutcome(pid, body, log)


def arm_points(arm: Arm, q: FloatArray) -> FloatArray:
    """Base, joint 2, joint 3, centre of percussion and tip of link 3; shape (N, 5, 2), m."""
    l1, l2, l3 = (link.length for link in arm.links)
    a1 = q[:, 0]
    a2 = a1 + q[:, 1]
    a3 = a2 + q[:, 2]
    base = np.broadcast_to(np.array(arm.base), (q.shape[0], 2))
    j2 = base + l1 * np.stack([np.cos(a1), np.sin(a1)], axis=1)
    j3 = j2 + l2 * np.stack([np.cos(a2), np.sin(a2)], axis=1)
    direction = np.stack([np.cos(a3), np.sin(a3)], axis=1)
    cop = j3 + arm.percussion * direction
    tip = j3 + l3 * direction
    return np.stack([base, j2, j3, cop, tip], axis=1)
