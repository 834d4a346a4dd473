"""One connection: uvicorn's httptools protocol with deadlines on reading a request and on
writing its response, strict framing, bounded request heads, and connection caps that
/healthz is exempt from.

A slow or hostile client (silent, slowloris headers, a body never completed, a response
never read, an oversize or ambiguous request head, too many connections from one address)
is answered or closed instead of being held open; see docs/runtime.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import functools
import itertools
import json
import logging
import socket
import struct
import sys
import termios
import weakref
from collections.abc import Awaitable, Callable
from typing import Any, NamedTuple

import httptools
import uvicorn

from .internals import HttpToolsProtocol, RequestResponseCycle, ServerState

__all__ = [
    "CLOSE_GRACE_S",
    "WRITE_BUFFER_HIGH",
    "DeadlineHttpProtocol",
    "error_response",
    "over_capacity",
]

CLOSE_GRACE_S = 2.0
"""Seconds a closed connection may take to flush its last bytes before it is aborted."""

WRITE_BUFFER_HIGH = 256 * 1024
"""High-water mark of a connection's output buffer, bytes (the low one is a quarter of it):
above it uvicorn's ``send`` waits until the client has taken bytes, so a streaming app is
held back by a slow reader instead of buffering its whole response."""

# Defaults for a plain uvicorn.Config (service.settings.Settings has the same).
DEFAULT_HEADER_TIMEOUT = 10.0
DEFAULT_BODY_TIMEOUT = 10.0
DEFAULT_FIRST_BYTE_TIMEOUT = 2.0
DEFAULT_SEND_TIMEOUT = 30.0
DEFAULT_MAX_HEADER_BYTES = 16 * 1024
DEFAULT_MAX_HEADER_COUNT = 100

_SIOCOUTQ: int | None = termios.TIOCOUTQ if sys.platform == "linux" else None
"""ioctl of a TCP socket's unacknowledged send queue, bytes (Linux: SIOCOUTQ is TIOCOUTQ)."""

SEND_CHECK_MAX_S = 1.0
"""Longest interval between two looks at a stalled output buffer, s (a quarter of
send_timeout when that is shorter)."""

logger = logging.getLogger("uvicorn.error")

_REASONS = {
    400: b"Bad Request",
    408: b"Request Timeout",
    431: b"Request Header Fields Too Large",
    503: b"Service Unavailable",
    505: b"HTTP Version Not Supported",
}
_API_CSP = b"default-src 'none'; frame-ancestors 'none'"
"""service.http.headers.API_CSP: what the app's responses carry, on the protocol's too."""
_VERSIONS = ("1.0", "1.1")
"""The HTTP versions served; any other is answered 505."""
_HEALTH_PATH = b"/healthz"
_HEALTH_METHODS = (b"GET", b"HEAD")
_REQUEST_LINE_OVERHEAD = len(b"  HTTP/1.1\r\n")
"""Bytes of a request line besides its method and target."""
_FIELD_OVERHEAD = len(b": \r\n")
"""Bytes of a header line besides its name and value."""


def _json_body(code: str, detail: str) -> bytes:
    return json.dumps(
        {"argument": None, "code": code, "detail": detail}, sort_keys=True, separators=(",", ":")
    ).encode()


def error_response(status: int, code: str, detail: str) -> bytes:
    """A whole ``Connection: close`` response with the service's JSON error body, as
    bytes (for a request the app never saw)."""
    body = _json_body(code, detail)
    return (
        b"HTTP/1.1 %d %s\r\n" % (status, _REASONS[status])
        + b"content-type: application/json\r\n"
        + b"cache-control: no-store\r\n"
        + b"x-content-type-options: nosniff\r\n"
        + b"content-security-policy: "
        + _API_CSP
        + b"\r\n"
        + b"content-length: %d\r\n" % len(body)
        + b"connection: close\r\n\r\n"
        + body
    )


ASGIApp = Callable[[Any, Any, Any], Awaitable[None]]


def _error_app(
    status: int, code: str, detail: str, *, close: bool, retry_after: int | None = None
) -> ASGIApp:
    """An ASGI app answering every request with the service's JSON error (for a request
    the protocol answers in the app's place, through uvicorn's cycle: its access log,
    default headers, HEAD and keep-alive handling)."""
    body = _json_body(code, detail)
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"cache-control", b"no-store"),
        (b"x-content-type-options", b"nosniff"),
        (b"content-security-policy", _API_CSP),
    ]
    if retry_after is not None:
        headers.append((b"retry-after", str(retry_after).encode()))
    if close:
        headers.append((b"connection", b"close"))

    async def app(scope: Any, receive: Any, send: Any) -> None:
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    return app


OVER_CAPACITY_RETRY_S = 1
"""Retry-After of the connection caps' 503, s (connections free up within a request's time)."""

over_capacity = _error_app(
    503,
    "over_capacity",
    "the server holds as many connections as it serves at once "
    f"(HOLOPLAN_MAX_CONCURRENCY); retry in {OVER_CAPACITY_RETRY_S} s",
    close=True,
    retry_after=OVER_CAPACITY_RETRY_S,
)
"""The ASGI answer of a request over the connection cap: 503 ``over_capacity`` with the
service's JSON error body and Retry-After, and the connection closed."""

_DUPLICATE_RANGE = _error_app(
    400,
    "bad_request",
    "the request has more than one Range header field: send one (RFC 9110, section 14.2)",
    close=False,
)
"""The answer of a request with two Range fields; its connection is kept."""


@functools.cache
def _over_client_cap(cap: int) -> ASGIApp:
    return _error_app(
        503,
        "over_capacity",
        f"this client address holds more than {cap} connections to this server process "
        f"(HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT): reuse or close some; retry in "
        f"{OVER_CAPACITY_RETRY_S} s",
        close=True,
        retry_after=OVER_CAPACITY_RETRY_S,
    )


class _Rejection(NamedTuple):
    """An answer to a request the app never sees; its connection is closed."""

    status: int
    code: str
    detail: str


class _RejectedError(Exception):
    """Raised in a parser callback to stop parsing; the rejection is on the protocol."""


class _Peers:
    """The open connections of one worker (one ServerState) by client address, each
    address's in opening order, and how many are beyond their address's cap."""

    def __init__(self) -> None:
        self.by_address: dict[str, dict[DeadlineHttpProtocol, None]] = {}
        self.excess = 0


_PEERS: weakref.WeakKeyDictionary[ServerState, _Peers] = weakref.WeakKeyDictionary()


class DeadlineHttpProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with deadlines, strict framing, bounded heads and caps.

    Deadlines (each closes the connection):

    - **First byte**: a new connection sends the first byte of its first request within
      ``first_byte_timeout`` s of opening; beyond, it is closed without an answer.
    - **Headers**: complete within ``header_timeout`` s of the connection opening, or, on a
      keep-alive connection, of the first byte of the next request. Idle time between
      requests is uvicorn's keep-alive timeout. Beyond: a 408 if some of the request
      arrived, nothing if none did.
    - **Body**: complete within ``body_timeout`` s of its headers. Beyond: a 408
      ``request_timeout`` (JSON, like every other error of the service) if no response has
      started, and the app sees ``http.disconnect``; otherwise (the app answered early,
      e.g. a 413, and the client is still trickling the body) the connection is just
      closed.
    - **Send**: output waiting for the client (above :data:`WRITE_BUFFER_HIGH` uvicorn's
      ``send`` holds the app back) of which the client takes no byte for ``send_timeout``
      s: the connection is reset (logged).

    Framing (RFC 9112), answered with the service's JSON error before the app runs, the
    connection closed: a request httptools cannot parse, ``Content-Length`` together
    with ``Transfer-Encoding``, or two Content-Length, 400 ``bad_request`` (nothing after
    the head is parsed, so no request hidden in a body runs); a head (request line and
    headers) over ``max_header_bytes`` or with more than ``max_header_count`` fields, 431
    ``headers_too_large``, counted as it is parsed, so even a head sent in one write
    stops at the limit; an HTTP version other than 1.0 and 1.1, 505
    ``http_version_not_supported``. Two ``Range`` fields: 400 ``bad_request``, the
    connection kept. Absolute-form targets (``GET http://host/path``) are served as
    their path.

    Caps, each answered 503 ``over_capacity`` (JSON, Retry-After) and the connection
    closed, ``GET``/``HEAD /healthz`` exempt from both: ``connection_cap`` (open
    connections, or requests in progress, this one included, as uvicorn's
    ``limit_concurrency``), and ``max_connections_per_client`` (a request on a
    connection that is not among its client address's oldest that many open ones; the
    connections beyond do not count against ``connection_cap``). A closed connection
    whose last bytes the client does not read is reset after :data:`CLOSE_GRACE_S`.
    """

    def __init__(
        self,
        config: uvicorn.Config,
        server_state: ServerState,
        app_state: dict[str, Any],
        _loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(config, server_state, app_state, _loop)
        # A plain uvicorn.Config gets the defaults of Settings (and no caps).
        self.header_timeout: float = getattr(config, "header_timeout", DEFAULT_HEADER_TIMEOUT)
        self.body_timeout: float = getattr(config, "body_timeout", DEFAULT_BODY_TIMEOUT)
        self.first_byte_timeout: float = getattr(
            config, "first_byte_timeout", DEFAULT_FIRST_BYTE_TIMEOUT
        )
        self.send_timeout: float = getattr(config, "send_timeout", DEFAULT_SEND_TIMEOUT)
        self.max_header_bytes: int = getattr(config, "max_header_bytes", DEFAULT_MAX_HEADER_BYTES)
        self.max_header_count: int = getattr(config, "max_header_count", DEFAULT_MAX_HEADER_COUNT)
        self.connection_cap: int | None = getattr(config, "connection_cap", None)
        """Connections (and requests in progress) served at once; beyond, 503 (JSON)."""
        self.client_cap: int | None = getattr(config, "max_connections_per_client", None)
        """Connections of one client address served at once; beyond, 503 (JSON)."""
        self._header_timer: asyncio.TimerHandle | None = None
        self._body_timer: asyncio.TimerHandle | None = None
        self._first_byte_timer: asyncio.TimerHandle | None = None
        self._send_timer: asyncio.TimerHandle | None = None
        self._abort_timer: asyncio.TimerHandle | None = None
        self._partial = False
        """Some bytes of a request whose headers are not complete have arrived."""
        self._lost = False
        # The request head being read, and its limits.
        self._in_head = True
        """The next bytes are (or precede) a request head: from the opening and from the
        end of each request, until its headers are complete."""
        self._head_events = 0
        """Heads completed and requests ended so far (a change during one read: the read
        held the end of a request or a head)."""
        self._parsed_bytes = 0
        """Bytes of this head parsed so far (request line, complete header lines)."""
        self._received_bytes = 0
        """Bytes read while this head was not complete (partial header lines included)."""
        self._fields = 0
        self._rejection: _Rejection | None = None
        """Set by a parser callback that refuses the request, answered by send_400_response."""
        self._send_progress = (0.0, 0)
        """(loop time, bytes unsent) when the client last took bytes."""
        self._peers: dict[DeadlineHttpProtocol, None] | None = None

    # -- uvicorn's hooks -------------------------------------------------------------

    def connection_made(  # type: ignore[override]
        self, transport: asyncio.Transport
    ) -> None:
        super().connection_made(transport)
        transport.set_write_buffer_limits(high=WRITE_BUFFER_HIGH)
        self._header_timer = self.loop.call_later(self.header_timeout, self._header_timed_out)
        self._first_byte_timer = self.loop.call_later(
            self.first_byte_timeout, self._first_byte_timed_out
        )
        if self.client is not None:
            peers = _PEERS.setdefault(self.server_state, _Peers())
            self._peers = peers.by_address.setdefault(self.client[0], {})
            self._peers[self] = None
            if self.client_cap is not None and len(self._peers) > self.client_cap:
                peers.excess += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self._lost = True
        self._cancel_header_timer()
        self._cancel_body_timer()
        for timer in (self._first_byte_timer, self._send_timer, self._abort_timer):
            if timer is not None:
                timer.cancel()
        self._first_byte_timer = self._send_timer = self._abort_timer = None
        self._forget_peer()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._first_byte_timer is not None:
            self._first_byte_timer.cancel()
            self._first_byte_timer = None
        events, in_head = self._head_events, self._in_head
        super().data_received(data)
        if self.transport.is_closing() or not self._in_head:
            return
        # Still in a head: httptools holds its partial last header line, which no
        # callback has counted yet; so count what was read.
        if in_head and events == self._head_events:
            self._received_bytes += len(data)  # this read was all head
        else:  # a request or a head ended in this read: its head's part is at least
            self._received_bytes = self._parsed_bytes
        if self._received_bytes > self.max_header_bytes:
            self._refuse(self._head_too_large())

    def send_400_response(self, msg: str) -> None:
        # Called by uvicorn's data_received while it handles the parser's error: a
        # rejection of a callback below, or what httptools refused.
        self._refuse(self._rejection or self._parse_error(sys.exc_info()[1]))

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._partial = True
        self._parsed_bytes = self._fields = 0
        if self._header_timer is None:  # a keep-alive request: from its first byte
            self._header_timer = self.loop.call_later(self.header_timeout, self._header_timed_out)

    def on_url(self, url: bytes) -> None:
        if not self._parsed_bytes:
            self._parsed_bytes = _REQUEST_LINE_OVERHEAD + len(self.parser.get_method())
        self._parsed_bytes += len(url)
        if self._parsed_bytes > self.max_header_bytes:
            self._reject(self._head_too_large())
        super().on_url(url)

    def on_header(self, name: bytes, value: bytes) -> None:
        self._fields += 1
        self._parsed_bytes += len(name) + len(value) + _FIELD_OVERHEAD
        if self._fields > self.max_header_count:
            self._reject(
                _Rejection(
                    431,
                    "headers_too_large",
                    f"the request has more than {self.max_header_count} header fields "
                    "(HOLOPLAN_MAX_HEADER_COUNT)",
                )
            )
        if self._parsed_bytes > self.max_header_bytes:
            self._reject(self._head_too_large())
        super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self._partial = False
        self._in_head = False
        self._head_events += 1
        self._received_bytes = 0
        self._cancel_header_timer()
        rejection = self._framing_error()
        if rejection is not None:
            self._reject(rejection)  # before the app: nothing after this head is parsed
        app = self.app
        self.app = self._substitute() or app  # this request only
        try:
            super().on_headers_complete()
        finally:
            self.app = app
        if self._expects_body() and not self.transport.is_closing():
            self._body_timer = self.loop.call_later(self.body_timeout, self._body_timed_out)

    def on_message_complete(self) -> None:
        self._in_head = True
        self._head_events += 1
        self._parsed_bytes = 0  # the next head's, if it begins in this read
        self._cancel_body_timer()
        super().on_message_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._watch_send()  # the response's last bytes may still wait for the client

    def pause_writing(self) -> None:
        super().pause_writing()
        self._watch_send()

    # -- the request head ------------------------------------------------------------

    def _reject(self, rejection: _Rejection) -> None:
        """In a parser callback: stop parsing, and answer ``rejection`` (uvicorn's
        data_received gets the parser's error and calls send_400_response)."""
        self._rejection = rejection
        raise _RejectedError(rejection.code)

    def _head_too_large(self) -> _Rejection:
        return _Rejection(
            431,
            "headers_too_large",
            f"the request head (request line and headers) is over {self.max_header_bytes} "
            "bytes (HOLOPLAN_MAX_HEADER_BYTES)",
        )

    def _parse_error(self, exc: BaseException | None) -> _Rejection:
        """The answer to what httptools refused (``exc``, its error, if known)."""
        reason = str(exc) if isinstance(exc, httptools.HttpParserError) else ""
        if reason == "Invalid HTTP version":
            return self._bad_version(None)
        if isinstance(exc, httptools.HttpParserCallbackError) or not reason:
            reason = "a malformed request line or header"
        return _Rejection(
            400, "bad_request", f"the request is not valid HTTP/1.1 (RFC 9112): {reason}"
        )

    @staticmethod
    def _bad_version(version: str | None) -> _Rejection:
        named = f"HTTP/{version}" if version else "the request's HTTP version"
        return _Rejection(
            505,
            "http_version_not_supported",
            f"{named} is not supported: send HTTP/1.1 (or HTTP/1.0)",
        )

    def _framing_error(self) -> _Rejection | None:
        """A complete head the app must not see: its version, or an ambiguous length.

        httptools refuses Content-Length with Transfer-Encoding, and a second
        Content-Length, already while parsing the fields; checked here again so that a
        lenient parser cannot let a request hidden in a body through."""
        version = self.parser.get_http_version()
        if version not in _VERSIONS:
            return self._bad_version(version)
        lengths = {value.strip() for name, value in self.headers if name == b"content-length"}
        coded = any(name == b"transfer-encoding" for name, _ in self.headers)
        if (lengths and coded) or len(lengths) > 1:
            return _Rejection(
                400,
                "bad_request",
                "the request is not valid HTTP/1.1 (RFC 9112): Content-Length together "
                "with Transfer-Encoding, or two Content-Length values",
            )
        return None

    def _substitute(self) -> ASGIApp | None:
        """The answer in the app's place for this request, if any: over a cap (not
        /healthz), or two Range fields."""
        if not self._is_health():
            cap = self.connection_cap
            if cap is not None:
                peers = _PEERS.get(self.server_state)
                held = len(self.connections) - (peers.excess if peers else 0)
                if held >= cap or len(self.tasks) >= cap:
                    # this connection counted: a cap of N serves N - 1 connections, as
                    # uvicorn's limit_concurrency did
                    logger.warning("Exceeded concurrency limit.")
                    return over_capacity
            if self._beyond_client_cap():
                logger.warning(
                    "%s - over %d connections from this address; answered 503",
                    self._peer(),
                    self.client_cap,
                )
                return _over_client_cap(self.client_cap or 0)
        if sum(name == b"range" for name, _ in self.headers) > 1:
            return _DUPLICATE_RANGE
        return None

    def _is_health(self) -> bool:
        if self.parser.get_method() not in _HEALTH_METHODS:
            return False
        try:
            return bool(httptools.parse_url(self.url).path == _HEALTH_PATH)
        except httptools.HttpParserError:
            return False

    # -- the connection caps ---------------------------------------------------------

    def _beyond_client_cap(self) -> bool:
        """This connection is not among its address's oldest ``client_cap`` open ones."""
        cap, peers = self.client_cap, self._peers
        if cap is None or peers is None or len(peers) <= cap:
            return False
        return self not in itertools.islice(peers, cap)

    def _forget_peer(self) -> None:
        peers = self._peers
        if peers is None or self not in peers or self.client is None:
            return
        registry = _PEERS.get(self.server_state)
        if registry is not None and self.client_cap is not None and len(peers) > self.client_cap:
            registry.excess -= 1
        del peers[self]
        if not peers and registry is not None and registry.by_address.get(self.client[0]) is peers:
            del registry.by_address[self.client[0]]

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

    def _first_byte_timed_out(self) -> None:
        self._first_byte_timer = None
        if self.transport.is_closing():
            return
        logger.info(
            "%s - no request within %g s of connecting; connection closed",
            self._peer(),
            self.first_byte_timeout,
        )
        self._close()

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

    def _watch_send(self) -> None:
        """Look at the output buffer until it is empty; reset if the output waiting for
        the client does not shrink for ``send_timeout`` s."""
        if self._lost or self._send_timer is not None:
            return
        if self.transport.get_write_buffer_size():
            self._send_progress = (self.loop.time(), self._unsent())
            self._send_timer = self.loop.call_later(self._send_check_s(), self._check_send)

    def _send_check_s(self) -> float:
        return min(SEND_CHECK_MAX_S, self.send_timeout / 4)

    def _unsent(self) -> int:
        """Bytes of output the client has not acknowledged: the transport's buffer and,
        on Linux, the socket's send queue (SIOCOUTQ). The kernel's buffer (up to MBs)
        only lets the transport write again once a good part of it is free: without
        it, a client reading slowly would look like one reading nothing."""
        size = self.transport.get_write_buffer_size()
        sock = self.transport.get_extra_info("socket")
        if _SIOCOUTQ is not None and sock is not None:
            with contextlib.suppress(OSError, ValueError):
                queued = fcntl.ioctl(sock.fileno(), _SIOCOUTQ, b"\0" * 4)
                size += int.from_bytes(queued, sys.byteorder, signed=True)
        return size

    def _check_send(self) -> None:
        self._send_timer = None
        if self._lost:
            return
        if not self.transport.get_write_buffer_size():
            return  # all handed to the kernel
        size = self._unsent()
        now = self.loop.time()
        since, last = self._send_progress
        if size < last:
            self._send_progress = (now, size)  # the client took some
        else:  # nothing taken (more may have been written)
            self._send_progress = (since, size)
            if now - since >= self.send_timeout:
                logger.info(
                    "%s - the client took no byte of the response for %.2f s (%d bytes "
                    "waiting, send timeout %g s); connection reset",
                    self._peer(),
                    now - since,
                    size,
                    self.send_timeout,
                )
                self._reset()
                return
        self._send_timer = self.loop.call_later(self._send_check_s(), self._check_send)

    def _refuse(self, rejection: _Rejection) -> None:
        """Answer ``rejection`` in the app's place and close the connection."""
        self._rejection = None
        self._cancel_header_timer()
        self._cancel_body_timer()
        if rejection.status != 400:
            logger.info(
                "%s - %d %s; connection closed", self._peer(), rejection.status, rejection.code
            )
        self.transport.write(error_response(*rejection))
        self._close()

    def _close(self) -> None:
        """Close after flushing, but reset if the peer does not read within the grace."""
        self.transport.close()
        if self._abort_timer is None:
            self._abort_timer = self.loop.call_later(CLOSE_GRACE_S, self._reset)

    def _reset(self) -> None:
        """Abort the connection with a TCP reset: the kernel drops what the client did
        not take (a plain close would queue the FIN behind it, keeping the socket and its
        buffer in the kernel while the client still reads nothing)."""
        if self._lost:
            return
        sock = self.transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.transport.abort()

    def _peer(self) -> str:
        return f"{self.client[0]}:{self.client[1]}" if self.client else "-"
