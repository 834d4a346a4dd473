"""The plan as a figure: ``GET /plans/{id}/figure.png`` (or ``.svg``), drawn on first
request from the plan's own request, solved again through the planner, then stored."""

from __future__ import annotations

import logging
from enum import StrEnum

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import TypeAdapter, ValidationError
from starlette.concurrency import run_in_threadpool

from planner import Deadline
from service.contract import PlanRequest, PlanRequestModel
from service.http.dependencies import AdmissionDep, SettingsDep, StoreDep
from service.http.lookup import checked_id, corrupt, read, store_errors
from service.http.openapi import (
    NOT_FOUND_EXAMPLES,
    PLAN_ID_EXAMPLES,
    TIMEOUT_EXAMPLES,
    binary,
    error_responses,
)
from service.http.renders import Renders, refuse_if_busy
from service.http.streaming import MemoryBody, StoredBody
from service.planning import check_request, plan_figure
from service.store import ArtefactReader, CorruptPlanError, Store, StoreFullError

__all__ = ["FIGURE_MEDIA_TYPES", "FigureFormat", "router", "stored_request"]

logger = logging.getLogger("holoplan")
router = APIRouter()


class FigureFormat(StrEnum):
    """The figure's file format (the path's extension)."""

    png = "png"
    svg = "svg"


FIGURE_MEDIA_TYPES = {FigureFormat.png: "image/png", FigureFormat.svg: "image/svg+xml"}
_REQUESTS: TypeAdapter[PlanRequestModel] = TypeAdapter(PlanRequest)


def stored_request(store: Store, pid: str) -> PlanRequestModel:
    """The request of a stored plan (stored beside its response); 404 ``plan_not_found``
    when there is none, ``plan_corrupt`` when it is no request of this version (its
    bytes verified, but of another schema)."""
    try:
        return _REQUESTS.validate_json(read(store.get_request, pid))
    except ValidationError:
        raise corrupt(pid) from None


@router.get(
    "/plans/{plan_id}/figure.{fmt}",
    responses={
        200: {
            "content": binary(*FIGURE_MEDIA_TYPES.values()),
            "description": "The plan drawn as the paper's Figs. 5-11 (PNG or SVG).",
        },
        **error_responses(
            "get_plan_figure",
            {404: NOT_FOUND_EXAMPLES, 422: PLAN_ID_EXAMPLES, 503: TIMEOUT_EXAMPLES},
        ),
    },
    response_class=Response,
    summary="The plan as a figure (rendered on first request, then stored with the plan)",
    operation_id="get_plan_figure",
    tags=["artefacts"],
)
async def get_figure(
    plan_id: str,
    fmt: FigureFormat,
    client: Request,
    settings: SettingsDep,
    store: StoreDep,
    admission: AdmissionDep,
) -> Response:
    """Inputs with the phase boundaries, the chained states and, for the arm, the task
    pose, joint angles, torques and a stroboscopic drawing; the same bytes every time.

    The first request solves the plan's stored request again (the same plan) and draws
    it in the planning pool (after a wait in its queue, as a plan), then stores the
    figure with the plan, under the same size bound and eviction; later ones read it
    back.
    """
    pid = checked_id(plan_id)
    name = f"figure.{fmt}"
    headers = {
        "Cache-Control": "public, max-age=31536000, immutable",
        "ETag": f'"{pid}-{fmt}"',
        "Content-Disposition": f'inline; filename="holoplan-{pid[:12]}.{fmt}"',
        # an SVG is a document: its text and lines carry inline style attributes
        "Content-Security-Policy": "default-src 'none'; style-src 'unsafe-inline'; "
        "frame-ancestors 'none'",
    }
    media_type = FIGURE_MEDIA_TYPES[fmt]

    def stored() -> ArtefactReader | None:
        with store_errors(pid):
            try:
                return store.open_artefact(pid, name)
            except CorruptPlanError:
                return None  # rendered again and replaced below

    reader = await run_in_threadpool(stored)
    if reader is not None:
        return StoredBody(reader, plan_id=pid, what=name, media_type=media_type, headers=headers)
    renders: Renders[bytes] = client.app.state.renders
    refuse_if_busy(renders, (pid, name), admission)  # before the plan's request is read
    request = await run_in_threadpool(stored_request, store, pid)

    def draw(deadline: Deadline) -> bytes:
        image = plan_figure(
            request, settings, "png" if fmt is FigureFormat.png else "svg", deadline
        )
        try:
            store.put_artefact(pid, name, image)
        except StoreFullError:  # served all the same, rendered again next time
            logger.warning("figure of plan %s not stored: store full or unavailable", pid)
        return image

    async def render() -> bytes:
        return await admission.run(pid, draw, client, check_request(request, settings))

    data = await renders.once((pid, name), render)
    return MemoryBody(content=data, media_type=media_type, headers=headers)
