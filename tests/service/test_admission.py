"""The planning pool's queue: who waits, who is refused, in which order jobs run, and
what a client that leaves or a deadline that passes does (service.http.admission)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from planner import CancelledError, Deadline, DeadlineExceededError
from service.contract import ServiceError
from service.http.admission import DISCONNECT_POLL_S, Admission


class _Client:
    """What Admission.run reads of a request: whether its client went away."""

    def __init__(self) -> None:
        self.gone = False

    async def is_disconnected(self) -> bool:
        return self.gone


def _blocking(release: threading.Event, ran: list[str], name: str) -> Callable[[Deadline], str]:
    def work(deadline: Deadline) -> str:
        ran.append(name)
        while not release.wait(0.01):
            deadline.check("the test job")
        return name

    return work


def _quick(ran: list[str], name: str) -> Callable[[Deadline], str]:
    def work(deadline: Deadline) -> str:
        ran.append(name)
        return name

    return work


async def _until(condition: Callable[[], bool], timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, "condition not reached"
        await asyncio.sleep(0.005)


def _admission(**kw: Any) -> Admission:
    options: dict[str, Any] = {"timeout": 30.0, "timeout_memory": 60.0, "max_queue": 16}
    return Admission(1, **(options | kw))


def test_jobs_of_equal_cost_run_first_come_first_served() -> None:
    async def main() -> list[str]:
        admission = _admission()
        release, ran = threading.Event(), []
        first = asyncio.create_task(admission.run("a", _blocking(release, ran, "a")))
        await _until(lambda: ran == ["a"])
        queued = []
        for k, name in enumerate("bcd"):
            queued.append(asyncio.create_task(admission.run(name, _quick(ran, name), cost=0.1)))
            await _until(lambda n=k + 1: admission.load().queued == n)
        assert admission.load().running == 1
        release.set()
        assert await first == "a"
        assert [await q for q in queued] == ["b", "c", "d"]
        assert admission.load().running == 0 and admission.load().queued == 0
        return ran

    assert asyncio.run(main()) == ["a", "b", "c", "d"]


def test_a_cheap_job_overtakes_an_expensive_one_but_not_for_ever() -> None:
    """Earliest finish first: arrival + estimated cost. A cheap job arriving after an
    expensive one goes first; one arriving after the expensive one's key does not."""

    async def main() -> list[str]:
        admission = _admission()
        release, ran = threading.Event(), []
        first = asyncio.create_task(admission.run("a", _blocking(release, ran, "a")))
        await _until(lambda: ran == ["a"])
        heavy = asyncio.create_task(admission.run("heavy", _quick(ran, "heavy"), cost=0.3))
        await _until(lambda: admission.load().queued == 1)
        cheap = asyncio.create_task(admission.run("cheap", _quick(ran, "cheap"), cost=0.01))
        await _until(lambda: admission.load().queued == 2)
        await asyncio.sleep(0.4)  # past the heavy job's key: a later cheap job comes after
        late = asyncio.create_task(admission.run("late", _quick(ran, "late"), cost=0.01))
        await _until(lambda: admission.load().queued == 3)
        release.set()
        await asyncio.gather(first, heavy, cheap, late)
        return ran

    assert asyncio.run(main()) == ["a", "cheap", "heavy", "late"]


def test_a_job_that_cannot_finish_in_time_is_refused_with_an_honest_retry_after() -> None:
    """Before any job has finished, a job's expected work is its estimated cost."""

    async def main() -> None:
        admission = _admission(timeout=2.0)
        release, ran = threading.Event(), []
        running = asyncio.create_task(admission.run("a", _blocking(release, ran, "a"), cost=0.5))
        await _until(lambda: ran == ["a"])
        waiting = [
            asyncio.create_task(admission.run(n, _quick(ran, n), cost=0.5)) for n in "bc"
        ]
        await _until(lambda: admission.load().queued == 2)
        with pytest.raises(ServiceError) as refused:  # 0.5 + 2 x 0.5 s ahead + 1 s > 2 s
            await admission.run("d", _quick(ran, "d"), cost=1.0)
        error = refused.value
        assert (error.status, error.code) == (503, "busy")
        assert "deadline of 2 s" in error.detail and "measured rate" in error.detail
        # when the work queued now is done: what is left of a's 0.5 s, b's and c's
        assert error.headers["Retry-After"] == "2"
        assert admission.load().refused_last_minute == 1
        # a cheap one still fits: it goes before b and c (earliest finish), after a
        cheap = asyncio.create_task(admission.run("e", _quick(ran, "e"), cost=0.1))
        await _until(lambda: admission.load().queued == 3)
        # a job costlier than the deadline waits for no one: it can run on a free slot
        with pytest.raises(ServiceError) as too_long:
            await admission.run("f", _quick(ran, "f"), cost=2.5)
        assert too_long.value.headers["Retry-After"] == "2"  # 0.5 + 0.5 + 0.5 + 0.1 s
        assert admission.load().refused_last_minute == 2
        release.set()
        await asyncio.gather(running, *waiting, cheap)
        assert ran == ["a", "e", "b", "c"]

    asyncio.run(main())


def test_the_measured_work_ratio_corrects_the_estimates() -> None:
    """Jobs that take a tenth of their estimated cost: the pool learns it, and admits a
    queue that the estimates alone would have refused."""

    async def main() -> None:
        admission = _admission(timeout=1.0)

        def tenth(deadline: Deadline) -> None:
            time.sleep(0.02)

        for k in range(20):  # estimated 0.2 s each, taking 0.02 s
            await admission.run(str(k), tenth, cost=0.2)
        assert 0.08 < admission._ratio < 0.2
        release, ran = threading.Event(), []
        running = asyncio.create_task(admission.run("a", _blocking(release, ran, "a"), cost=0.2))
        await _until(lambda: ran == ["a"])
        queued = [
            asyncio.create_task(admission.run(f"q{k}", _quick(ran, f"q{k}"), cost=0.2))
            for k in range(10)  # 10 x 0.2 s = 2 s by the estimates, > the 1 s deadline
        ]
        await _until(lambda: admission.load().queued == 10)
        release.set()
        await asyncio.gather(running, *queued)

    asyncio.run(main())


def test_the_queue_is_bounded() -> None:
    async def main() -> None:
        admission = _admission(max_queue=2)
        release, ran = threading.Event(), []
        running = asyncio.create_task(admission.run("a", _blocking(release, ran, "a")))
        await _until(lambda: ran == ["a"])
        waiting = [asyncio.create_task(admission.run(n, _quick(ran, n))) for n in "bc"]
        await _until(lambda: admission.load().queued == 2)
        with pytest.raises(ServiceError, match=r"queue is full \(2 of 2 waiting\)"):
            await admission.run("d", _quick(ran, "d"))
        release.set()
        await asyncio.gather(running, *waiting)

    asyncio.run(main())


def test_no_queue_refuses_at_once() -> None:
    async def main() -> None:
        admission = _admission(max_queue=0)
        release, ran = threading.Event(), []
        running = asyncio.create_task(admission.run("a", _blocking(release, ran, "a")))
        await _until(lambda: ran == ["a"])
        t0 = time.monotonic()
        with pytest.raises(ServiceError, match="busy"):
            await admission.run("b", _quick(ran, "b"))
        assert time.monotonic() - t0 < 0.1
        release.set()
        await running

    asyncio.run(main())


def test_a_client_that_leaves_the_queue_frees_its_place_at_once() -> None:
    async def main() -> None:
        admission = _admission()
        release, ran = threading.Event(), []
        running = asyncio.create_task(admission.run("a", _blocking(release, ran, "a")))
        await _until(lambda: ran == ["a"])
        client = _Client()
        leaving = asyncio.create_task(admission.run("b", _quick(ran, "b"), client))  # type: ignore[arg-type]
        staying = asyncio.create_task(admission.run("c", _quick(ran, "c")))
        await _until(lambda: admission.load().queued == 2)
        client.gone = True
        t0 = time.monotonic()
        with pytest.raises(CancelledError):
            await leaving
        assert time.monotonic() - t0 < 2 * DISCONNECT_POLL_S + 0.1
        assert admission.load().queued == 1
        release.set()
        assert await staying == "c"
        await running
        assert ran == ["a", "c"], "the job of the client that left never ran"
        assert admission.load().running == 0

    asyncio.run(main())


def test_time_in_the_queue_counts_against_the_deadline() -> None:
    async def main() -> None:
        admission = _admission(timeout=0.5)
        release, ran = threading.Event(), []

        def stubborn(deadline: Deadline) -> str:  # holds its slot past its deadline
            ran.append("a")
            release.wait(10)
            return "a"

        running = asyncio.create_task(admission.run("a", stubborn))
        await _until(lambda: ran == ["a"])
        waiting = asyncio.create_task(admission.run("b", _quick(ran, "b")))
        t0 = time.monotonic()
        with pytest.raises(DeadlineExceededError, match="waiting for a planning worker"):
            await waiting
        assert 0.5 <= time.monotonic() - t0 < 0.5 + 2 * DISCONNECT_POLL_S
        assert admission.load().queued == 0
        release.set()
        assert await running == "a"
        assert ran == ["a"] and admission.load().running == 0

    asyncio.run(main())


def test_a_slot_is_released_only_when_its_job_has_stopped() -> None:
    """The client of a running job leaves: the job is cancelled, and the next one starts
    only once it has stopped at its next check."""

    async def main() -> None:
        admission = _admission()
        stopped = threading.Event()
        ran: list[str] = []

        def slow(deadline: Deadline) -> str:
            ran.append("a")
            try:
                while True:
                    time.sleep(0.05)
                    deadline.check("the slow job")
            finally:
                stopped.set()

        client = _Client()
        running = asyncio.create_task(admission.run("a", slow, client))  # type: ignore[arg-type]
        await _until(lambda: ran == ["a"])
        after = asyncio.create_task(admission.run("b", _quick(ran, "b")))
        await _until(lambda: admission.load().queued == 1)
        client.gone = True
        with pytest.raises(CancelledError):
            await running
        assert await after == "b"
        assert stopped.is_set() and ran == ["a", "b"]

    asyncio.run(main())


def test_the_service_time_is_measured() -> None:
    async def main() -> float:
        admission = _admission()
        for k in range(20):

            def work(deadline: Deadline) -> None:
                time.sleep(0.01)

            await admission.run(str(k), work)
        return admission.load().service_time

    assert 0.009 < asyncio.run(main()) < 0.05
