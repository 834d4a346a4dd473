"""The server's configuration and entry point: one process, or a supervisor of workers.

:func:`serve` is ``python -m service``: uvicorn with :class:`DeadlineHttpProtocol`,
the connection cap, keep-alive and graceful bound of the HOLOPLAN_* settings, in a
:class:`BoundedServer`, or in a :class:`Supervisor` of workers; see docs/runtime.md.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import uvicorn

from service.settings import Settings

from .internals import STARTUP_FAILURE, check_uvicorn_internals
from .protocol import DeadlineHttpProtocol
from .shutdown import GRACEFUL_SHUTDOWN_S, BoundedServer
from .supervisor import Supervisor, reserve_port

if TYPE_CHECKING:
    from uvicorn._types import ASGIApplication

__all__ = ["ServerConfig", "build_config", "serve"]


class ServerConfig(uvicorn.Config):
    """uvicorn's configuration plus the two read deadlines (s) and the connection cap
    (:class:`~.protocol.DeadlineHttpProtocol` answers it; uvicorn's own
    ``limit_concurrency`` stays off, it answers in plain text)."""

    def __init__(
        self,
        app: ASGIApplication | Callable[..., Any] | str,
        *,
        header_timeout: float,
        body_timeout: float,
        connection_cap: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(app, **kwargs)
        self.header_timeout = header_timeout
        self.body_timeout = body_timeout
        self.connection_cap = connection_cap


def build_config(settings: Settings) -> ServerConfig:
    """The uvicorn configuration of ``python -m service`` for these settings."""
    return ServerConfig(
        "service.app:app",
        header_timeout=settings.header_timeout,
        body_timeout=settings.body_timeout,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=settings.log_level,
        http=DeadlineHttpProtocol,
        connection_cap=settings.max_concurrency,
        timeout_keep_alive=int(max(1, round(settings.keep_alive_timeout))),
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )


def serve(settings: Settings) -> int:
    """Serve until told to stop; the process exit status.

    Raises :class:`~.internals.UvicornInternalsError`, before anything starts, if the
    installed uvicorn lacks an internal that service/runtime relies on.
    """
    check_uvicorn_internals()
    config = build_config(settings)
    if config.workers > 1:
        try:
            hold = reserve_port(config)
        except SystemExit as exc:
            return int(exc.code or STARTUP_FAILURE)
        try:
            return Supervisor(config).run()
        finally:
            hold.close()
    server = BoundedServer(config)
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    return 0 if server.started else STARTUP_FAILURE
