"""Serving the app: read deadlines for slow clients, bounded shutdown, workers that die with
their master.

Why this is written here rather than configured: uvicorn (0.57, see ``uvicorn.Config``
in the virtualenv) has no deadline for reading a request. What it has is
``timeout_keep_alive`` (idle time *between* requests, armed only after a response, and
cancelled by the first byte of the next request), ``limit_concurrency`` (503 beyond a
count of connections and tasks), ``limit_max_requests``/``limit_connection_max_age``
(recycling), ``timeout_graceful_shutdown``, ``timeout_lame_duck``,
``timeout_worker_healthcheck`` and ``h11_max_incomplete_event_size`` (a size bound on
headers, not a time bound). So a connection that never sends a byte, sends its headers a
byte at a time (slowloris) or declares a Content-Length it never completes is held open
for ever, and counts against ``limit_concurrency`` all along. :class:`ReadTimeoutH11Protocol`
adds the two missing deadlines to uvicorn's h11 protocol; ``http`` is pinned to it, so the
behaviour does not depend on whether httptools happens to be installed (it is not: uvicorn's
``auto`` picks h11 here today).

uvicorn's ``Multiprocess`` supervisor starts workers that do not notice when it dies: after
a SIGKILL of the master they keep the listening socket and a restart fails with "address
already in use". :class:`Supervisor` (used when ``workers > 1``) spawns uvicorn's own worker
process class, each worker asking the kernel for SIGTERM when its parent dies
(``prctl(PR_SET_PDEATHSIG)``, Linux) and watching ``os.getppid()`` as well (any POSIX).

Every server process (the only one with ``workers == 1``, each worker otherwise) ends within
:data:`GRACEFUL_SHUTDOWN_S` + :data:`HARD_EXIT_MARGIN_S` of its SIGTERM: uvicorn's graceful
shutdown cancels requests still running after :data:`GRACEFUL_SHUTDOWN_S`, and
:class:`BoundedServer` exits hard if anything (the lifespan shutdown has no bound of its
own) still holds the process after the margin.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import h11
import uvicorn
from uvicorn._types import ASGIApplication
from uvicorn.config import STARTUP_FAILURE
from uvicorn.protocols.http.h11_impl import H11Protocol, RequestResponseCycle
from uvicorn.server import ServerState
from uvicorn.supervisors.multiprocess import Process

from service.settings import Settings

__all__ = [
    "CLOSE_GRACE_S",
    "GRACEFUL_SHUTDOWN_S",
    "HARD_EXIT_MARGIN_S",
    "WATCHDOG_PERIOD_S",
    "BoundedServer",
    "ReadTimeoutH11Protocol",
    "ServerConfig",
    "Supervisor",
    "build_config",
    "serve",
]

GRACEFUL_SHUTDOWN_S = 10
"""Seconds requests still running at SIGTERM may take before uvicorn cancels them."""

HARD_EXIT_MARGIN_S = 5.0
"""Seconds beyond :data:`GRACEFUL_SHUTDOWN_S` after which a process still alive exits hard."""

WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that its master is still its parent."""

CLOSE_GRACE_S = 2.0
"""Seconds a closed connection may take to flush its last bytes before it is aborted."""

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

logger = logging.getLogger("uvicorn.error")


class ServerConfig(uvicorn.Config):
    """uvicorn's configuration plus the two read deadlines, in seconds."""

    def __init__(
        self,
        app: ASGIApplication | Callable[..., Any] | str,
        *,
        header_timeout: float,
        body_timeout: float,
        **kwargs: Any,
    ) -> None:
        super().__init__(app, **kwargs)
        self.header_timeout = header_timeout
        self.body_timeout = body_timeout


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


# -- processes -------------------------------------------------------------------------


def _exit_hard(reason: str) -> None:
    """End this process now, whatever its threads are doing."""
    with contextlib.suppress(Exception):
        logger.error("process %d exiting hard: %s", os.getpid(), reason)
        for handler in logging.getLogger("uvicorn.error").handlers:
            handler.flush()
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    os._exit(1)


class BoundedServer(uvicorn.Server):
    """uvicorn's server, exiting hard if a shutdown signal has not ended it in time.

    uvicorn bounds the wait for running requests (``timeout_graceful_shutdown``: their
    tasks are cancelled; a sync route's thread does not hold the process, which ends by
    the SIGTERM uvicorn re-raises) but not what comes after: the app's lifespan shutdown
    (e.g. joining an executor) has no bound. So the first SIGTERM/SIGINT also arms a
    timer of ``timeout_graceful_shutdown`` + :data:`HARD_EXIT_MARGIN_S` s after which the
    process exits with status 1.
    """

    _hard_exit_timer: threading.Timer | None = None

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        super().handle_exit(sig, frame)
        if self._hard_exit_timer is None:
            bound = (self.config.timeout_graceful_shutdown or 0) + HARD_EXIT_MARGIN_S
            timer = threading.Timer(
                bound, _exit_hard, args=(f"still running {bound:g} s after signal {sig}",)
            )
            timer.daemon = True
            timer.start()
            self._hard_exit_timer = timer


def _die_with_master(master_pid: int) -> None:
    """In a worker: end (by SIGTERM, so gracefully) when the master is no longer our parent."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
                logger.warning("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())
        except (OSError, AttributeError) as exc:  # no libc symbol: the watchdog remains
            logger.warning("prctl(PR_SET_PDEATHSIG) unavailable: %s", exc)
    if os.getppid() != master_pid:  # the master died before the prctl took effect
        raise SystemExit(0)

    def watch() -> None:
        while os.getppid() == master_pid:
            time.sleep(WATCHDOG_PERIOD_S)
        logger.warning("master [%d] is gone; worker [%d] exiting", master_pid, os.getpid())
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="holoplan-master-watchdog", daemon=True).start()


class _Worker(Process):
    """uvicorn's worker process, which also dies with its master and exits in bounded time."""

    def __init__(self, config: uvicorn.Config, sockets: list[socket.socket]) -> None:
        self.master_pid = os.getpid()
        super().__init__(config, sockets)

    def target(self, sockets: list[socket.socket] | None = None) -> None:  # pragma: no cover
        _die_with_master(self.master_pid)
        super().target(sockets)

    @property
    def server(self) -> uvicorn.Server:
        if self._server is None:
            self._server = BoundedServer(config=self.config)
        return self._server


class Supervisor:
    """Bind once, run ``config.workers`` worker processes, replace those that die.

    In place of ``uvicorn.supervisors.Multiprocess`` (which instantiates its own process
    class, so its workers cannot be told to die with it): the same worker class, health
    check (a ping over a pipe, ``timeout_worker_healthcheck``) and stop on a worker's
    startup failure (exit status 3: a broken app would fail the same way every time).
    SIGTERM or SIGINT stops it: the workers get SIGTERM, and any still alive after
    ``timeout_graceful_shutdown`` + :data:`HARD_EXIT_MARGIN_S` s are killed. Not
    supported: uvicorn's SIGHUP (restart) and SIGTTIN/SIGTTOU (resize); restart instead.

    Workers are spawned from the main thread only: ``PR_SET_PDEATHSIG`` fires when the
    *thread* that created the child ends.
    """

    def __init__(self, config: uvicorn.Config, sockets: list[socket.socket]) -> None:
        self.config = config
        self.sockets = sockets
        self.workers: list[_Worker] = []
        self.should_exit = threading.Event()

    def _spawn(self) -> _Worker:
        worker = _Worker(self.config, self.sockets)
        worker.start()
        return worker

    def _on_signal(self, sig: int, frame: FrameType | None) -> None:
        self.should_exit.set()

    def run(self) -> int:
        """Serve until SIGTERM/SIGINT; the exit status (3 if a worker failed to start)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        logger.info("Started parent process [%d]", os.getpid())
        status = 0
        self.workers = [self._spawn() for _ in range(self.config.workers)]
        while not self.should_exit.wait(0.5):
            for i, worker in enumerate(self.workers):
                if self.should_exit.is_set():
                    break
                if worker.is_alive(timeout=self.config.timeout_worker_healthcheck):
                    continue
                worker.kill()  # dead, or hung: not answering its pipe
                worker.join()
                if worker.exitcode == STARTUP_FAILURE:
                    logger.error("Child process [%s] failed to start, stopping.", worker.pid)
                    status = STARTUP_FAILURE
                    self.should_exit.set()
                    break
                logger.info("Child process [%s] died (status %s)", worker.pid, worker.exitcode)
                self.workers[i] = self._spawn()
        self._stop_workers()
        logger.info("Stopping parent process [%d]", os.getpid())
        return status

    def _stop_workers(self) -> None:
        for worker in self.workers:
            worker.terminate()
        deadline = (
            time.monotonic() + (self.config.timeout_graceful_shutdown or 0) + HARD_EXIT_MARGIN_S
        )
        for worker in self.workers:
            worker.process.join(max(0.0, deadline - time.monotonic()))
            if worker.process.is_alive():
                logger.error("Child process [%s] still running; killing it", worker.pid)
                worker.kill()
                worker.process.join()


# -- entry point -----------------------------------------------------------------------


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
        http=ReadTimeoutH11Protocol,
        limit_concurrency=settings.max_concurrency,
        timeout_keep_alive=int(max(1, round(settings.keep_alive_timeout))),
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )


def serve(settings: Settings) -> int:
    """Serve until told to stop; the process exit status."""
    config = build_config(settings)
    if config.workers > 1:
        sock = config.bind_socket()
        try:
            return Supervisor(config, [sock]).run()
        finally:
            sock.close()
    server = BoundedServer(config)
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    return 0 if server.started else STARTUP_FAILURE
