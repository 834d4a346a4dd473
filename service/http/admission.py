"""Admission control: planning runs in a bounded pool, never in the request threads.

``POST /plan`` hands its work to :class:`Admission`, whose pool has
``planning_workers`` threads (default: the CPU count). When every slot is taken the
request is refused at once (503 ``busy`` with ``Retry-After``): there is no queue to
grow. The threads that serve ``GET`` routes (anyio's pool) and the event loop that
serves ``/healthz`` are never used for planning, so they answer at full planner load.

Every job carries a :class:`planner.Deadline` of ``request_timeout`` s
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

import orjson
from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from planner import CancelledError, Deadline, DeadlineExceededError
from service.contract.errors import RETRY_AFTER_S, ServiceError, error_body
from service.settings import Settings

__all__ = ["DISCONNECT_POLL_S", "Admission", "AdmissionSlot", "PlanningGate"]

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

    @property
    def full(self) -> bool:
        """Every worker is busy (a new job would be refused)."""
        return self.busy >= self.workers

    def busy_error(self) -> ServiceError:
        """The 503 ``busy`` refusal."""
        return ServiceError(
            503,
            "busy",
            f"all {self.workers} planning workers are busy; retry in {RETRY_AFTER_S} s",
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )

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
            raise self.busy_error()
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


class PlanningGate:
    """ASGI layer: ``POST /plan`` gets 503 ``busy`` before its body is read or parsed
    when every planning worker is busy, so a flood of refused plans costs the event loop
    almost nothing (a refusal here costs no JSON parsing, no validation, no hashing).

    The route refuses again if the pool filled in between; a plan already computed is
    not served from the store while the pool is full (its id is only known after
    parsing).
    """

    def __init__(self, app: ASGIApp, admission: Callable[[], Admission]) -> None:
        self.app = app
        self.admission = admission

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] == "http"
            and scope.get("method") == "POST"
            and scope.get("path") == "/plan"
            and self.admission().full
        ):
            refusal = self.admission().busy_error()
            body = orjson.dumps(error_body(refusal.code, refusal.detail, refusal.argument))
            headers = [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"cache-control", b"no-store"),
                *((k.lower().encode(), v.encode()) for k, v in refusal.headers.items()),
            ]
            await send({"type": "http.response.start", "status": 503, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        await self.app(scope, receive, send)


class AdmissionSlot:
    """An app's :class:`Admission`, built from its settings at first use and replaced
    after a shutdown (an app served again gets a fresh pool)."""

    def __init__(self, settings: Callable[[], Settings]) -> None:
        self._settings = settings
        self._lock = threading.Lock()
        self._admission: Admission | None = None

    def get(self) -> Admission:
        """The pool, built if needed."""
        with self._lock:
            if self._admission is None:
                s = self._settings()
                self._admission = Admission(
                    s.planning_workers, timeout=s.request_timeout, timeout_memory=s.timeout_memory
                )
            return self._admission

    def shutdown(self) -> None:
        """Cancel the running plans and drop the pool."""
        with self._lock:
            admission, self._admission = self._admission, None
        if admission is not None:
            admission.shutdown()
