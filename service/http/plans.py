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
from service.http.lookup import checked_id, read
from service.http.openapi import (
    ERROR_EXAMPLES,
    ERRORS,
    PLAN_EXAMPLES,
    REQUEST_EXAMPLES,
    TIMEOUT_EXAMPLES,
    error_responses,
    response,
)
from service.planning import check_request, plan_id, plan_request, request_json
from service.store import CorruptPlanError, Store, StoreFullError, StoreUnavailableError

__all__ = ["json_response", "router"]

logger = logging.getLogger("holoplan")
router = APIRouter()


def json_response(body: bytes, status: int = 200) -> Response:
    """A JSON body already encoded."""
    return Response(content=body, status_code=status, media_type="application/json")


def _cached(store: Store, pid: str) -> bytes | None:
    """The stored body if the plan is intact; a damaged entry is dropped.

    None too when the store cannot be reached: the plan is computed (and its put
    degrades to no log).
    """
    try:
        return store.get_response(pid)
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
        **error_responses(ERROR_EXAMPLES),
        503: response(
            "The plan's work ran out of time (plan_timeout; also for a repeat of one that did),"
            " every planning worker is busy (busy), or the client went away (plan_cancelled);"
            " Retry-After is set.",
            TIMEOUT_EXAMPLES,
        ),
    },
    summary="Plan a validated rest-to-rest motion",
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
        return json_response(cached)
    admission.refuse_if_timed_out(pid)
    cost = check_request(request, settings)  # every refusal that needs no planning, at once

    def work(deadline: Deadline) -> bytes:
        outcome = plan_request(request, settings, pid, deadline)
        deadline.check("storing the plan")
        try:
            store.put(pid, canonical, outcome.body)
        except StoreFullError:
            logger.error("plan store full: returning plan %s without storing it", pid)
            return outcome.without_log()
        return outcome.body

    arrival = getattr(client.state, ARRIVAL, None)
    return json_response(await admission.run(pid, work, client, cost, arrival))


@router.get(
    "/plans/{plan_id}",
    response_model=PlanResponse,
    responses=ERRORS,
    summary="A stored plan",
)
def get_plan(plan_id: str, store: StoreDep) -> Response:
    """The response body that POST /plan returned for this id."""
    pid = checked_id(plan_id)
    body = read(store.get_response, pid)
    return json_response(body)


@router.head("/plans/{plan_id}", include_in_schema=False)
def head_plan(plan_id: str, store: StoreDep) -> Response:
    """GET /plans/{id}'s status and headers (Content-Length included), without the body."""
    response = get_plan(plan_id, store)
    response.body = b""
    return response
