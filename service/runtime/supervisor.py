"""Several worker processes: bound once, each dying with its master, replaced when they die.

Used by ``serve`` when ``workers > 1``, in place of uvicorn's ``Multiprocess``, whose
workers outlive a SIGKILLed master; see docs/runtime.md.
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

__all__ = ["WATCHDOG_PERIOD_S", "Supervisor"]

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
            self._server = shutdown.BoundedServer(config=self.config)
        return self._server


class Supervisor:
    """Bind once, run ``config.workers`` worker processes, replace those that die.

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
        # The margin is read from its module, so one setting of it governs every process.
        margin = shutdown.HARD_EXIT_MARGIN_S
        deadline = time.monotonic() + (self.config.timeout_graceful_shutdown or 0) + margin
        for worker in self.workers:
            worker.process.join(max(0.0, deadline - time.monotonic()))
            if worker.process.is_alive():
                logger.error("Child process [%s] still running; killing it", worker.pid)
                worker.kill()
                worker.process.join()
