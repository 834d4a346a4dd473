"""The server's configuration and entry point: one process, or a supervisor of workers.

:func:`serve` is ``python -m service``: uvicorn with :class:`DeadlineHttpProtocol` (its
deadlines, head limits and connection caps), keep-alive and graceful bound of the
HOLOPLAN_* settings, in a :class:`BoundedServer`, or in a :class:`Supervisor` of workers;
see docs/runtime.md.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import uvicorn

from service.settings import Settings

from .internals import STARTUP_FAILURE, check_uvicorn_internals
from .protocol import (
    DEFAULT_FIRST_BYTE_TIMEOUT,
    DEFAULT_MAX_HEADER_BYTES,
    DEFAULT_MAX_HEADER_COUNT,
    DEFAULT_SEND_TIMEOUT,
    DeadlineHttpProtocol,
)
from .shutdown import GRACEFUL_SHUTDOWN_S, BoundedServer
from .supervisor import Supervisor, reserve_port

if TYPE_CHECKING:
    from uvicorn._types import ASGIApplication

__all__ = ["ServerConfig", "build_config", "serve"]


class ServerConfig(uvicorn.Config):
    """uvicorn's configuration plus what :class:`~.protocol.DeadlineHttpProtocol` reads:
    the read deadlines and the send deadline (s), the request head's limits, and the
    connection caps (it answers them; uvicorn's own ``limit_concurrency`` stays off, it
    answers in plain text). The defaults are those of :class:`~service.settings.Settings`
    except the caps (none)."""

    def __init__(
        self,
        app: ASGIApplication | Callable[..., Any] | str,
        *,
        header_timeout: float,
        body_timeout: float,
        connection_cap: int | None = None,
        max_connections_per_client: int | None = None,
        first_byte_timeout: float = DEFAULT_FIRST_BYTE_TIMEOUT,
        send_timeout: float = DEFAULT_SEND_TIMEOUT,
        max_header_bytes: int = DEFAULT_MAX_HEADER_BYTES,
        max_header_count: int = DEFAULT_MAX_HEADER_COUNT,
        **kwargs: Any,
    ) -> None:
        super().__init__(app, **kwargs)
        self.header_timeout = header_timeout
        self.body_timeout = body_timeout
        self.connection_cap = connection_cap
        self.max_connections_per_client = max_connections_per_client
        self.first_byte_timeout = first_byte_timeout
        self.send_timeout = send_timeout
        self.max_header_bytes = max_header_bytes
        self.max_header_count = max_header_count


def build_config(settings: Settings) -> ServerConfig:
    """The uvicorn configuration of ``python -m service`` for these settings."""
    return ServerConfig(
        "service.app:app",
        header_timeout=settings.header_timeout,
        body_timeout=settings.body_timeout,
        first_byte_timeout=settings.first_byte_timeout,
        send_timeout=settings.send_timeout,
        max_header_bytes=settings.max_header_bytes,
        max_header_count=settings.max_header_count,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=settings.log_level,
        http=DeadlineHttpProtocol,
        # no WebSocket routes: never hand a connection over to another protocol (its
        # caps and deadlines would be lost with it)
        ws="none",
        connection_cap=settings.max_concurrency,
        max_connections_per_client=settings.max_connections_per_client,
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
