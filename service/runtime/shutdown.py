"""One server process: uvicorn's server, ending within a bound of its first shutdown signal.

Every server process (the only one, or each worker) ends within
:data:`GRACEFUL_SHUTDOWN_S` + :data:`HARD_EXIT_MARGIN_S` of its SIGTERM; see docs/runtime.md.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
from types import FrameType

import uvicorn

__all__ = ["GRACEFUL_SHUTDOWN_S", "HARD_EXIT_MARGIN_S", "BoundedServer"]

GRACEFUL_SHUTDOWN_S = 10
"""Seconds requests still running at SIGTERM may take before uvicorn cancels them."""

HARD_EXIT_MARGIN_S = 5.0
"""Seconds beyond :data:`GRACEFUL_SHUTDOWN_S` after which a process still alive exits hard."""

logger = logging.getLogger("uvicorn.error")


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
