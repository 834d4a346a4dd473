"""The store's circuit breaker (service/store/breaker.py).

Against a scripted fake store (what opens it, what does not, half-open, threads), then a
real redis-server stopped with SIGSTOP: the first call fails after about the socket
timeout, the next ones at once, and after SIGCONT and the cool-down the store is used
again, nothing lost; and through the in-process app, a POST answered 200 with
``log_url`` null at once during the stall.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from service.store import (
    Breaker,
    CorruptPlanError,
    InvalidPlanIdError,
    StoreAccountingError,
    StoreFullError,
    StoreUnavailableError,
    breaker,
    open_store,
)
from service.store.interface import Health
from service.store.redis_store import SOCKET_TIMEOUT_S, RedisPlanStore
from tests.service.conftest import CHAINED, make_client
from tests.service.test_redis_store import (
    BIG,
    LOG,
    RedisServer,
    log_of,
    needs_redis,
    plan_id,
    plan_keys,
    put_plan,
    redis_server,
    request_of,
    response_of,
)

COOL = 0.2
"""Cool-down of the breakers of the fake-store tests, s."""

PID = plan_id("breaker")


class FakeReader:
    """A reader whose reads do what the fake store is told to."""

    def __init__(self, store: FakeStore) -> None:
        self.store = store
        self.closed = False

    @property
    def size(self) -> int:
        return 3

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        return self.store.act("read", b"abc"[offset : None if length is None else offset + length])

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> FakeReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FakeStore:
    """A store whose every call records itself and then raises ``fail`` if set (a
    callable may be set to block), else answers ``result``."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.fail: BaseException | None = None
        self.result: Any = None
        self.before: Callable[[], None] | None = None
        self.lock = threading.Lock()

    def act(self, name: str, result: Any = None) -> Any:
        with self.lock:
            self.calls.append(name)
        if self.before is not None:
            self.before()
        if self.fail is not None:
            raise self.fail
        return self.result if result is None else result

    def put(self, plan_id: str, request_json: bytes, response_json: bytes) -> None:
        self.act("put")

    def get_request(self, plan_id: str) -> bytes | None:
        return self.act("get_request")  # type: ignore[no-any-return]

    def get_response(self, plan_id: str) -> bytes | None:
        return self.act("get_response")  # type: ignore[no-any-return]

    def open_response(self, plan_id: str) -> FakeReader | None:
        self.act("open_response")
        return FakeReader(self)

    def delete(self, plan_id: str) -> bool:
        return bool(self.act("delete"))

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        return bool(self.act("put_artefact"))

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        return self.act("get_artefact")  # type: ignore[no-any-return]

    def open_artefact(self, plan_id: str, name: str) -> FakeReader | None:
        self.act("open_artefact")
        return FakeReader(self)

    def stats(self) -> dict[str, int]:
        self.act("stats")
        return {"plans": 0, "bytes": 0}

    def health(self) -> Health:
        self.act("health")
        return (True, None, None)


@pytest.fixture
def fake() -> FakeStore:
    return FakeStore()


@pytest.fixture
def guarded(fake: FakeStore) -> Breaker:
    return Breaker(fake, cooldown_s=COOL)  # type: ignore[arg-type]


def every_call(b: Breaker) -> list[Callable[[], object]]:
    """One call of each method of the Store protocol that touches the store."""
    return [
        lambda: b.put(PID, b"{}", b"{}"),
        lambda: b.get_request(PID),
        lambda: b.get_response(PID),
        lambda: b.open_response(PID),
        lambda: b.delete(PID),
        lambda: b.put_artefact(PID, LOG, b"x"),
        lambda: b.get_artefact(PID, LOG),
        lambda: b.open_artefact(PID, LOG),
        b.stats,
    ]


def trip(fake: FakeStore, b: Breaker) -> None:
    """Open ``b`` with one unreachable failure of ``fake``."""
    fake.fail = StoreUnavailableError("Timeout reading from socket")
    with pytest.raises(StoreUnavailableError):
        b.get_response(PID)
    fake.fail = None
    assert b.state == "open"


@pytest.mark.parametrize(
    "failure",
    [
        None,  # not stored: None / False
        StoreFullError("Redis refused the write: OOM"),
        StoreAccountingError("the running total is garbage"),
        StoreUnavailableError("the artefacts kept changing", unreachable=False),
        CorruptPlanError(PID, "its response does not match"),
        InvalidPlanIdError("nope"),
        ValueError("artefact name must be one of ..."),
    ],
)
def test_what_is_not_a_stall_does_not_open_it(
    fake: FakeStore, guarded: Breaker, failure: BaseException | None
) -> None:
    fake.fail = failure
    for _ in range(3):
        for call in every_call(guarded):
            if failure is None:
                call()
            else:
                with pytest.raises(type(failure)):
                    call()
    assert guarded.state == "closed"
    assert len(fake.calls) == 3 * len(every_call(guarded))  # every one reached the store
    fake.fail = None
    assert guarded.health() == (True, None, None)


def test_a_healthy_store_is_used_unchanged(fake: FakeStore, guarded: Breaker) -> None:
    fake.result = b"stored"
    assert guarded.get_response(PID) == b"stored"
    assert guarded.get_artefact(PID, LOG) == b"stored"
    assert guarded.delete(PID) is True and guarded.put_artefact(PID, LOG, b"x") is True
    assert guarded.stats() == {"plans": 0, "bytes": 0}
    assert guarded.inner is fake
    with guarded.open_artefact(PID, LOG) as reader:  # type: ignore[union-attr]
        assert reader.size == 3 and reader.read(1, 1) == b"b" and reader.read() == b"abc"
    assert reader._reader.closed  # type: ignore[attr-defined]


def test_an_unreachable_store_opens_it_and_calls_fail_at_once(
    fake: FakeStore, guarded: Breaker
) -> None:
    trip(fake, guarded)
    fake.calls.clear()
    t0 = time.monotonic()
    for _ in range(50):
        for call in every_call(guarded):
            with pytest.raises(StoreUnavailableError, match="fail at once"):
                call()
    assert time.monotonic() - t0 < COOL
    assert fake.calls == []  # the store was not touched
    ok, code, detail = guarded.health()
    assert (ok, code) == (False, "store_unavailable") and "Timeout" in str(detail)
    assert fake.calls == []  # nor probed for /healthz


def test_after_the_cooldown_one_call_closes_it(fake: FakeStore, guarded: Breaker) -> None:
    trip(fake, guarded)
    time.sleep(COOL + 0.05)
    assert guarded.state == "half-open"
    fake.result = b"back"
    assert guarded.get_response(PID) == b"back"
    assert guarded.state == "closed"
    for call in every_call(guarded):
        call()
    assert guarded.health() == (True, None, None)


def test_not_stored_closes_it_too(fake: FakeStore, guarded: Breaker) -> None:
    trip(fake, guarded)
    time.sleep(COOL + 0.05)
    assert guarded.get_response(PID) is None  # an answer: the store is back
    assert guarded.state == "closed"


def test_a_failed_half_open_call_opens_it_again(fake: FakeStore, guarded: Breaker) -> None:
    trip(fake, guarded)
    time.sleep(COOL + 0.05)
    fake.fail = StoreUnavailableError("Connection refused")
    with pytest.raises(StoreUnavailableError, match="Connection refused"):
        guarded.put(PID, b"{}", b"{}")
    assert guarded.state == "open"
    fake.fail = None
    with pytest.raises(StoreUnavailableError, match="fail at once"):
        guarded.put(PID, b"{}", b"{}")


def test_a_half_open_call_refused_before_the_store_keeps_it_half_open(
    fake: FakeStore, guarded: Breaker
) -> None:
    trip(fake, guarded)
    time.sleep(COOL + 0.05)
    fake.fail = InvalidPlanIdError("bad")
    with pytest.raises(InvalidPlanIdError):
        guarded.get_response("bad")
    assert guarded.state == "half-open"  # no verdict: the next call tries the store
    fake.fail = None
    guarded.get_response(PID)
    assert guarded.state == "closed"


def test_reads_of_an_open_reader_go_through_it(fake: FakeStore, guarded: Breaker) -> None:
    reader = guarded.open_response(PID)
    assert reader is not None
    fake.fail = StoreUnavailableError("Timeout reading from socket")
    with pytest.raises(StoreUnavailableError, match="Timeout"):
        reader.read(0, 1)
    assert guarded.state == "open"
    fake.fail = None
    fake.calls.clear()
    with pytest.raises(StoreUnavailableError, match="fail at once"):
        reader.read(0, 1)
    assert fake.calls == []


def test_only_one_call_tries_the_store_while_half_open(fake: FakeStore, guarded: Breaker) -> None:
    trip(fake, guarded)
    time.sleep(COOL + 0.05)
    fake.calls.clear()
    release = threading.Event()
    entered = threading.Event()

    def stalled() -> None:
        entered.set()
        release.wait(5)

    fake.before = stalled
    fake.result = b"back"
    outcomes: list[object] = []

    def call() -> None:
        try:
            outcomes.append(guarded.get_response(PID))
        except StoreUnavailableError as exc:
            outcomes.append(exc)

    probe = threading.Thread(target=call)
    probe.start()
    assert entered.wait(5)
    others = [threading.Thread(target=call) for _ in range(16)]
    t0 = time.monotonic()
    for t in others:
        t.start()
    for t in others:
        t.join(5)
    assert time.monotonic() - t0 < 1.0  # none waited for the stalled call
    assert len(outcomes) == 16 and all(isinstance(o, StoreUnavailableError) for o in outcomes)
    assert guarded.health()[1] == "store_unavailable"
    release.set()
    probe.join(5)
    assert outcomes[-1] == b"back" and fake.calls == ["get_response"]
    assert guarded.state == "closed"


def test_threads_hammering_it_through_a_stall_keep_it_consistent(fake: FakeStore) -> None:
    guarded = Breaker(fake, cooldown_s=0.02)  # type: ignore[arg-type]
    stop = threading.Event()
    errors: list[BaseException] = []

    def work() -> None:
        while not stop.is_set():
            try:
                guarded.get_response(PID)
            except StoreUnavailableError:
                pass
            except BaseException as exc:  # pragma: no cover - reported below
                errors.append(exc)

    fake.fail = StoreUnavailableError("Timeout reading from socket")
    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    time.sleep(0.3)
    stalled_calls = len(fake.calls)
    fake.fail = None
    time.sleep(0.2)
    stop.set()
    for t in threads:
        t.join(5)
    assert not errors
    assert guarded.state == "closed"
    # While unreachable, the store saw about one call per cool-down (and the first of
    # each thread), not one per attempt.
    assert stalled_calls < 0.3 / 0.02 * 2 + 8


def test_open_store_puts_redis_behind_a_breaker_and_not_the_file_store(tmp_path: Path) -> None:
    shared = open_store("redis://127.0.0.1:1/0", store_path=tmp_path, max_bytes=BIG)
    assert isinstance(shared, Breaker) and isinstance(shared.inner, RedisPlanStore)
    assert not isinstance(open_store(None, store_path=tmp_path, max_bytes=BIG), Breaker)
    with pytest.raises(ValueError, match="cooldown_s"):
        Breaker(shared.inner, cooldown_s=-1)


# -- a real Redis, stopped with SIGSTOP ------------------------------------------------


@pytest.fixture
def stoppable(tmp_path: Path) -> Iterator[RedisServer]:
    """A redis-server of this test alone (it is stopped), resumed and stopped after."""
    with redis_server(tmp_path / "redis") as server:
        try:
            yield server
        finally:
            assert server.proc is not None
            os.kill(server.proc.pid, signal.SIGCONT)


def timed(call: Callable[[], object]) -> tuple[float, BaseException | None]:
    """Seconds ``call`` took, and what it raised."""
    t0 = time.monotonic()
    try:
        call()
    except BaseException as exc:
        return time.monotonic() - t0, exc
    return time.monotonic() - t0, None


@needs_redis
def test_a_stalled_redis_fails_one_call_after_its_timeout_then_at_once(
    stoppable: RedisServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(breaker, "COOLDOWN_S", 1.0)
    store = open_store(stoppable.url, store_path=tmp_path, max_bytes=BIG)
    assert isinstance(store, Breaker)
    kept = plan_id("kept")
    put_plan(store.inner, kept)  # type: ignore[arg-type]
    r = stoppable.client()
    before = plan_keys(r)
    assert stoppable.proc is not None
    os.kill(stoppable.proc.pid, signal.SIGSTOP)
    stopped = time.monotonic()
    first, exc = timed(lambda: store.get_response(kept))
    assert isinstance(exc, StoreUnavailableError) and "Timeout" in str(exc)
    assert SOCKET_TIMEOUT_S - 0.1 < first < SOCKET_TIMEOUT_S + 1.0, first  # one wait, no retry
    refused = plan_id("refused")
    fast = []
    for call in [
        lambda: store.get_response(kept),
        lambda: store.put(refused, request_of(refused), response_of(refused)),
        lambda: store.put_artefact(kept, "figure.png", b"png"),
        lambda: store.get_artefact(kept, LOG),
        lambda: store.delete(kept),
    ] * 4:
        took, exc = timed(call)
        assert isinstance(exc, StoreUnavailableError), exc
        fast.append(took)
    assert max(fast) < 0.05, fast
    took, _ = timed(store.health)
    assert store.health()[1] == "store_unavailable" and took < 0.05
    print(f"stalled: first failure {first:.3f} s, then at most {max(fast) * 1000:.2f} ms")
    os.kill(stoppable.proc.pid, signal.SIGCONT)
    while store.state == "open":  # the cool-down: still failing at once, Redis back or not
        with pytest.raises(StoreUnavailableError, match="fail at once"):
            store.get_response(kept)
        time.sleep(0.05)
    assert first + 1.0 - 0.1 < time.monotonic() - stopped < first + 1.0 + 0.5
    store.put(refused, request_of(refused), response_of(refused))  # the half-open call
    assert store.state == "closed"
    assert store.get_response(refused) == response_of(refused)
    assert store.get_response(kept) == response_of(kept)  # nothing lost
    assert store.get_artefact(kept, LOG) == log_of(kept)
    after = plan_keys(r)
    assert {k: v for k, v in after.items() if k in before} == before
    assert store.stats()["bytes"] == sum(after.values())
    r.close()


@needs_redis
def test_a_post_during_a_stall_is_answered_at_once_without_log_url(
    stoppable: RedisServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(breaker, "COOLDOWN_S", 30.0)
    with make_client(tmp_path / "unused", store_url=stoppable.url) as client:
        stored = client.post("/plan", json=CHAINED)
        assert stored.status_code == 200 and stored.json()["log_url"]
        assert stoppable.proc is not None
        os.kill(stoppable.proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        first = client.post("/plan", json=CHAINED | {"duration": 5.0})
        first_s = time.monotonic() - t0
        assert first.status_code == 200 and first.json()["log_url"] is None
        times = []
        for n in range(3):
            t0 = time.monotonic()
            during = client.post("/plan", json=CHAINED | {"duration": 6.0 + n})
            times.append(time.monotonic() - t0)
            assert during.status_code == 200 and during.json()["log_url"] is None
            get = client.get(f"/plans/{stored.json()['id']}")
            assert get.status_code == 503 and get.json()["code"] == "store_unavailable"
        assert client.get("/healthz").json()["store"] == "unavailable"
        print(f"POST during a stall: first {first_s:.3f} s, then {max(times):.3f} s")
        assert first_s >= SOCKET_TIMEOUT_S - 0.1  # the call that opened it waited
        assert max(times) < first_s - 1.0  # the next ones only plan
