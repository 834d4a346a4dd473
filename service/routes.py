"""HTTP routes: POST /plan, GET /plans/{id}, GET /plans/{id}/log.mcap, GET /healthz."""

from __future__ import annotations

import logging
import re
from functools import lru_cache
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Body, Depends, Header, Request
from fastapi.responses import Response

from service.errors import ServiceError
from service.planning import (
    PlanOutcome,
    canonical_json,
    holoplan_version,
    plan_chained,
    plan_id,
    plan_manipulator,
)
from service.schemas import (
    ChainedFormRequest,
    ErrorResponse,
    Health,
    ManipulatorRequest,
    PlanRequest,
    PlanResponse,
)
from service.settings import Settings, get_settings
from service.store import (
    CorruptPlanError,
    InvalidPlanIdError,
    PlanStore,
    StoreFullError,
    is_plan_id,
)

logger = logging.getLogger("holoplan")
router = APIRouter()

SettingsDep = Annotated[Settings, Depends(get_settings)]
MCAP_MEDIA_TYPE = "application/x-mcap"
"""No media type is registered for MCAP; Foxglove and browsers accept this one."""

_ERRORS: dict[int | str, dict[str, object]] = {
    404: {"model": ErrorResponse, "description": "Unknown plan (code plan_not_found)."},
    413: {"model": ErrorResponse, "description": "Body too large (code body_too_large)."},
    422: {"model": ErrorResponse, "description": "Invalid request or plan impossible; see code."},
}


@lru_cache(maxsize=8)
def _store(root: Path, max_bytes: int) -> PlanStore:
    return PlanStore(root, max_bytes=max_bytes)


def get_store(settings: SettingsDep) -> PlanStore:
    """The plan store configured by ``settings`` (one per path and size)."""
    return _store(settings.store_path, settings.store_max_bytes)


StoreDep = Annotated[PlanStore, Depends(get_store)]


def _json(body: bytes, status: int = 200) -> Response:
    return Response(content=body, status_code=status, media_type="application/json")


def _checked_id(plan_id: str) -> str:
    if not is_plan_id(plan_id):
        raise ServiceError(
            422,
            "invalid_plan_id",
            "plan ids are 64 lowercase hexadecimal characters",
            argument="plan_id",
        )
    return plan_id


def _cached(store: PlanStore, pid: str) -> bytes | None:
    try:
        return store.get_response(pid)
    except CorruptPlanError:
        logger.warning("stored plan %s failed its checksum; recomputing", pid)
        store.delete(pid)
        return None


@router.post(
    "/plan",
    response_model=PlanResponse,
    status_code=200,
    responses=_ERRORS,
    summary="Plan a validated rest-to-rest motion",
)
def create_plan(
    request: Annotated[PlanRequest, Body()], settings: SettingsDep, store: StoreDep
) -> Response:
    """Plan with the holonomy method, validate by simulation, store the plan and its log.

    The same request (after defaults are filled) always gives the same id, body and log.
    """
    pid = plan_id(request)
    cached = _cached(store, pid)
    if cached is not None:
        return _json(cached)
    outcome: PlanOutcome
    if isinstance(request, ChainedFormRequest):
        outcome = plan_chained(request, settings)
    else:
        assert isinstance(request, ManipulatorRequest)
        outcome = plan_manipulator(request, settings)
    body = canonical_json(outcome.body)
    try:
        store.put(pid, body, outcome.log)
    except StoreFullError:
        logger.error("plan store full: returning plan %s without storing it", pid)
        degraded = dict(outcome.body, log_url=None)
        return _json(canonical_json(degraded))
    return _json(body)


@router.get(
    "/plans/{plan_id}",
    response_model=PlanResponse,
    responses=_ERRORS,
    summary="A stored plan",
)
def get_plan(plan_id: str, store: StoreDep) -> Response:
    """The response body that POST /plan returned for this id."""
    pid = _checked_id(plan_id)
    body = _read(store.get_response, pid)
    return _json(body)


def _read(reader, pid: str) -> bytes:  # type: ignore[no-untyped-def]
    try:
        data = reader(pid)
    except InvalidPlanIdError:
        raise ServiceError(
            422, "invalid_plan_id", "malformed plan id", argument="plan_id"
        ) from None
    except CorruptPlanError:
        raise ServiceError(
            404,
            "plan_corrupt",
            "the stored plan failed its checksum and is not served; POST the request again",
            argument="plan_id",
        ) from None
    if data is None:
        raise ServiceError(404, "plan_not_found", f"no stored plan {pid}", argument="plan_id")
    assert isinstance(data, bytes)
    return data


_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


@router.get(
    "/plans/{plan_id}/log.mcap",
    responses={
        200: {"content": {MCAP_MEDIA_TYPE: {}}, "description": "The MCAP log."},
        206: {"content": {MCAP_MEDIA_TYPE: {}}, "description": "A byte range of the log."},
        416: {"model": ErrorResponse, "description": "Unsatisfiable range."},
        **_ERRORS,
    },
    response_class=Response,
    summary="The plan's MCAP trajectory log (opens in Foxglove)",
)
def get_log(
    plan_id: str,
    store: StoreDep,
    request: Request,
    range_header: Annotated[str | None, Header(alias="range")] = None,
) -> Response:
    """Download the log; supports single byte ranges, as Foxglove's remote-file reader uses."""
    pid = _checked_id(plan_id)
    data = _read(store.get_log, pid)
    headers = {
        "Accept-Ranges": "bytes",
        "Content-Disposition": f'attachment; filename="holoplan-{pid[:12]}.mcap"',
        "ETag": f'"{pid}"',
        "Cache-Control": "public, max-age=31536000, immutable",
    }
    if range_header is None:
        return Response(content=data, media_type=MCAP_MEDIA_TYPE, headers=headers)
    match = _RANGE.match(range_header.strip())
    size = len(data)
    first: int
    last: int
    if match is None or match.group(1) == match.group(2) == "":
        return _unsatisfiable(size, headers)
    if match.group(1) == "":
        suffix = int(match.group(2))
        first, last = max(size - suffix, 0), size - 1
    else:
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) else size - 1
        last = min(last, size - 1)
    if first > last or first >= size:
        return _unsatisfiable(size, headers)
    headers["Content-Range"] = f"bytes {first}-{last}/{size}"
    return Response(
        content=data[first : last + 1], status_code=206, media_type=MCAP_MEDIA_TYPE, headers=headers
    )


def _unsatisfiable(size: int, headers: dict[str, str]) -> Response:
    body = canonical_json(
        {"code": "range_not_satisfiable", "detail": "bad Range", "argument": "range"}
    )
    return Response(
        content=body,
        status_code=416,
        media_type="application/json",
        headers={**headers, "Content-Range": f"bytes */{size}"},
    )


@router.get("/healthz", response_model=Health, summary="Liveness")
def healthz() -> Health:
    """Cheap liveness check (touches neither the planner nor the store)."""
    return Health(status="ok", version=holoplan_version())
