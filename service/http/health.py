"""``GET /healthz``: liveness, answered on the event loop whatever the planning load.

:class:`HealthFastPath` answers it before the routing and middleware stack (a probe
costs a few microseconds of the event loop); the route declares it in the OpenAPI page
and gives the same bytes.
"""

from __future__ import annotations

from collections.abc import Callable

import orjson
from fastapi import APIRouter, Request
from fastapi.responses import Response
from starlette.types import ASGIApp, Receive, Scope, Send

from service.contract import Health
from service.contract.responses import PlanningLoad
from service.http.admission import AdmissionSlot
from service.http.dependencies import SettingsDep, get_store
from service.planning import holoplan_version
from service.settings import Settings

__all__ = ["HealthFastPath", "health_body", "router"]

router = APIRouter()

_STORE_STATES = {None: "ok", "store_unavailable": "unavailable", "store_full": "full"}
"""/healthz's ``store`` for each code of a store's health()."""


def health_body(settings: Settings, admission: AdmissionSlot) -> bytes:
    """The body of /healthz: the version, the store's cached health (a shared store is
    probed at most once a second, for <= 50 ms) and the planning pool's load."""
    _, code, _ = get_store(settings).health()
    health = Health(
        status="ok",
        version=holoplan_version(),
        store=_STORE_STATES.get(code, "ok"),
        planning=PlanningLoad.model_validate(admission.get().load()),
    )
    return orjson.dumps(health.model_dump(), option=orjson.OPT_SORT_KEYS)


@router.get(
    "/healthz",
    response_model=Health,
    summary="Liveness",
    operation_id="get_health",
    tags=["health"],
)
async def get_health(settings: SettingsDep, request: Request) -> Response:
    """Cheap liveness check: the planner is not touched; the store's state is its cached
    health; ``planning`` is this process's pool (running, queued, refusals)."""
    body = health_body(settings, request.app.state.admission)
    return Response(content=body, media_type="application/json")


class HealthFastPath:
    """ASGI layer: ``GET``/``HEAD /healthz`` answered at once with :func:`health_body`,
    before the routing, CORS and body-limit layers it does not need."""

    def __init__(
        self, app: ASGIApp, settings: Callable[[], Settings], admission: AdmissionSlot
    ) -> None:
        self.app = app
        self.settings = settings
        self.admission = admission

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["path"] != "/healthz"
            or scope["method"] not in ("GET", "HEAD")
        ):
            await self.app(scope, receive, send)
            return
        body = health_body(self.settings(), self.admission)
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
        ]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send(
            {"type": "http.response.body", "body": b"" if scope["method"] == "HEAD" else body}
        )
