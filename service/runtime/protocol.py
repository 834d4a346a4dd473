"""One connection: uvicorn's httptools protocol with a deadline on a request's headers and
one on its body.

A slow client (silent, slowloris headers, a body never completed) is answered 408 or
closed instead of being held open; see docs/runtime.md.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

import uvicorn

from .internals import HttpToolsProtocol, RequestResponseCycle, ServerState

__all__ = ["CLOSE_GRACE_S", "DeadlineHttpProtocol", "error_response", "over_capacity"]

CLOSE_GRACE_S = 2.0
"""Seconds a closed connection may take to flush its last bytes before it is aborted."""

logger = logging.getLogger("uvicorn.error")

_REASONS = {400: b"Bad Request", 408: b"Request Timeout"}


def error_response(status: int, code: str, detail: str) -> bytes:
    """A whole ``Connection: close`` response with the service's JSON error body, as
    bytes (for a request the app never saw)."""
    body = json.dumps(
        {"argument": None, "code": code, "detail": detail}, sort_keys=True, separators=(",", ":")
    ).encode()
    return (
        b"HTTP/1.1 %d %s\r\n" % (status, _REASONS[status])
        + b"content-type: application/json\r\n"
        + b"cache-control: no-store\r\n"
        + b"content-length: %d\r\n" % len(body)
        + b"connection: close\r\n\r\n"
        + body
    )


OVER_CAPACITY_RETRY_S = 1
"""Retry-After of the connection cap's 503, s (connections free up within a request's time)."""
_OVER_CAPACITY_BODY = json.dumps(
    {
        "argument": None,
        "code": "over_capacity",
        "detail": "the server holds as many connections as it serves at once; retry in "
        f"{OVER_CAPACITY_RETRY_S} s",
    },
    sort_keys=True,
    separators=(",", ":"),
).encode()


async def over_capacity(scope: Any, receive: Any, send: Any) -> None:
    """The ASGI answer of a request over the connection cap: 503 ``over_capacity`` with
    the service's JSON error body and Retry-After, and the connection closed."""
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(_OVER_CAPACITY_BODY)).encode()),
        (b"retry-after", str(OVER_CAPACITY_RETRY_S).encode()),
        (b"cache-control", b"no-store"),
        (b"connection", b"close"),
    ]
    await send({"type": "http.response.start", "status": 503, "headers": headers})
    await send({"type": "http.response.body", "body": _OVER_CAPACITY_BODY})


class DeadlineHttpProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a deadline on a request's headers and one on its
    body.

    - **Headers**: complete within ``header_timeout`` s of the connection opening, or, on a
      keep-alive connection, of the first byte of the next request. Idle time between
      requests is uvicorn's keep-alive timeout; a connection that never sends a byte is
      closed after ``header_timeout``. Beyond: a 408 if some of the request arrived, nothing
      if none did; then the connection is closed.
    - **Body**: complete within ``body_timeout`` s of its headers. Beyond: a 408
      ``request_timeout`` (JSON, like every other error of the service) if no response has
      started, and the app sees ``http.disconnect``; otherwise (the app answered early,
      e.g. a 413, and the client is still trickling the body) the connection is just
      closed.

    Over ``connection_cap`` (open connections, or requests in progress), a request gets
    503 ``over_capacity`` (JSON, Retry-After) and its connection is closed. A request
    that cannot be parsed gets the service's JSON 400 ``bad_request`` and the connection
    is closed (httptools refuses, among others, a ``Content-Length`` together
    with ``Transfer-Encoding``). A closed connection whose last bytes the client does not
    read is aborted after :data:`CLOSE_GRACE_S`, so a peer that stops reading cannot hold it.
    """

    def __init__(
        self,
        config: uvicorn.Config,
        server_state: ServerState,
        app_state: dict[str, Any],
        _loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(config, server_state, app_state, _loop)
        # A plain uvicorn.Config gets the defaults of Settings.
        self.header_timeout: float = getattr(config, "header_timeout", 10.0)
        self.body_timeout: float = getattr(config, "body_timeout", 10.0)
        self.connection_cap: int | None = getattr(config, "connection_cap", None)
        """Connections (and requests in progress) served at once; beyond, 503 (JSON)."""
        self._header_timer: asyncio.TimerHandle | None = None
        self._body_timer: asyncio.TimerHandle | None = None
        self._partial = False
        """Some bytes of a request whose headers are not complete have arrived."""
        self._abort_timer: asyncio.TimerHandle | None = None

    # -- uvicorn's hooks -------------------------------------------------------------

    def connection_made(  # type: ignore[override]
        self, transport: asyncio.Transport
    ) -> None:
        super().connection_made(transport)
        self._header_timer = self.loop.call_later(self.header_timeout, self._header_timed_out)

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        self._cancel_body_timer()
        if self._abort_timer is not None:
            self._abort_timer.cancel()
            self._abort_timer = None
        super().connection_lost(exc)

    def send_400_response(self, msg: str) -> None:
        self._cancel_header_timer()
        self._cancel_body_timer()
        self.transport.write(
            error_response(
                400,
                "bad_request",
                "the request is not valid HTTP/1.1 (RFC 9112): e.g. a malformed request "
                "line or header, or Content-Length together with Transfer-Encoding",
            )
        )
        self._close()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._partial = True
        if self._header_timer is None:  # a keep-alive request: from its first byte
            self._header_timer = self.loop.call_later(self.header_timeout, self._header_timed_out)

    def on_headers_complete(self) -> None:
        self._partial = False
        self._cancel_header_timer()
        app = self.app
        cap = self.connection_cap
        if cap is not None and (len(self.connections) >= cap or len(self.tasks) >= cap):
            # this connection counted: a cap of N serves N - 1 connections, as uvicorn's
            # limit_concurrency did
            logger.warning("Exceeded concurrency limit.")
            self.app = over_capacity  # this request only: answered 503, JSON, Retry-After
        try:
            super().on_headers_complete()
        finally:
            self.app = app
        if self._expects_body() and not self.transport.is_closing():
            self._body_timer = self.loop.call_later(self.body_timeout, self._body_timed_out)

    def on_message_complete(self) -> None:
        self._cancel_body_timer()
        super().on_message_complete()

    # -- the deadlines ---------------------------------------------------------------

    def _expects_body(self) -> bool:
        for name, value in self.headers:
            if name == b"transfer-encoding" or (name == b"content-length" and value != b"0"):
                return True
        return False

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _cancel_body_timer(self) -> None:
        if self._body_timer is not None:
            self._body_timer.cancel()
            self._body_timer = None

    def _header_timed_out(self) -> None:
        self._header_timer = None
        if self.transport.is_closing():
            return
        logger.info(
            "%s - request headers not complete within %g s; connection closed",
            self._peer(),
            self.header_timeout,
        )
        if self._partial:
            self.transport.write(
                error_response(
                    408,
                    "request_timeout",
                    f"request headers not complete within {self.header_timeout:g} s",
                )
            )
        self._close()

    def _body_timed_out(self) -> None:
        self._body_timer = None
        cycle: RequestResponseCycle | None = self.cycle
        if self.transport.is_closing() or cycle is None or not cycle.more_body:
            return
        logger.info(
            "%s - request body not complete within %g s; connection closed",
            self._peer(),
            self.body_timeout,
        )
        if not cycle.response_started:
            # The app is (at most) waiting for the body: it gets http.disconnect, and
            # whatever it sends after is dropped, as for a client that went away.
            cycle.disconnected = True
            cycle.message_event.set()
            self.transport.write(
                error_response(
                    408,
                    "request_timeout",
                    f"request body not complete within {self.body_timeout:g} s",
                )
            )
        self._close()

    def _close(self) -> None:
        """Close after flushing, but abort if the peer does not read within the grace."""
        self.transport.close()
        if self._abort_timer is None:
            self._abort_timer = self.loop.call_later(CLOSE_GRACE_S, self.transport.abort)

    def _peer(self) -> str:
        return f"{self.client[0]}:{self.client[1]}" if self.client else "-"
