"""The plan resource: ``POST /plan`` plans (or finds) a plan, ``GET /plans/{id}`` reads it."""

from __future__ import annotations

import contextlib
import logging
from typing import Annotated

from fastapi import APIRouter, Body, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from planner import Deadline
from service.contract import PlanRequest, PlanResponse
from service.http.admission import ARRIVAL
from service.http.dependencies import AdmissionDep, SettingsDep, StoreDep
from service.http.lookup import checked_id, not_found, store_errors
from service.http.openapi import (
    ERROR_EXAMPLES,
    NOT_FOUND_EXAMPLES,
    PLAN_EXAMPLES,
    PLAN_ID_EXAMPLES,
    REQUEST_EXAMPLES,
    TIMEOUT_EXAMPLES,
    TOO_LARGE_EXAMPLES,
    error_responses,
)
from service.http.streaming import MemoryBody, StoredBody, head_response
from service.http.strict_json import StrictJsonRoute
from service.planning import check_request, plan_id, plan_request, request_json
from service.store import (
    ArtefactReader,
    CorruptPlanError,
    Store,
    StoreFullError,
    StoreUnavailableError,
)

__all__ = ["json_response", "router"]

logger = logging.getLogger("holoplan")
router = APIRouter(route_class=StrictJsonRoute)  # a body with a key twice: 422

STREAM_STORED_BYTES = 1 << 20
"""A computed body larger than this (bytes) is answered from the store once stored,
streamed: a client that reads slowly then holds a chunk of it, not all of it (the
computed bytes are released when the work returns)."""


JSON_MEDIA_TYPE = "application/json"


def json_response(body: bytes, status: int = 200) -> Response:
    """A JSON body already encoded, sent in chunks (docs/api.md)."""
    return MemoryBody(content=body, status_code=status, media_type=JSON_MEDIA_TYPE)


def stored_json(pid: str, reader: ArtefactReader) -> Response:
    """The stored response of plan ``pid``, streamed from its verified reader."""
    return StoredBody(reader, plan_id=pid, what="response", media_type=JSON_MEDIA_TYPE)


def _cached(store: Store, pid: str) -> ArtefactReader | None:
    """The stored body, open and verified, if the plan is intact; a damaged entry is
    dropped.

    None too when the store cannot be reached: the plan is computed (and its put
    degrades to no log).
    """
    try:
        return store.open_response(pid)
    except CorruptPlanError:
        logger.warning("stored plan %s failed its checksum; recomputing", pid)
        with contextlib.suppress(StoreUnavailableError):
            store.delete(pid)
        return None
    except StoreUnavailableError as exc:
        logger.warning("plan store unavailable (%s): computing plan %s", exc, pid)
        return None


@router.post(
    "/plan",
    response_model=PlanResponse,
    status_code=200,
    responses={
        200: {"content": {"application/json": {"examples": PLAN_EXAMPLES}}},
        **error_responses(
            "create_plan", {413: TOO_LARGE_EXAMPLES, 422: ERROR_EXAMPLES, 503: TIMEOUT_EXAMPLES}
        ),
    },
    summary="Plan a validated rest-to-rest motion",
    operation_id="create_plan",
    tags=["plans"],
)
async def create_plan(
    request: Annotated[PlanRequest, Body(openapi_examples=REQUEST_EXAMPLES)],
    client: Request,
    settings: SettingsDep,
    store: StoreDep,
    admission: AdmissionDep,
) -> Response:
    """Plan with the holonomy method, validate by simulation, store the plan (its
    request and its response; the log is written on its first GET).

    The same request (after defaults are filled) always gives the same id, body and log.
    The work runs in the bounded planning pool, after a wait in its queue when every
    worker is busy (503 ``busy`` with Retry-After when it could not finish in time),
    under one deadline of ``request_timeout`` s from its arrival (503 ``plan_timeout``,
    nothing stored); it leaves the queue, or is cancelled, if the client goes away.
    """
    canonical = request_json(request)
    pid = plan_id(request, canonical)
    cached = await run_in_threadpool(_cached, store, pid)
    if cached is not None:
        return stored_json(pid, cached)
    admission.refuse_if_timed_out(pid)
    cost = check_request(request, settings)  # every refusal that needs no planning, at once

    def work(deadline: Deadline) -> bytes | ArtefactReader:
        outcome = plan_request(request, settings, pid, deadline)
        deadline.check("storing the plan")
        try:
            store.put(pid, canonical, outcome.body)
        except StoreFullError:
            logger.error("plan store full: returning plan %s without storing it", pid)
            return outcome.without_log()
        if len(outcome.body) > STREAM_STORED_BYTES:
            stored = _cached(store, pid)  # None if already evicted: then from memory
            if stored is not None:
                return stored
        return outcome.body

    arrival = getattr(client.state, ARRIVAL, None)
    answer = await admission.run(pid, work, client, cost, arrival)
    if isinstance(answer, bytes):
        return json_response(answer)
    return stored_json(pid, answer)


@router.get(
    "/plans/{plan_id}",
    response_model=PlanResponse,
    responses=error_responses("get_plan", {404: NOT_FOUND_EXAMPLES, 422: PLAN_ID_EXAMPLES}),
    summary="A stored plan",
    operation_id="get_plan",
    tags=["plans"],
)
async def get_plan(plan_id: str, store: StoreDep) -> Response:
    """The response body that POST /plan returned for this id."""
    pid = checked_id(plan_id)
    return stored_json(pid, await run_in_threadpool(_open, store, pid))


@router.head("/plans/{plan_id}", include_in_schema=False)
async def head_plan(plan_id: str, store: StoreDep) -> Response:
    """GET /plans/{id}'s status and headers (Content-Length included), without the body:
    the plan verified as for a GET, none of it sent."""
    pid = checked_id(plan_id)
    with await run_in_threadpool(_open, store, pid) as reader:
        return head_response(reader.size, media_type=JSON_MEDIA_TYPE)


def _open(store: Store, pid: str) -> ArtefactReader:
    """The stored response, open and verified; 404 ``plan_not_found`` or
    ``plan_corrupt``, 503 ``store_unavailable``."""
    with store_errors(pid):
        reader = store.open_response(pid)
    if reader is None:
        raise not_found(pid)
    return reader
