"""Turn a validated request into planner calls, and planner results into the response.

Everything numerical happens in :mod:`planner`; this module only checks the service's
limits, assembles the JSON body, and samples the signals for the MCAP log.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner import ChainedPlan, plan, simulate
from planner.arm_plan import JointPose as ArmJointPose
from planner.arm_plan import Pose, plan_arm
from planner.arm_plan import TaskPose as ArmTaskPose
from planner.checks import OrientationCheck, arm_check, input_jumps, orientation_check
from planner.manipulator import Arm, Link
from planner.multibody import simulate_arm
from planner.sampling import sample_count
from service.errors import ServiceError
from service.mcap_log import write_plan_log
from service.schemas import (
    ArmSpec,
    ChainedFormRequest,
    JointPose,
    ManipulatorRequest,
    TaskPose,
)
from service.settings import Settings

FloatArray = NDArray[np.float64]


def holoplan_version() -> str:
    """Installed distribution version (part of every plan id)."""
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


def check_limits(request: ChainedFormRequest | ManipulatorRequest, settings: Settings) -> None:
    """Refuse requests outside the configured limits, naming the field (422)."""
    if not settings.min_duration <= request.duration <= settings.max_duration:
        raise ServiceError(
            422,
            "duration_out_of_range",
            f"duration must lie in [{settings.min_duration}, {settings.max_duration}] s; "
            f"got {request.duration}",
            argument="duration",
        )
    if request.sample_rate > settings.max_sample_rate:
        raise ServiceError(
            422,
            "sample_rate_out_of_range",
            f"sample_rate must be <= {settings.max_sample_rate} Hz; got {request.sample_rate}",
            argument="sample_rate",
        )
    n = sample_count(request.duration, request.sample_rate)
    if n > settings.max_samples:
        raise ServiceError(
            422,
            "too_many_samples",
            f"duration * sample_rate gives {n} samples; the limit is {settings.max_samples}",
            argument="sample_rate",
        )


def _check_inputs(chained: ChainedPlan, settings: Settings) -> None:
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


def schedule_body(chained: ChainedPlan) -> dict[str, Any]:
    """The closed-form schedule: per segment, u_i = sin*sin(omega tau) + cos*cos(omega tau)."""
    amp = chained.amplitudes
    return {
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
            for s in chained.segments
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
    chained: ChainedPlan, t: FloatArray, request: ChainedFormRequest | ManipulatorRequest
) -> dict[str, Any]:
    options = request.validation
    sim = simulate(chained, t, rtol=options.rtol, atol=options.atol)
    scale = max(1.0, float(np.max(np.abs(chained.goal - chained.start))))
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


def _chained_plan(
    request: ChainedFormRequest | ManipulatorRequest, start: Any, goal: Any
) -> ChainedPlan:
    return plan(
        start,
        goal,
        request.duration,
        form=request.holonomy.form,
        sign=request.holonomy.sign,
        ratio=request.ratio,
        phase_order=request.phase_order,
    )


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
        "validation_passed": str(validation["passed"]).lower(),
        "holoplan_version": holoplan_version(),
    }


def _body(
    pid: str,
    system: str,
    chained: ChainedPlan,
    t: FloatArray,
    xi: FloatArray,
    xi_dot: FloatArray,
    u: FloatArray,
) -> dict[str, Any]:
    """The fields every response has; callers add validation, singularity, final state."""
    return {
        "id": pid,
        "system": system,
        "duration": chained.duration,
        "period": chained.period,
        "schedule": schedule_body(chained),
        "trajectory": {"t": t.tolist(), "xi": _rows(xi), "xi_dot": _rows(xi_dot), "u": _rows(u)},
        "effort": {"effort": chained.effort, "peak_u": list(chained.peak_input)},
        "log_url": f"/plans/{pid}/log.mcap",
    }


def _chained_series(xi: FloatArray, xi_dot: FloatArray, u: FloatArray) -> dict[str, Any]:
    return {
        "/inputs": {"u1": u[:, 0], "u2": u[:, 1]},
        "/chained_state": _state_fields(xi, xi_dot, "xi"),
    }


def plan_chained(request: ChainedFormRequest, settings: Settings) -> PlanOutcome:
    """Plan, sample, validate and log a chained-form request."""
    check_limits(request, settings)
    chained = _chained_plan(request, request.start, request.goal)
    _check_inputs(chained, settings)
    t = chained.sample_times(request.sample_rate)
    traj = chained.evaluate(t)
    pid = plan_id(request)
    final = chained.final_state
    body = _body(pid, "chained_form", chained, t, traj.xi, traj.xi_dot, traj.u)
    body["final_state"] = {"xi": final[:3].tolist(), "xi_dot": final[3:].tolist()}
    body["validation"] = _validation_body(chained, t, request)
    body["singularity"] = _orientation(orientation_check(t, traj.xi[:, 1]))
    log = write_plan_log(
        request=request.model_dump(mode="json"),
        metadata=_metadata(body),
        t=t,
        series=_chained_series(traj.xi, traj.xi_dot, traj.u),
    )
    return PlanOutcome(pid, body, log)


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


def plan_manipulator(request: ManipulatorRequest, settings: Settings) -> PlanOutcome:
    """Plan, sample, validate (chained form and full dynamics) and log an arm request.

    The full-dynamics validation must finish within ``settings.request_timeout`` s;
    otherwise the planner raises ValidationTimeoutError (503, nothing stored).
    """
    deadline = time.monotonic() + settings.request_timeout
    check_limits(request, settings)
    arm = _arm(request.arm)
    arm_plan = plan_arm(
        arm,
        _pose(request.start),
        _pose(request.goal),
        request.duration,
        elbow=request.elbow,
        form=request.holonomy.form,
        sign=request.holonomy.sign,
        ratio=request.ratio,
        phase_order=request.phase_order,
        theta_margin=request.theta_margin,
    )
    chained = arm_plan.chained
    _check_inputs(chained, settings)
    t = chained.sample_times(request.sample_rate)
    traj = arm_plan.evaluate(t)
    pid = plan_id(request)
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
        "input_jumps": [{"t": j.t, "du1": j.du1, "du2": j.du2} for j in input_jumps(chained)],
    }
    end = len(t) - 1
    body = _body(pid, "manipulator", chained, t, traj.xi, traj.xi_dot, traj.u)
    body["elbow"] = arm_plan.elbow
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
        metadata=_metadata(body) | {"elbow": arm_plan.elbow},
        t=t,
        series=series,
        arm_points=arm_points(arm, traj.q),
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
