"""Several worker processes, each with its own listening socket on the port
(``SO_REUSEPORT``: the kernel spreads new connections over them), each dying with its
master, replaced when they die.

Used by ``serve`` when ``workers > 1``, in place of uvicorn's ``Multiprocess``, whose
workers outlive a SIGKILLed master and share one socket (the first process to wake takes
every connection waiting); see docs/runtime.md.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import socket
import sys
import threading
import time
from types import FrameType

import uvicorn

from . import shutdown
from .internals import STARTUP_FAILURE, Process

__all__ = ["WATCHDOG_PERIOD_S", "Supervisor", "listener", "reserve_port"]

WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that its master is still its parent."""

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

logger = logging.getLogger("uvicorn.error")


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


def _address(config: uvicorn.Config) -> tuple[int, tuple[str, int]]:
    family = socket.AF_INET6 if config.host and ":" in config.host else socket.AF_INET
    return family, (config.host, config.port)


def listener(config: uvicorn.Config) -> socket.socket:
    """A listening socket on the configured host and port that others may share
    (``SO_REUSEPORT``): each worker has its own, and the kernel balances new
    connections over them."""
    family, address = _address(config)
    sock = socket.socket(family=family, type=socket.SOCK_STREAM, proto=socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind(address)
        sock.listen(config.backlog)
    except OSError as exc:
        sock.close()
        logger.error("cannot listen on %s:%s: %s", *address, exc)
        raise SystemExit(STARTUP_FAILURE) from exc
    return sock


def reserve_port(config: uvicorn.Config) -> socket.socket:
    """The master's hold on the port: refused if anything else listens there (a plain
    bind first: ``SO_REUSEPORT`` alone would join another server's group), then bound
    with ``SO_REUSEPORT`` without listening, so the workers can join it and nothing else
    can take the port while they come and go. Receives no connections."""
    family, address = _address(config)
    with socket.socket(family=family, type=socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as exc:
            logger.error("cannot listen on %s:%s: %s", *address, exc)
            raise SystemExit(STARTUP_FAILURE) from exc
        if address[1] == 0:  # an ephemeral port: the workers must all take this one
            address = (address[0], probe.getsockname()[1])
            config.port = address[1]
    sock = socket.socket(family=family, type=socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.bind(address)
    logger.info("Uvicorn running on http://%s:%d (Press CTRL+C to quit)", *address)
    return sock


class _Worker(Process):
    """uvicorn's worker process, which listens on its own socket, dies with its master and
    exits in bounded time."""

    def __init__(self, config: uvicorn.Config) -> None:
        self.master_pid = os.getpid()
        super().__init__(config, [])

    def target(self, sockets: list[socket.socket] | None = None) -> None:  # pragma: no cover
        _die_with_master(self.master_pid)
        super().target([listener(self.config)])

    @property
    def server(self) -> uvicorn.Server:
        if self._server is None:
            self._server = shutdown.BoundedServer(config=self.config)
        return self._server


class Supervisor:
    """Hold the port, run ``config.workers`` worker processes, replace those that die.

    In place of ``uvicorn.supervisors.Multiprocess`` (which instantiates its own process
    class, so its workers cannot be told to die with it): the same worker class, health
    check (a ping over a pipe, ``timeout_worker_healthcheck``) and stop on a worker's
    startup failure (exit status 3: a broken app would fail the same way every time).
    SIGTERM or SIGINT stops it: the workers get SIGTERM, and any still alive after
    ``timeout_graceful_shutdown`` + :data:`.shutdown.HARD_EXIT_MARGIN_S` s are killed. Not
    supported: uvicorn's SIGHUP (restart) and SIGTTIN/SIGTTOU (resize); restart instead.

    Workers are spawned from the main thread only: ``PR_SET_PDEATHSIG`` fires when the
    *thread* that created the child ends.
    """

    def __init__(self, config: uvicorn.Config) -> None:
        self.config = config
        self.workers: list[_Worker] = []
        self.should_exit = threading.Event()

    def _spawn(self) -> _Worker:
        worker = _Worker(self.config)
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
        # The margin is read from its module, so one setting of it governs every process.
        margin = shutdown.HARD_EXIT_MARGIN_S
        deadline = time.monotonic() + (self.config.timeout_graceful_shutdown or 0) + margin
        for worker in self.workers:
            worker.process.join(max(0.0, deadline - time.monotonic()))
            if worker.process.is_alive():
                logger.error("Child process [%s] still running; killing it", worker.pid)
                worker.kill()
                worker.process.join()
