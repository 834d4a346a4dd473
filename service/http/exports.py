"""Exports of a stored plan for a robot stack: ``GET /plans/{id}/arm.urdf``,
``/arm.mjcf`` (the arm planned for, arm plans only) and ``/trajectory.csv``.

All three are computed on each request from the stored plan, not cached in the store:
the URDF and MJCF from its request's arm (microseconds), the CSV from its response
(one parse of the stored JSON; tens of ms with feedback). None needs the planning pool,
so none waits in its queue. The same plan gives the same bytes.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from service.contract import ManipulatorRequest
from service.contract.errors import ErrorCode, ServiceError
from service.http.dependencies import StoreDep
from service.http.figures import stored_request
from service.http.lookup import checked_id, corrupt, read
from service.http.openapi import (
    NOT_AN_ARM_EXAMPLES,
    NOT_FOUND_EXAMPLES,
    PLAN_ID_EXAMPLES,
    binary,
    error_responses,
)
from service.planning import arm_export, trajectory_export
from service.store import Store

__all__ = ["CSV_MEDIA_TYPE", "MJCF_MEDIA_TYPE", "URDF_MEDIA_TYPE", "router"]

router = APIRouter()

URDF_MEDIA_TYPE = "application/xml"
"""No media type is registered for URDF or MJCF: both are XML."""
MJCF_MEDIA_TYPE = "application/xml"
CSV_MEDIA_TYPE = "text/csv; charset=utf-8"


def _headers(pid: str, filename: str) -> dict[str, str]:
    return {
        "Cache-Control": "public, max-age=31536000, immutable",
        "ETag": f'"{pid}-{filename}"',
        "Content-Disposition": f'attachment; filename="holoplan-{pid[:12]}-{filename}"',
    }


def _arm_request(store: Store, pid: str) -> ManipulatorRequest:
    """The stored request of arm plan ``pid``; 404 ``not_an_arm_plan`` for a chained one."""
    request = stored_request(store, pid)
    if not isinstance(request, ManipulatorRequest):
        raise ServiceError(
            404,
            ErrorCode.not_an_arm_plan,
            "plan is of the chained form: it has no arm to describe (URDF and MJCF exist "
            "for arm plans only; trajectory.csv exists for both)",
            argument="plan_id",
        )
    return request


def _arm_description(pid: str, store: Store, name: str) -> bytes:
    return arm_export(_arm_request(store, pid), name)


_ARM_ERRORS = {404: NOT_FOUND_EXAMPLES | NOT_AN_ARM_EXAMPLES, 422: PLAN_ID_EXAMPLES}


@router.get(
    "/plans/{plan_id}/arm.urdf",
    responses={
        200: {
            "content": binary(URDF_MEDIA_TYPE),
            "description": "The arm as a URDF planar 3R chain (joint3 passive: effort 0).",
        },
        **error_responses("get_plan_urdf", _ARM_ERRORS),
    },
    response_class=Response,
    summary="The arm of an arm plan as URDF (ROS, Pinocchio, Foxglove)",
    operation_id="get_plan_urdf",
    tags=["exports"],
)
async def get_urdf(plan_id: str, store: StoreDep) -> Response:
    """Links ``link1..link3`` (mass, centre of mass along x, inertia about it as
    ``izz``), revolute ``joint1..joint3`` about z at relative angles, damping and
    friction in ``<dynamics>``, a ``tool`` frame at the centre of percussion K. URDF
    cannot carry the plane's gravity: it is said in a comment. 404 ``not_an_arm_plan``
    for a chained-form plan."""
    pid = checked_id(plan_id)
    body = await run_in_threadpool(_arm_description, pid, store, "arm.urdf")
    return Response(body, media_type=URDF_MEDIA_TYPE, headers=_headers(pid, "arm.urdf"))


@router.get(
    "/plans/{plan_id}/arm.mjcf",
    responses={
        200: {
            "content": binary(MJCF_MEDIA_TYPE),
            "description": "The arm as a MuJoCo MJCF model (motors on joint1, joint2).",
        },
        **error_responses("get_plan_mjcf", _ARM_ERRORS),
    },
    response_class=Response,
    summary="The arm of an arm plan as MuJoCo MJCF",
    operation_id="get_plan_mjcf",
    tags=["exports"],
)
async def get_mjcf(plan_id: str, store: StoreDep) -> Response:
    """Hinges ``joint1..joint3`` about z with the joints' damping, motors on joints 1
    and 2 only (``ctrl`` = torque, N m), the plane's gravity ``gx gy 0``, RK4, contacts
    off, a ``tool`` site at K. 404 ``not_an_arm_plan`` for a chained-form plan."""
    pid = checked_id(plan_id)
    body = await run_in_threadpool(_arm_description, pid, store, "arm.mjcf")
    return Response(body, media_type=MJCF_MEDIA_TYPE, headers=_headers(pid, "arm.mjcf"))


def _csv(pid: str, store: Store) -> bytes:
    data = read(store.get_response, pid)
    try:
        return trajectory_export(data)
    except ValidationError:
        raise corrupt(pid) from None


@router.get(
    "/plans/{plan_id}/trajectory.csv",
    responses={
        200: {
            "content": binary(CSV_MEDIA_TYPE.split(";")[0]),
            "description": "The plan's samples (or, with feedback, its control steps with "
            "reference and gains) as CSV, a header row naming each column and its unit.",
        },
        **error_responses("get_plan_trajectory", {404: NOT_FOUND_EXAMPLES, 422: PLAN_ID_EXAMPLES}),
    },
    response_class=Response,
    summary="The plan's trajectory as CSV (t, q, q', tau; with feedback the reference and gains)",
    operation_id="get_plan_trajectory",
    tags=["exports"],
)
async def get_trajectory(plan_id: str, store: StoreDep) -> Response:
    """Arm: ``t_s, q1_rad..q3_rad, q1_dot_rad_s..q3_dot_rad_s, tau1_Nm, tau2_Nm`` per
    sample; chained form: ``t_s, xi1..xi3, xi1_dot_per_s.., u1_per_s2, u2_per_s2``. With
    feedback one row per control step: the same columns (the reference and the held
    feedforward), then ``dt_s`` and the gains ``K{i}_{entry}_{unit}`` (docs/api.md)."""
    pid = checked_id(plan_id)
    body = await run_in_threadpool(_csv, pid, store)
    return Response(body, media_type=CSV_MEDIA_TYPE, headers=_headers(pid, "trajectory.csv"))
