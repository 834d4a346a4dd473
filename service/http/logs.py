"""The plan's MCAP log: ``GET``/``HEAD /plans/{id}/log.mcap``, whole or one byte range
(as Foxglove's remote-file reader asks for it)."""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, Header, Request
from fastapi.responses import Response

from service.contract.errors import ErrorResponse
from service.http.dependencies import StoreDep
from service.http.lookup import checked_id, not_found, store_errors
from service.http.openapi import ERRORS
from service.planning import canonical_json
from service.store import Store

__all__ = ["MCAP_MEDIA_TYPE", "byte_range", "router"]

router = APIRouter()

MCAP_MEDIA_TYPE = "application/x-mcap"
"""No media type is registered for MCAP; Foxglove and browsers accept this one."""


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
        200: {"content": {MCAP_MEDIA_TYPE: {}}, "description": "The MCAP log."},
        206: {"content": {MCAP_MEDIA_TYPE: {}}, "description": "A byte range of the log."},
        416: {"model": ErrorResponse, "description": "Unsatisfiable range."},
        **ERRORS,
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
    return _log(checked_id(plan_id), store, range_header, with_body=True)


@router.head("/plans/{plan_id}/log.mcap", include_in_schema=False)
def head_log(
    plan_id: str,
    store: StoreDep,
    range_header: Annotated[str | None, Header(alias="range")] = None,
) -> Response:
    """GET's status and headers (Content-Length, Content-Range) without the bytes."""
    return _log(checked_id(plan_id), store, range_header, with_body=False)


def _log(pid: str, store: Store, range_header: str | None, *, with_body: bool) -> Response:
    """The log, whole or one range; the log is hashed only if this file was not verified
    before, and only the bytes served are read."""
    with store_errors(pid):
        log = store.open_log(pid)
    if log is None:
        raise not_found(pid)
    with log:
        size = log.size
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
                return _unsatisfiable(size)
            first, length = span[0], span[1] - span[0] + 1
            status = 206
            headers["Content-Range"] = f"bytes {span[0]}-{span[1]}/{size}"
        headers["Content-Length"] = str(length)
        content = b""
        if with_body:
            with store_errors(pid):
                content = log.read(first, length)
    return Response(
        content=content, status_code=status, media_type=MCAP_MEDIA_TYPE, headers=headers
    )


def _unsatisfiable(size: int) -> Response:
    body = canonical_json(
        {"code": "range_not_satisfiable", "detail": "bad Range", "argument": "range"}
    )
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
