"""CORS per path: the plan log allows Foxglove's web apps, the API only its own list."""

from __future__ import annotations

from collections.abc import Callable

from starlette.middleware.cors import CORSMiddleware
from starlette.types import ASGIApp, Receive, Scope, Send

from service.settings import Settings

__all__ = ["PathCors"]


class PathCors:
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
