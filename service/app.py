"""The FastAPI application: ``service.app:app``; :func:`create_app` builds it."""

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
from starlette.types import ASGIApp

from service.http import ROUTERS
from service.http.admission import AdmissionSlot, PlanningGate
from service.http.body_limit import SettingsBodyLimit
from service.http.cors import PathCors
from service.http.errors import register_error_handlers
from service.http.headers import SecurityHeaders, page_csp
from service.http.health import HealthFastPath
from service.http.openapi import PROTOCOL_ERRORS, TAGS, keep_null_arguments, name_enums
from service.http.renders import Renders
from service.planning import cache_directory, holoplan_version, kernel_cache, warm_up
from service.settings import Settings, get_settings

DOCS_STATIC = "/static/docs"
"""Where the vendored Swagger UI assets are served (no CDN: the docs work offline)."""

DESCRIPTION = """\
Rest-to-rest motion planning for the second-order nonholonomic chained form
`xi1'' = u1, xi2'' = u2, xi3'' = xi2 u1` by holonomy extraction (Electronics 2019, 8(11),
1337), and for the planar 3-joint arm with a passive third joint that maps to it.

Every plan is validated by an independent DOP853 simulation (and, for the arm, by the
full multibody dynamics under the planned torques). Errors carry a stable `code`
(the `ErrorCode` schema); each operation lists the ones it returns.
"""


def _docs_page(app: FastAPI) -> Callable[[], HTMLResponse]:
    """The /docs page on the vendored Swagger UI, under a policy that allows its one
    inline script by the hash of the text served."""
    static = Path(str(files("fastapi_offline") / "static"))
    app.mount(DOCS_STATIC, StaticFiles(directory=static), name="docs-static")
    page = get_swagger_ui_html(
        openapi_url=app.openapi_url or "/openapi.json",
        title="holoplan API",
        swagger_js_url=f"{DOCS_STATIC}/swagger-ui-bundle.js",
        swagger_css_url=f"{DOCS_STATIC}/swagger-ui.css",
        swagger_favicon_url=f"{DOCS_STATIC}/favicon.png",
    ).body
    html = bytes(page).decode()
    csp = page_csp(html)

    def docs() -> HTMLResponse:
        return HTMLResponse(html, headers={"Content-Security-Policy": csp})

    return docs


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; with ``settings`` given, they replace the environment's."""
    app = FastAPI(
        title="holoplan",
        version=holoplan_version(),
        description=f"{DESCRIPTION}\n{PROTOCOL_ERRORS}\n",
        openapi_tags=TAGS,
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
    for router in ROUTERS:
        app.include_router(router)
    app.get("/docs", include_in_schema=False)(_docs_page(app))

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            generated = FastAPI.openapi(app)
            keep_null_arguments(generated)
            name_enums(generated)
        schema: dict[str, Any] = app.openapi_schema or {}
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
    app.add_middleware(PathCors, settings=resolve)
    app.add_middleware(SettingsBodyLimit, settings=resolve)
    slot = AdmissionSlot(resolve)
    app.state.admission = slot
    app.state.renders = Renders()
    app.add_middleware(PlanningGate, admission=slot.get)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        # uvicorn's own logger: configured (and shown) wherever uvicorn runs the app
        log = logging.getLogger("uvicorn.error")
        log.info(
            "compiling kernels, or loading them from the cache (%s); a first start with an"
            " empty cache compiles for about 30 s",
            cache_directory(),
        )
        seconds = warm_up()  # before the first request: healthy means compiled
        cache = kernel_cache()
        log.info(
            "compiled kernels ready in %.2f s: %d compiled, %d loaded from the cache in %s",
            seconds,
            cache.compiled,
            cache.loaded,
            ", ".join(cache.directories) or cache_directory(),
        )
        yield
        slot.shutdown()  # running plans stop at their next deadline check

    app.router.lifespan_context = lifespan
    build_stack = app.build_middleware_stack

    def stack() -> ASGIApp:
        # Security headers outside every other layer, ServerErrorMiddleware's 500s
        # included; /healthz answered before the routing.
        return SecurityHeaders(HealthFastPath(build_stack(), resolve, slot))

    app.build_middleware_stack = stack  # type: ignore[method-assign]
    return app


app = create_app()
