"""The FastAPI application: ``service.app:app``."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from importlib.resources import files
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.cors import CORSMiddleware
from starlette.types import ASGIApp, Receive, Scope, Send

from service.admission import AdmissionSlot, PlanningGate
from service.errors import register_error_handlers
from service.headers import SecurityHeaders, page_csp
from service.limits import BodySizeLimit
from service.planning import holoplan_version, warm_up
from service.routes import router
from service.settings import Settings, get_settings

DOCS_STATIC = "/static/docs"
"""Where the vendored Swagger UI assets are served (no CDN: the docs work offline)."""

DESCRIPTION = """\
Rest-to-rest motion planning for the second-order nonholonomic chained form
`xi1'' = u1, xi2'' = u2, xi3'' = xi2 u1` by holonomy extraction (Electronics 2019, 8(11),
1337), and for the planar 3-joint arm with a passive third joint that maps to it.

Every plan is validated by an independent DOP853 simulation (and, for the arm, by the
full multibody dynamics under the planned torques). Errors carry a stable `code`.
"""


class _PathCors:
    """CORS per path: log downloads allow Foxglove's origins, the API only its own list."""

    def __init__(self, app: ASGIApp, settings: Callable[[], Settings]) -> None:
        self.app = app
        self.settings = settings
        self._built: tuple[ASGIApp, ASGIApp] | None = None

    def _apps(self) -> tuple[ASGIApp, ASGIApp]:
        if self._built is None:
            s = self.settings()
            api = CORSMiddleware(
                self.app,
                allow_origins=s.cors_origins,
                allow_methods=["GET", "HEAD", "POST"],
                allow_headers=["Content-Type"],
            )
            logs = CORSMiddleware(
                self.app,
                allow_origins=[*s.log_cors_origins, *s.cors_origins],
                allow_methods=["GET", "HEAD"],
                allow_headers=["Range", "If-None-Match"],
                expose_headers=["Accept-Ranges", "Content-Range", "Content-Length", "ETag"],
            )
            self._built = (api, logs)
        return self._built

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        api, logs = self._apps()
        target = logs if str(scope.get("path", "")).endswith("/log.mcap") else api
        await target(scope, receive, send)


class _LazyBodyLimit:
    """:class:`BodySizeLimit` with the limit read from the settings at the first request."""

    def __init__(self, app: ASGIApp, settings: Callable[[], Settings]) -> None:
        self.app = app
        self.settings = settings
        self._limited: BodySizeLimit | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self._limited is None:
            self._limited = BodySizeLimit(self.app, max_bytes=self.settings().max_body_bytes)
        await self._limited(scope, receive, send)


def _error_examples_keep_null_arguments(schema: dict[str, Any]) -> None:
    """Put back the ``"argument": null`` of error examples, which FastAPI's OpenAPI drops.

    FastAPI serialises the schema without None values, examples included; an error body
    always has ``argument``, so an example without it would misstate the contract.
    """
    for item in schema.get("paths", {}).values():
        for operation in item.values():
            if not isinstance(operation, dict):
                continue
            for response in operation.get("responses", {}).values():
                for media in response.get("content", {}).values():
                    for example in media.get("examples", {}).values():
                        value = example.get("value")
                        if isinstance(value, dict) and {"code", "detail"} <= set(value):
                            value.setdefault("argument", None)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; with ``settings`` given, they replace the environment's."""
    app = FastAPI(
        title="holoplan",
        version=holoplan_version(),
        description=DESCRIPTION,
        docs_url=None,
        redoc_url=None,
        # No redirect of /path/ to /path: Starlette builds its Location from the Host
        # header, so a forged Host would get a redirect to any site. /path/ is a 404.
        redirect_slashes=False,
    )
    resolve: Callable[[], Settings] = get_settings
    if settings is not None:
        fixed = settings
        app.dependency_overrides[get_settings] = lambda: fixed
        resolve = lambda: fixed  # noqa: E731
    register_error_handlers(app)
    app.include_router(router)
    static = Path(str(files("fastapi_offline") / "static"))
    app.mount(DOCS_STATIC, StaticFiles(directory=static), name="docs-static")

    docs_page = get_swagger_ui_html(
        openapi_url=app.openapi_url or "/openapi.json",
        title="holoplan API",
        swagger_js_url=f"{DOCS_STATIC}/swagger-ui-bundle.js",
        swagger_css_url=f"{DOCS_STATIC}/swagger-ui.css",
        swagger_favicon_url=f"{DOCS_STATIC}/favicon.png",
    ).body
    docs_html = bytes(docs_page).decode()
    docs_csp = page_csp(docs_html)
    """The page's policy: its inline script allowed by the hash of the text served."""

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return HTMLResponse(docs_html, headers={"Content-Security-Policy": docs_csp})

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            _error_examples_keep_null_arguments(FastAPI.openapi(app))
        assert app.openapi_schema is not None
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    app.add_middleware(_PathCors, settings=resolve)
    app.add_middleware(_LazyBodyLimit, settings=resolve)
    slot = AdmissionSlot(resolve)
    app.state.admission = slot
    app.add_middleware(PlanningGate, admission=slot.get)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        seconds = warm_up()  # before the first request: healthy means compiled
        # uvicorn's own logger: configured (and shown) wherever uvicorn runs the app
        logging.getLogger("uvicorn.error").info("compiled kernels ready in %.2f s", seconds)
        yield
        slot.shutdown()  # running plans stop at their next deadline check

    app.router.lifespan_context = lifespan
    build_stack = app.build_middleware_stack
    # Outside every other layer, ServerErrorMiddleware's 500s included.
    app.build_middleware_stack = lambda: SecurityHeaders(build_stack())  # type: ignore[method-assign]
    return app


app = create_app()
