"""Several worker processes, each with its own listening socket on the port
(``SO_REUSEPORT``: the kernel spreads new connections over them), each dying with its
master, replaced as soon as they die (SIGCHLD wakes the master); a replacement listens
only once it can serve while other workers do.

Used by ``serve`` when ``workers > 1``, in place of uvicorn's ``Multiprocess``, whose
workers outlive a SIGKILLed master and share one socket (the first process to wake takes
every connection waiting); see docs/runtime.md.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing.connection
import os
import pickle
import signal
import socket
import sys
import threading
import time
from types import FrameType

import uvicorn

from . import shutdown
from .internals import STARTUP_FAILURE, Process

__all__ = ["HEALTHCHECK_PERIOD_S", "WATCHDOG_PERIOD_S", "Supervisor", "listener", "reserve_port"]

WATCHDOG_PERIOD_S = 0.5
"""How often a worker checks that its master is still its parent."""

HEALTHCHECK_PERIOD_S = 0.5
"""How often the master pings each live worker over its pipe (a worker that does not
answer within ``timeout_worker_healthcheck`` is killed and replaced). A worker that dies
is replaced at once: its SIGCHLD wakes the master."""

READY_PING_S = 0.5
"""Seconds the master waits for a live worker not yet known to serve to answer a ping,
before it starts another: if none serves, the new one listens at once. 0.5 s, not less: a
busy worker's pong can take a few hundred ms, and a serving worker taken for a silent one
sends the replacement listening at once, with connections waiting seconds in its queue
while it warms up (seen with 0.1 s under the test suite's load)."""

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


def listener(config: uvicorn.Config, *, listen: bool = True) -> socket.socket:
    """A socket on the configured host and port that others may share
    (``SO_REUSEPORT``): each worker has its own, and the kernel balances new
    connections over those that listen.

    ``listen`` False: bound only; uvicorn's server listens on it (asyncio's
    ``create_server`` calls ``listen(backlog)``) once the app has started and the
    compiled kernels are warm. A socket listening from the start is given its share of
    new connections during the seconds its worker imports the app, and they wait there;
    until it listens, the kernel gives them to the workers that serve. A worker with no
    other serving listens at once: connections then wait for it rather than be refused.
    """
    family, address = _address(config)
    sock = socket.socket(family=family, type=socket.SOCK_STREAM, proto=socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind(address)
        if listen:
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
    """uvicorn's worker process, which listens on its own socket (at once if
    ``listen_early``, else once it serves), dies with its master and exits in bounded
    time."""

    def __init__(self, config: uvicorn.Config, *, listen_early: bool = True) -> None:
        self.master_pid = os.getpid()
        self.listen_early = listen_early
        self.started = False
        """Whether its server had started at its last answered ping (in the master)."""
        super().__init__(config, [])

    def target(self, sockets: list[socket.socket] | None = None) -> None:  # pragma: no cover
        _die_with_master(self.master_pid)
        super().target([listener(self.config, listen=self.listen_early)])

    @property
    def server(self) -> uvicorn.Server:
        if self._server is None:
            self._server = shutdown.BoundedServer(config=self.config)
        return self._server

    def answers(self, timeout: float) -> bool:
        """Whether the worker answers a ping over its pipe within ``timeout`` s (uvicorn's
        health check); False at once if it exits meanwhile (uvicorn's own waits the
        whole timeout then: the master holds the pipe's other end too, so no EOF)."""
        try:
            self.parent_conn.send(b"ping")
            ready = multiprocessing.connection.wait(
                [self.parent_conn, self.process.sentinel], timeout
            )
            if self.parent_conn not in ready:
                return False
            self.started = bool(self.parent_conn.recv())  # the pong: its server has started
            return True
        except (OSError, EOFError, pickle.UnpicklingError):
            return False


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
        self._wake = threading.Event()
        """Set by SIGCHLD (a worker died) and by SIGTERM/SIGINT."""
        self.status = 0

    def _spawn(self) -> _Worker:
        """Start a worker: listening once it serves if another worker serves (so no
        connection waits for it), else at once (connections wait rather than be refused)."""
        worker = _Worker(self.config, listen_early=not self._serving())
        worker.start()
        return worker

    def _serving(self) -> bool:
        """Whether a live worker serves (its started flag refreshed by a short ping if it
        was not set: the last ping may predate its start)."""
        for worker in self.workers:
            if not worker.process.is_alive():
                continue
            if not worker.started:
                worker.answers(READY_PING_S)
            if worker.started:
                return True
        return False

    def _on_signal(self, sig: int, frame: FrameType | None) -> None:
        self.should_exit.set()
        self._wake.set()

    def _on_child(self, sig: int, frame: FrameType | None) -> None:
        self._wake.set()  # a child ended: the loop reaps and replaces it (never here)

    def run(self) -> int:
        """Serve until SIGTERM/SIGINT; the exit status (3 if a worker failed to start)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        previous = signal.signal(signal.SIGCHLD, self._on_child)
        logger.info("Started parent process [%d]", os.getpid())
        try:
            self.workers = [self._spawn() for _ in range(self.config.workers)]
            while not self.should_exit.is_set():
                self._wake.wait(HEALTHCHECK_PERIOD_S)
                self._wake.clear()  # before looking: a death from now on wakes the next wait
                self._replace_dead()
                for i in range(len(self.workers)):  # the live ones answer their pipe
                    if self.should_exit.is_set():
                        break
                    worker = self.workers[i]
                    if worker.process.is_alive() and not worker.answers(
                        self.config.timeout_worker_healthcheck
                    ):
                        if worker.process.is_alive():  # not dead: hung
                            logger.error(
                                "Child process [%s] does not answer; killing it", worker.pid
                            )
                        self._replace(i)
                    self._replace_dead()  # another may have died during the ping
        finally:
            signal.signal(signal.SIGCHLD, previous)
        self._stop_workers()
        logger.info("Stopping parent process [%d]", os.getpid())
        return self.status

    def _replace_dead(self) -> None:
        """Replace every worker that has exited (no ping: ``is_alive`` of the process)."""
        for i, worker in enumerate(self.workers):
            if self.should_exit.is_set():
                return
            if not worker.process.is_alive():
                self._replace(i)

    def _replace(self, i: int) -> None:
        """Kill worker ``i`` (dead, or hung), reap it, and start another in its place,
        unless it failed to start (then stop: a broken app fails the same way again)."""
        worker = self.workers[i]
        worker.kill()
        worker.join()
        if worker.exitcode == STARTUP_FAILURE:
            logger.error("Child process [%s] failed to start, stopping.", worker.pid)
            self.status = STARTUP_FAILURE
            self.should_exit.set()
            return
        logger.info("Child process [%s] died (status %s)", worker.pid, worker.exitcode)
        self.workers[i] = self._spawn()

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
