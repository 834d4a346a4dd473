"""Admission control: planning runs in a bounded pool behind a bounded queue, never in
the request threads.

``POST /plan`` (and a first figure or log) hands its work to :class:`Admission`, whose
pool has ``planning_workers`` threads. A job that finds every slot taken waits in the
queue if it can still finish in time: its expected wait plus its own expected work must
fit its deadline, and the queue must be shorter than ``max_queue``. A job's expected work
is its estimated cost (``planner.estimate_cost``, an upper figure of CPU time) times the
measured ratio of wall time to estimated cost over the jobs finished so far (1 before
any: the estimate itself); its expected wait is the expected work still ahead of it (the
rest of the running jobs', the queued jobs' before it) over the slots. Otherwise it is
refused at once, 503 ``busy`` with a Retry-After of when the work queued now will be
done. The queue is served earliest finish first: by arrival time plus estimated cost,
so jobs of equal cost are first come, first served, and a cheap one overtakes an
expensive one that arrived less than the difference of their costs before it (never
more: no job waits for ever).

Every job carries a :class:`planner.Deadline` of ``request_timeout`` s from its
request's arrival (time in the queue counts) and a cancel flag, set when the client
disconnects (a queued job then leaves the queue at once) or the server shuts down; the
planner checks both between steps. A plan id whose work timed out is remembered for
``timeout_memory`` s and refused at once when asked again. The threads that serve
``GET`` routes (anyio's pool) and the event loop that serves ``/healthz`` are never
used for planning, so they answer at full planner load. All of the queue's state lives
on the event loop's thread; the pool's threads only run jobs.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

import orjson
from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from planner import CancelledError, Deadline, DeadlineExceededError
from service.contract.errors import ErrorCode, ServiceError, error_body
from service.settings import Settings, available_cpus

__all__ = [
    "ARRIVAL",
    "DISCONNECT_POLL_S",
    "REFUSALS_WINDOW_S",
    "Admission",
    "AdmissionSlot",
    "Load",
    "PlanningGate",
]

Result = TypeVar("Result")

DISCONNECT_POLL_S = 0.25
"""s between two looks at whether the client of a queued or running job is still there."""
TIMED_OUT_CAPACITY = 4096
"""Timed-out plan ids remembered at most (the oldest are forgotten first)."""
REFUSALS_WINDOW_S = 60.0
"""s over which /healthz counts the busy refusals."""
SERVICE_TIME_PRIOR_S = 0.05
"""s: the mean service time reported before any job has finished."""
WORK_RATIO_PRIOR = 1.0
"""Wall time per second of estimated cost assumed before any job has finished: the
estimate itself (an upper figure, so the first waits are judged cautiously)."""
WORK_RATIO_RANGE = (0.01, 100.0)
"""Bounds of one job's wall time over its estimated cost, as it enters the average."""
MIN_COST_S = 1e-3
"""s: the least estimated cost a job counts with."""
ARRIVAL = "holoplan_arrival"
"""Key of ``request.state`` where :class:`PlanningGate` notes when a plan request
arrived (``time.monotonic()``): its deadline runs from there."""
AVERAGE_WEIGHT = 0.2
"""Weight of the newest job in the moving averages (service time, work ratio)."""


@dataclass(frozen=True)
class Load:
    """What the pool is doing: slots, jobs running and queued, busy refusals in the last
    :data:`REFUSALS_WINDOW_S` s, and the mean service time, s."""

    workers: int
    running: int
    queued: int
    max_queue: int
    refused_last_minute: int
    service_time: float


@dataclass(eq=False)
class _Waiting:
    """A queued job: ordered by ``key`` (arrival + estimated cost, s), then arrival."""

    key: float
    seq: int
    cost: float
    granted: asyncio.Event
    cancel: threading.Event
    gone: bool = False

    def __lt__(self, other: _Waiting) -> bool:
        return (self.key, self.seq) < (other.key, other.seq)


class Admission:
    """The bounded planning pool of one process, its queue, and its memory of timed-out
    plans. Call its methods from the event loop's thread only.

    Parameters
    ----------
    workers : int or None
        Plans computed at once (None: the CPUs available, :func:`~service.settings.available_cpus`).
    timeout : float
        s each job may take from its arrival (its deadline).
    timeout_memory : float
        s a timed-out plan id is refused at once.
    max_queue : int
        Jobs that may wait for a slot (0: none; a busy pool refuses at once).
    """

    def __init__(
        self, workers: int | None, *, timeout: float, timeout_memory: float, max_queue: int = 0
    ) -> None:
        self.workers = workers or available_cpus()
        self.timeout = timeout
        self.timeout_memory = timeout_memory
        self.max_queue = max_queue
        self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="holoplan-plan")
        self._running = 0
        self._queue: list[_Waiting] = []
        self._queued = 0
        self._order = itertools.count()
        self._service_time = SERVICE_TIME_PRIOR_S
        self._ratio = WORK_RATIO_PRIOR
        """Moving mean of a job's wall time over its estimated cost."""
        self._jobs: dict[int, tuple[float, float]] = {}
        """Running jobs: (start, estimated cost), by job number."""
        self._refusals: deque[float] = deque()
        self._lock = threading.Lock()
        self._timed_out: OrderedDict[str, float] = OrderedDict()
        self._cancels: set[threading.Event] = set()

    # -- the load ----------------------------------------------------------------------

    def load(self) -> Load:
        """The pool's state now (cheap: for /healthz)."""
        return Load(
            workers=self.workers,
            running=self._running,
            queued=self._queued,
            max_queue=self.max_queue,
            refused_last_minute=self._recent_refusals(time.monotonic()),
            service_time=self._service_time,
        )

    def _recent_refusals(self, now: float) -> int:
        while self._refusals and self._refusals[0] < now - REFUSALS_WINDOW_S:
            self._refusals.popleft()
        return len(self._refusals)

    def _work(self, cost: float) -> float:
        """s of wall time a job of estimated ``cost`` (s) is expected to take."""
        return max(cost, MIN_COST_S) * self._ratio

    def _ahead(self, key: float | None) -> float:
        """s of expected work before a job of ``key`` can start: what is left of the
        running jobs, and the queued jobs before it (all, for None), over the slots."""
        now = time.monotonic()
        work = sum(max(0.0, self._work(c) - (now - t0)) for t0, c in self._jobs.values())
        work += sum(
            self._work(w.cost) for w in self._queue if not w.gone and (key is None or w.key <= key)
        )
        return work / self.workers

    def expected_wait(self, cost: float = 0.0) -> float:
        """s a job of estimated ``cost`` (s) arriving now would wait for a slot."""
        if self._running < self.workers and not self._queued:
            return 0.0
        return self._ahead(time.monotonic() + cost)

    def refusal(self, cost: float = 0.0) -> ServiceError | None:
        """The 503 ``busy`` a job of estimated ``cost`` (s) arriving now would get, or
        None if it would run or wait."""
        if self._running < self.workers and not self._queued:
            return None
        wait = self.expected_wait(cost)
        if self._queued < self.max_queue and wait + self._work(cost) <= self.timeout:
            return None
        # By then the work queued now will have drained (and a slot freed), at the
        # measured rate: a client refused in a burst comes back to a free pool, and
        # clients refused together do not come back before the queue has room for them.
        retry = max(1, math.ceil(self._ahead(None)))
        reason = (
            f"the queue is full ({self._queued} of {self.max_queue} waiting)"
            if self._queued >= self.max_queue
            else f"its wait, about {wait:.3g} s, and its own work, about "
            f"{self._work(cost):.3g} s, exceed its deadline of {self.timeout:g} s"
        )
        return ServiceError(
            503,
            ErrorCode.busy,
            f"all {self.workers} planning workers are busy and {reason}; retry in {retry} s "
            f"(when the work queued now, {retry} s at the measured rate, is done)",
            headers={"Retry-After": str(retry), "Cache-Control": "no-store"},
        )

    def record(self, refusal: ServiceError) -> ServiceError:
        """Count a busy refusal (for :meth:`load`); returns it."""
        self._refusals.append(time.monotonic())
        return refusal

    # -- timed-out plans ------------------------------------------------------------------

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
                ErrorCode.plan_timeout,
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

    # -- running a job --------------------------------------------------------------------

    async def run(
        self,
        pid: str,
        work: Callable[[Deadline], Result],
        client: Request | None = None,
        cost: float = 0.0,
        arrival: float | None = None,
    ) -> Result:
        """Run ``work(deadline)`` in the pool, after a wait in the queue if every slot is
        taken; 503 ``busy`` at once when it cannot wait (see the module docstring).

        ``cost``: the job's estimated cost, s; ``arrival``: ``time.monotonic()`` when its
        request arrived (default now), from which its deadline runs. While it waits or
        runs, the client is
        watched every :data:`DISCONNECT_POLL_S` s: when it has gone, the job leaves the
        queue, or is cancelled (the planner stops at its next check). A slot is released
        when its job has really stopped, never before.
        """
        cancel = threading.Event()
        waited = 0.0 if arrival is None else max(0.0, time.monotonic() - arrival)
        deadline = Deadline(self.timeout - waited, cancel=cancel)
        if self._running < self.workers and not self._queued:
            self._running += 1
        else:
            refusal = self.refusal(cost + waited)
            if refusal is not None:
                raise self.record(refusal)
            await self._wait(cost, cancel, deadline, client)
        self._cancels.add(cancel)
        started = time.monotonic()
        job = next(self._order)
        self._jobs[job] = (started, cost)
        try:
            future = asyncio.wrap_future(self._pool.submit(work, deadline))
        except RuntimeError:  # the pool is shut down: the server is stopping
            self._cancels.discard(cancel)
            del self._jobs[job]
            self._release(None, cost)
            raise ServiceError(
                503, ErrorCode.busy, "the server is shutting down", headers={"Retry-After": "1"}
            ) from None

        def finished(_: object) -> None:
            self._cancels.discard(cancel)
            del self._jobs[job]
            self._release(time.monotonic() - started, cost)

        future.add_done_callback(finished)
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

    async def _wait(
        self,
        cost: float,
        cancel: threading.Event,
        deadline: Deadline,
        client: Request | None,
    ) -> None:
        """Wait in the queue until a slot is handed over; leave it when the client goes,
        the deadline passes or the server stops."""
        key = time.monotonic() + cost
        waiting = _Waiting(key, next(self._order), cost, asyncio.Event(), cancel)
        heapq.heappush(self._queue, waiting)
        self._queued += 1
        self._cancels.add(cancel)
        try:
            while not waiting.granted.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(waiting.granted.wait(), DISCONNECT_POLL_S)
                if waiting.granted.is_set():
                    break
                if client is not None and await client.is_disconnected():
                    cancel.set()
                deadline.check("waiting for a planning worker")
        except BaseException:
            if waiting.granted.is_set():
                self._release(None, cost)  # handed a slot, but leaving: pass it on
            else:
                waiting.gone = True
                self._queued -= 1
            raise
        finally:
            self._cancels.discard(cancel)

    def _release(self, seconds: float | None, cost: float) -> None:
        """A job of estimated ``cost`` (s) stopped, after ``seconds`` s of work (None: it
        never ran): hand its slot to the next one."""
        if seconds is not None:
            self._service_time += AVERAGE_WEIGHT * (seconds - self._service_time)
            low, high = WORK_RATIO_RANGE
            ratio = min(max(seconds / max(cost, MIN_COST_S), low), high)
            self._ratio += AVERAGE_WEIGHT * (ratio - self._ratio)
        while self._queue:
            waiting = heapq.heappop(self._queue)
            if not waiting.gone:
                self._queued -= 1
                waiting.granted.set()  # the slot passes to it: running stays the same
                return
        self._running -= 1

    def shutdown(self) -> None:
        """Cancel every running and queued job and stop taking new ones."""
        for cancel in list(self._cancels):
            cancel.set()
        self._pool.shutdown(wait=False, cancel_futures=True)


class PlanningGate:
    """ASGI layer: ``POST /plan`` gets 503 ``busy`` before its body is read or parsed when
    even the cheapest job could not wait (the queue is full, or its wait alone exceeds
    the deadline), so a flood of refused plans costs the event loop almost nothing (a
    refusal here costs no JSON parsing, no validation, no hashing).

    The route decides again once the request's cost is known.
    """

    def __init__(self, app: ASGIApp, admission: Callable[[], Admission]) -> None:
        self.app = app
        self.admission = admission

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        is_plan = scope.get("method") == "POST" and scope.get("path") == "/plan"
        if scope["type"] == "http" and is_plan:
            scope.setdefault("state", {})[ARRIVAL] = time.monotonic()
            admission = self.admission()
            refusal = admission.refusal()
            if refusal is not None:
                admission.record(refusal)
                body = orjson.dumps(error_body(refusal.code, refusal.detail, refusal.argument))
                headers = [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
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
                    s.planning_workers,
                    timeout=s.request_timeout,
                    timeout_memory=s.timeout_memory,
                    max_queue=s.max_queue,
                )
            return self._admission

    def shutdown(self) -> None:
        """Cancel the running and queued plans and drop the pool."""
        with self._lock:
            admission, self._admission = self._admission, None
        if admission is not None:
            admission.shutdown()
