"""One connection: uvicorn's h11 protocol with a deadline on a request's headers and body.

A slow client (silent, slowloris headers, a body never completed) is answered 408 or
closed instead of being held open; see docs/runtime.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from typing import Any

import h11
import uvicorn

from .internals import H11Protocol, RequestResponseCycle, ServerState

__all__ = ["CLOSE_GRACE_S", "ReadTimeoutH11Protocol"]

CLOSE_GRACE_S = 2.0
"""Seconds a closed connection may take to flush its last bytes before it is aborted."""

logger = logging.getLogger("uvicorn.error")


def _timeout_response(detail: str) -> bytes:
    """The body of a 408, shaped like the service's other errors."""
    body = {"code": "request_timeout", "detail": detail, "argument": None}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


class ReadTimeoutH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on a request's headers and one on its body.

    - **Headers**: complete within ``header_timeout`` s of the connection opening, or, on a
      keep-alive connection, of the first byte of the next request (of the previous
      response's end if bytes of the next request were already waiting). Idle time between
      requests is uvicorn's keep-alive timeout; a connection that never sends a byte is
      closed after ``header_timeout``. Beyond: a 408 if some of the request arrived (it
      cannot be parsed, so it is written raw), nothing if none did; then the connection
      is closed.
    - **Body**: complete within ``body_timeout`` s of its headers. Beyond: a 408
      ``request_timeout`` (JSON, like every other error of the service) if no response
      has started, the app sees ``http.disconnect``; otherwise (the app answered early,
      e.g. a 413, and the client is still trickling the body) the connection is just
      closed.

    A closed connection whose last bytes the client does not read is aborted after
    :data:`CLOSE_GRACE_S`, so a peer that stops reading cannot hold it either.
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
        self._header_timer: asyncio.TimerHandle | None = None
        self._body_timer: asyncio.TimerHandle | None = None
        self._body_cycle: RequestResponseCycle | None = None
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

    def handle_events(self) -> None:
        super().handle_events()
        self._track_deadlines()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._track_deadlines()

    # -- the deadlines ---------------------------------------------------------------

    def _track_deadlines(self) -> None:
        """Arm or cancel the deadlines for the state h11 is now in."""
        if self.transport.is_closing() or self.transport.get_protocol() is not self:
            self._cancel_header_timer()  # closed, or handed over (a WebSocket upgrade)
            self._cancel_body_timer()
            return
        their_state = self.conn.their_state
        if their_state is h11.IDLE:
            # Waiting for headers: the first request's deadline runs from the connection
            # opening; a later request's from its first byte (idle is keep-alive's job).
            if self._header_timer is None and self.conn.trailing_data[0]:
                self._header_timer = self.loop.call_later(
                    self.header_timeout, self._header_timed_out
                )
        else:
            self._cancel_header_timer()
        if their_state is h11.SEND_BODY:
            if self._body_cycle is not self.cycle:  # a new request's body
                self._cancel_body_timer()
                self._body_cycle = self.cycle
                self._body_timer = self.loop.call_later(self.body_timeout, self._body_timed_out)
        else:
            self._cancel_body_timer()

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _cancel_body_timer(self) -> None:
        if self._body_timer is not None:
            self._body_timer.cancel()
            self._body_timer = None
        self._body_cycle = None

    def _header_timed_out(self) -> None:
        self._header_timer = None
        if self.transport.is_closing() or self.conn.their_state is not h11.IDLE:
            return
        partial = bool(self.conn.trailing_data[0])
        logger.info(
            "%s - request headers not complete within %g s; connection closed",
            self._peer(),
            self.header_timeout,
        )
        if partial:
            # h11 has no request to answer yet, so the 408 is written as bytes.
            body = _timeout_response(
                f"request headers not complete within {self.header_timeout:g} s"
            )
            self.transport.write(
                b"HTTP/1.1 408 Request Timeout\r\n"
                b"content-type: application/json\r\n"
                b"content-length: " + str(len(body)).encode() + b"\r\n"
                b"connection: close\r\n\r\n" + body
            )
        self._close()

    def _body_timed_out(self) -> None:
        self._body_timer = None
        cycle, self._body_cycle = self._body_cycle, None
        if self.transport.is_closing() or self.conn.their_state is not h11.SEND_BODY:
            return
        logger.info(
            "%s - request body not complete within %g s; connection closed",
            self._peer(),
            self.body_timeout,
        )
        if (
            cycle is not None
            and cycle is self.cycle
            and not cycle.response_started
            and self.conn.our_state is h11.SEND_RESPONSE
        ):
            # The app is (at most) waiting for the body: it gets http.disconnect, and
            # whatever it sends after is dropped, as for a client that went away.
            cycle.disconnected = True
            cycle.message_event.set()
            body = _timeout_response(f"request body not complete within {self.body_timeout:g} s")
            headers = [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *self.server_state.default_headers,
            ]
            with contextlib.suppress(h11.LocalProtocolError):
                self.transport.write(
                    self.conn.send(
                        h11.Response(status_code=408, headers=headers, reason=b"Request Timeout")
                    )
                    or b""
                )
                self.transport.write(self.conn.send(h11.Data(data=body)) or b"")
                self.transport.write(self.conn.send(h11.EndOfMessage()) or b"")
        self._close()

    def _close(self) -> None:
        """Close after flushing, but abort if the peer does not read within the grace."""
        self.transport.close()
        if self._abort_timer is None:
            self._abort_timer = self.loop.call_later(CLOSE_GRACE_S, self.transport.abort)

    def _peer(self) -> str:
        return f"{self.client[0]}:{self.client[1]}" if self.client else "-"
