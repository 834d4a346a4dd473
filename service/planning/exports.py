"""The exports of a plan, as the routes serve them and ``holoplan plan`` writes them:
``arm.urdf``, ``arm.mjcf`` (arm plans) and ``trajectory.csv`` (docs/api.md)."""

from __future__ import annotations

from pydantic import TypeAdapter

from service.artefacts.robot import arm_mjcf, arm_urdf
from service.artefacts.trajectory import trajectory_csv
from service.contract import ManipulatorRequest, PlanRequestModel, PlanResponse
from service.contract.responses import ChainedPlanResponse, ManipulatorPlanResponse
from service.planning.problems import arm

__all__ = ["ARM_EXPORTS", "TRAJECTORY_EXPORT", "arm_export", "plan_exports", "trajectory_export"]

ARM_EXPORTS = ("arm.urdf", "arm.mjcf")
"""The arm's descriptions (arm plans only)."""
TRAJECTORY_EXPORT = "trajectory.csv"
_RESPONSES: TypeAdapter[ChainedPlanResponse | ManipulatorPlanResponse] = TypeAdapter(PlanResponse)


def arm_export(request: ManipulatorRequest, name: str) -> bytes:
    """``arm.urdf`` or ``arm.mjcf`` of an arm plan's request (UTF-8 XML)."""
    planned = arm(request.arm)
    if name == "arm.urdf":
        return arm_urdf(planned).encode()
    if name == "arm.mjcf":
        return arm_mjcf(planned).encode()
    raise ValueError(f"no arm export {name!r}; one of {ARM_EXPORTS}")


def trajectory_export(response_json: bytes) -> bytes:
    """``trajectory.csv`` of a plan's response body (UTF-8); pydantic's ValidationError
    if the body is no response of this version."""
    return trajectory_csv(_RESPONSES.validate_json(response_json)).encode()


def plan_exports(request: PlanRequestModel, response_json: bytes) -> dict[str, bytes]:
    """Every export of a plan, by file name: the CSV, and for an arm the URDF and MJCF."""
    files = {TRAJECTORY_EXPORT: trajectory_export(response_json)}
    if isinstance(request, ManipulatorRequest):
        files |= {name: arm_export(request, name) for name in ARM_EXPORTS}
    return files
