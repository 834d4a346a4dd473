"""The plan's MCAP log: ``GET``/``HEAD /plans/{id}/log.mcap``, whole or one byte range
(as Foxglove's remote-file reader asks for it)."""

from __future__ import annotations

import logging
import re
from typing import Annotated

from fastapi import APIRouter, Header, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from planner import Deadline
from service.contract.errors import ErrorCode, error_body
from service.http.admission import Admission
from service.http.dependencies import AdmissionDep, SettingsDep, StoreDep
from service.http.figures import stored_request
from service.http.lookup import checked_id, not_found, store_errors
from service.http.openapi import (
    NOT_FOUND_EXAMPLES,
    PLAN_ID_EXAMPLES,
    TIMEOUT_EXAMPLES,
    binary,
    error_responses,
)
from service.http.renders import Renders, refuse_if_busy
from service.http.streaming import MemoryBody, StoredBody, head_response
from service.planning import canonical_json, check_request, plan_log
from service.settings import Settings
from service.store import ArtefactReader, CorruptPlanError, Store, StoreFullError

__all__ = ["MCAP_MEDIA_TYPE", "byte_range", "router"]

logger = logging.getLogger("holoplan")
router = APIRouter()

MCAP_MEDIA_TYPE = "application/x-mcap"
"""No media type is registered for MCAP; Foxglove and browsers accept this one."""
LOG_NAME = "log.mcap"
"""The log's name among the plan's artefacts."""


RANGE_DIGITS = 19
"""Most digits read from a Range position (10**19 B is past any log). Longer numbers are
416 without being converted: int() refuses over 4300 digits, and costs quadratic time."""
_RANGE = re.compile(rf"bytes=([0-9]{{0,{RANGE_DIGITS}}})-([0-9]{{0,{RANGE_DIGITS}}})")
"""The one range form served: ``bytes=first-last``, ``bytes=first-``, ``bytes=-suffix``."""


def byte_range(header: str, size: int) -> tuple[int, int] | None:
    """(first, last) byte of a single-range ``Range`` header over ``size`` bytes.

    None if the header is malformed, lists several ranges, has a number of more than
    :data:`RANGE_DIGITS` digits, or asks for no byte of the log (all answered 416).
    """
    match = _RANGE.fullmatch(header.strip())
    if match is None or match.group(1) == match.group(2) == "":
        return None
    if match.group(1) == "":
        first, last = max(size - int(match.group(2)), 0), size - 1
    else:
        first = int(match.group(1))
        last = min(int(match.group(2)), size - 1) if match.group(2) else size - 1
    if first > last or first >= size:
        return None
    return first, last


@router.get(
    "/plans/{plan_id}/log.mcap",
    responses={
        200: {"content": binary(MCAP_MEDIA_TYPE), "description": "The MCAP log."},
        206: {"content": binary(MCAP_MEDIA_TYPE), "description": "A byte range of the log."},
        **error_responses(
            "get_plan_log",
            {404: NOT_FOUND_EXAMPLES, 422: PLAN_ID_EXAMPLES, 503: TIMEOUT_EXAMPLES},
        ),
    },
    response_class=Response,
    summary="The plan's MCAP trajectory log (opens in Foxglove; written on first request)",
    operation_id="get_plan_log",
    tags=["artefacts"],
)
async def get_log(
    plan_id: str,
    client: Request,
    settings: SettingsDep,
    store: StoreDep,
    admission: AdmissionDep,
    range_header: Annotated[str | None, Header(alias="range")] = None,
) -> Response:
    """Download the log; supports single byte ranges, as Foxglove's remote-file reader uses.

    The first request writes it (the plan's stored request solved again, in the planning
    pool, after a wait in its queue as a plan) and stores it with the plan (under the same
    size bound and eviction); later ones read it back.
    """
    pid = checked_id(plan_id)
    log = await _open_log(pid, client, settings, store, admission)
    return _serve(pid, log, range_header, True)


@router.head("/plans/{plan_id}/log.mcap", include_in_schema=False)
async def head_log(
    plan_id: str,
    client: Request,
    settings: SettingsDep,
    store: StoreDep,
    admission: AdmissionDep,
    range_header: Annotated[str | None, Header(alias="range")] = None,
) -> Response:
    """GET's status and headers (Content-Length, Content-Range) without the bytes."""
    pid = checked_id(plan_id)
    log = await _open_log(pid, client, settings, store, admission)
    return _serve(pid, log, range_header, False)


async def _open_log(
    pid: str, client: Request, settings: Settings, store: Store, admission: Admission
) -> ArtefactReader | bytes:
    """The plan's log, verified: the stored one (open), or written now (it was not
    stored, or failed its checksum) and stored, its bytes served from memory (also when
    the store cannot take it: written again next time).

    A log to write is refused 503 ``busy`` before the plan's request is read when even
    the cheapest job could not wait for a planning worker (and no write of it is in
    flight to share)."""

    def stored() -> ArtefactReader | None:
        with store_errors(pid):
            try:
                return store.open_artefact(pid, LOG_NAME)
            except CorruptPlanError:
                return None  # written again and replaced below

    log = await run_in_threadpool(stored)
    if log is not None:
        return log
    renders: Renders[bytes] = client.app.state.renders
    refuse_if_busy(renders, (pid, LOG_NAME), admission)
    request = await run_in_threadpool(stored_request, store, pid)

    def write(deadline: Deadline) -> bytes:
        data = plan_log(request, settings, pid, deadline)
        deadline.check("storing the log")
        try:
            with store_errors(pid):
                if not store.put_artefact(pid, LOG_NAME, data):
                    raise not_found(pid)  # evicted meanwhile
        except StoreFullError:
            logger.warning("log of plan %s not stored: store full or unavailable", pid)
        return data

    async def render() -> bytes:
        return await admission.run(pid, write, client, check_request(request, settings))

    return await renders.once((pid, LOG_NAME), render)


def _serve(
    pid: str, log: ArtefactReader | bytes, range_header: str | None, with_body: bool
) -> Response:
    """The log, whole or one range (Content-Length is the range's); a stored one is
    streamed from its reader, reading only the bytes served (docs/api.md)."""
    size = len(log) if isinstance(log, bytes) else log.size
    headers = {
        "Accept-Ranges": "bytes",
        "Content-Disposition": f'attachment; filename="holoplan-{pid[:12]}.mcap"',
        "ETag": f'"{pid}"',
        "Cache-Control": "public, max-age=31536000, immutable",
    }
    status, first, length = 200, 0, size
    if range_header is not None:
        span = byte_range(range_header, size)
        if span is None:
            _close(log)
            return _unsatisfiable(size)
        first, length = span[0], span[1] - span[0] + 1
        status = 206
        headers["Content-Range"] = f"bytes {span[0]}-{span[1]}/{size}"
    if not with_body:
        _close(log)
        return head_response(
            length, status_code=status, media_type=MCAP_MEDIA_TYPE, headers=headers
        )
    if isinstance(log, bytes):
        part = memoryview(log)[first : first + length]
        return MemoryBody(
            content=part, status_code=status, media_type=MCAP_MEDIA_TYPE, headers=headers
        )
    return StoredBody(
        log,
        plan_id=pid,
        what=LOG_NAME,
        first=first,
        length=length,
        status_code=status,
        media_type=MCAP_MEDIA_TYPE,
        headers=headers,
    )


def _close(log: ArtefactReader | bytes) -> None:
    if not isinstance(log, bytes):
        log.close()


def _unsatisfiable(size: int) -> Response:
    body = canonical_json(error_body(ErrorCode.range_not_satisfiable, "bad Range", "range"))
    return Response(
        content=body,
        status_code=416,
        media_type="application/json",
        headers={
            "Accept-Ranges": "bytes",
            "Content-Range": f"bytes */{size}",
            "Cache-Control": "no-store",
        },
    )
