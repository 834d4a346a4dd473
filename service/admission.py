"""Admission control: planning runs in a bounded pool, never in the request threads.

``POST /plan`` hands its work to :class:`Admission`, whose pool has
``planning_workers`` threads (default: the CPU count). When every slot is taken the
request is refused at once (503 ``busy`` with ``Retry-After``): there is no queue to
grow. The threads that serve ``GET`` routes (anyio's pool) and the event loop that
serves ``/healthz`` are never used for planning, so they answer at full planner load.

Every job carries a :class:`planner.core.deadline.Deadline` of ``request_timeout`` s
and a cancel flag, set when the client disconnects or the server shuts down; the
planner checks both between steps. A plan id whose work timed out is remembered for
``timeout_memory`` s and refused at once when asked again.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from starlette.requests import Request

from planner.core.deadline import Deadline
from planner.errors import CancelledError, DeadlineExceededError
from service.errors import RETRY_AFTER_S, ServiceError

__all__ = ["DISCONNECT_POLL_S", "Admission"]

Result = TypeVar("Result")

DISCONNECT_POLL_S = 0.25
"""s between two looks at whether the client of a running plan is still there."""
TIMED_OUT_CAPACITY = 4096
"""Timed-out plan ids remembered at most (the oldest are forgotten first)."""


class Admission:
    """The bounded planning pool of one process, and its memory of timed-out plans.

    Parameters
    ----------
    workers : int or None
        Plans computed at once (None: ``os.cpu_count()``).
    timeout : float
        s each job may take (its deadline).
    timeout_memory : float
        s a timed-out plan id is refused at once.
    """

    def __init__(self, workers: int | None, *, timeout: float, timeout_memory: float) -> None:
        self.workers = workers or os.cpu_count() or 1
        self.timeout = timeout
        self.timeout_memory = timeout_memory
        self._slots = threading.BoundedSemaphore(self.workers)
        self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="holoplan-plan")
        self._lock = threading.Lock()
        self._timed_out: OrderedDict[str, float] = OrderedDict()
        self._running: set[threading.Event] = set()

    @property
    def busy(self) -> int:
        """Jobs running now."""
        with self._lock:
            return len(self._running)

    def refuse_if_timed_out(self, pid: str) -> None:
        """503 ``plan_timeout`` at once if ``pid`` timed out within ``timeout_memory`` s."""
        now = time.monotonic()
        with self._lock:
            until = self._timed_out.get(pid)
            if until is not None and until <= now:
                del self._timed_out[pid]
                until = None
        if until is not None:
            raise ServiceError(
                503,
                "plan_timeout",
                f"this request ran out of its {self.timeout:g} s deadline "
                f"{self.timeout_memory - (until - now):.0f} s ago and is refused for "
                f"{until - now:.0f} s more; make it cheaper (fewer samples, obstacles or "
                "candidates) rather than repeat it",
                headers={"Retry-After": str(max(1, round(until - now)))},
            )

    def _remember(self, pid: str) -> None:
        with self._lock:
            self._timed_out[pid] = time.monotonic() + self.timeout_memory
            self._timed_out.move_to_end(pid)
            while len(self._timed_out) > TIMED_OUT_CAPACITY:
                self._timed_out.popitem(last=False)

    async def run(
        self,
        pid: str,
        work: Callable[[Deadline], Result],
        client: Request | None = None,
    ) -> Result:
        """Run ``work(deadline)`` in the pool; 503 ``busy`` at once when it is full.

        While it runs, the client is watched every :data:`DISCONNECT_POLL_S` s: when it
        has gone, the job is cancelled (the planner stops at its next check). The slot
        is released when the job has really stopped, never before.
        """
        if not self._slots.acquire(blocking=False):
            raise ServiceError(
                503,
                "busy",
                f"all {self.workers} planning workers are busy; retry in {RETRY_AFTER_S} s",
                headers={"Retry-After": str(RETRY_AFTER_S)},
            )
        cancel = threading.Event()
        deadline = Deadline(self.timeout, cancel=cancel)
        with self._lock:
            self._running.add(cancel)

        def job() -> Result:
            try:
                return work(deadline)
            finally:
                with self._lock:
                    self._running.discard(cancel)
                self._slots.release()

        try:
            future = asyncio.wrap_future(self._pool.submit(job))
        except RuntimeError:  # the pool is shut down: the server is stopping
            with self._lock:
                self._running.discard(cancel)
            self._slots.release()
            raise ServiceError(
                503, "busy", "the server is shutting down", headers={"Retry-After": "1"}
            ) from None
        while True:
            done, _ = await asyncio.wait({future}, timeout=DISCONNECT_POLL_S)
            if done:
                break
            if client is not None and not cancel.is_set() and await client.is_disconnected():
                cancel.set()
        try:
            return future.result()
        except CancelledError:
            raise
        except DeadlineExceededError:
            self._remember(pid)
            raise

    def shutdown(self) -> None:
        """Cancel every running job and stop taking new ones (the threads end soon)."""
        with self._lock:
            for cancel in self._running:
                cancel.set()
        self._pool.shutdown(wait=False, cancel_futures=True)
