"""Bodies sent in chunks (service.http.streaming): the same bytes and headers as when
each body was sent whole, nothing damaged served as whole, a figure or log refused
``busy`` before its plan is read, and a server whose memory does not grow with the
bodies its stalled readers have not read."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner import Deadline
from service.contract import ServiceError
from service.http import streaming
from service.http.dependencies import get_store
from service.http.streaming import CHUNK_BYTES, MemoryBody, StoredBody
from service.store import CorruptPlanError, PlanStore
from service.store.records import HEADER_BYTES, PlanHeader
from tests.robustness.load import run_server

from .conftest import CHAINED, make_client

API_CSP = "default-src 'none'; frame-ancestors 'none'"
FIGURE_CSP = "default-src 'none'; style-src 'unsafe-inline'; frame-ancestors 'none'"
SMALL_CHUNK = 1000
"""Chunk size the in-process tests use: the chained plan's 52 kB body is then 53 chunks."""


def _plan_headers(size: int) -> list[tuple[str, str]]:
    """GET /plans/{id}'s headers as they were when the body was sent whole (these and
    the two below: pinned from the responses of commit e97884a, before streaming)."""
    return [
        ("content-length", str(size)),
        ("content-type", "application/json"),
        ("vary", "Origin"),
        ("x-content-type-options", "nosniff"),
        ("content-security-policy", API_CSP),
    ]


def _log_headers(pid: str, length: int, content_range: str | None) -> list[tuple[str, str]]:
    ranged = [] if content_range is None else [("content-range", content_range)]
    return [
        ("accept-ranges", "bytes"),
        ("content-disposition", f'attachment; filename="holoplan-{pid[:12]}.mcap"'),
        ("etag", f'"{pid}"'),
        ("cache-control", "public, max-age=31536000, immutable"),
        *ranged,
        ("content-length", str(length)),
        ("content-type", "application/x-mcap"),
        ("vary", "Origin"),
        ("x-content-type-options", "nosniff"),
        ("content-security-policy", API_CSP),
    ]


def _figure_headers(pid: str, fmt: str, size: int) -> list[tuple[str, str]]:
    return [
        ("cache-control", "public, max-age=31536000, immutable"),
        ("etag", f'"{pid}-{fmt}"'),
        ("content-disposition", f'inline; filename="holoplan-{pid[:12]}.{fmt}"'),
        ("content-security-policy", FIGURE_CSP),
        ("content-length", str(size)),
        ("content-type", "image/png" if fmt == "png" else "image/svg+xml"),
        ("vary", "Origin"),
        ("x-content-type-options", "nosniff"),
    ]


RANGES = [
    ("bytes=0-99", lambda n: (0, 99)),
    ("bytes=0-0", lambda n: (0, 0)),
    ("bytes=-1000", lambda n: (n - 1000, n - 1)),
    ("bytes=-99999999", lambda n: (0, n - 1)),
    ("bytes=999-", lambda n: (999, n - 1)),
    ("bytes=999-1000", lambda n: (999, 1000)),  # across a chunk boundary
    ("bytes=1000-1999", lambda n: (1000, 1999)),  # one whole chunk
    ("bytes=1500-30000", lambda n: (1500, 30000)),
    ("bytes=17-99999999", lambda n: (17, n - 1)),
]


@pytest.fixture
def small_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(streaming, "CHUNK_BYTES", SMALL_CHUNK)


def test_bodies_and_headers_are_the_same_as_sent_whole(tmp_path: Path, small_chunks: None) -> None:
    """Every stored body, whole and in ranges, streamed in 1000-byte chunks: the bytes
    the store holds and the headers of the whole-body responses, exactly."""
    root = tmp_path / "store"
    with make_client(root) as client:
        posted = client.post("/plan", json=CHAINED)  # computed: sent from memory
        assert posted.headers.multi_items() == _plan_headers(len(posted.content))
        pid = posted.json()["id"]
        again = client.post("/plan", json=CHAINED)  # a repeat: streamed from the store
        assert again.content == posted.content
        assert again.headers.multi_items() == posted.headers.multi_items()

        # the first GET of the log and the figures renders them (sent from memory),
        # the second streams them from the store: the same bytes and headers
        first = {
            f: client.get(f"/plans/{pid}/{f}") for f in ("log.mcap", "figure.png", "figure.svg")
        }
        store = PlanStore(root, max_bytes=1 << 30)
        log = store.get_artefact(pid, "log.mcap")
        assert log is not None and len(log) > 20 * SMALL_CHUNK
        for name, response in first.items():
            assert response.content == store.get_artefact(pid, name)
            assert client.get(f"/plans/{pid}/{name}").content == response.content

        body = store.get_response(pid)
        got = client.get(f"/plans/{pid}")
        assert got.content == body == posted.content
        assert got.headers.multi_items() == _plan_headers(len(posted.content))
        head = client.head(f"/plans/{pid}")
        assert head.content == b"" and head.headers.multi_items() == _plan_headers(len(body))

        whole = client.get(f"/plans/{pid}/log.mcap")
        assert whole.content == log
        assert whole.headers.multi_items() == _log_headers(pid, len(log), None)
        assert client.head(f"/plans/{pid}/log.mcap").headers.multi_items() == _log_headers(
            pid, len(log), None
        )
        for header, span in RANGES:
            a, b = span(len(log))
            expected = _log_headers(pid, b - a + 1, f"bytes {a}-{b}/{len(log)}")
            r = client.get(f"/plans/{pid}/log.mcap", headers={"Range": header})
            assert r.status_code == 206, header
            assert r.content == log[a : b + 1], header
            assert r.headers.multi_items() == expected, header
            h = client.head(f"/plans/{pid}/log.mcap", headers={"Range": header})
            assert h.status_code == 206 and h.headers.multi_items() == expected
        bad = client.get(f"/plans/{pid}/log.mcap", headers={"Range": f"bytes={len(log)}-"})
        assert bad.status_code == 416 and bad.headers["content-range"] == f"bytes */{len(log)}"

        for fmt in ("png", "svg"):
            image = store.get_artefact(pid, f"figure.{fmt}")
            assert image is not None
            r = client.get(f"/plans/{pid}/figure.{fmt}")
            assert r.content == image
            assert r.headers.multi_items() == _figure_headers(pid, fmt, len(image))
            assert first[f"figure.{fmt}"].headers.multi_items() == r.headers.multi_items()
        assert first["log.mcap"].headers.multi_items() == whole.headers.multi_items()

        # a range of a log just written (sent from memory), then of the stored one
        other = client.post("/plan", json=CHAINED | {"goal": [1, 2, 3]}).json()["id"]
        fresh = client.get(f"/plans/{other}/log.mcap", headers={"Range": "bytes=999-30000"})
        stored = client.get(f"/plans/{other}/log.mcap", headers={"Range": "bytes=999-30000"})
        other_log = store.get_artefact(other, "log.mcap")
        assert other_log is not None and fresh.content == stored.content == other_log[999:30001]
        assert fresh.headers.multi_items() == stored.headers.multi_items()
        expected = _log_headers(other, 29002, f"bytes 999-30000/{len(other_log)}")
        assert stored.headers.multi_items() == expected


# -- the two bodies, as ASGI apps ------------------------------------------------------


class _Reader:
    """An ArtefactReader over bytes that records its reads (and can fail one)."""

    def __init__(self, data: bytes, events: list[Any], fail_at: int | None = None) -> None:
        self.data = data
        self.events = events
        self.fail_at = fail_at
        self.closed = False

    @property
    def size(self) -> int:
        return len(self.data)

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        self.events.append(("read", offset, length))
        if self.fail_at is not None and offset >= self.fail_at:
            raise CorruptPlanError("0" * 64, "a block does not match")
        end = len(self.data) if length is None else offset + length
        return self.data[offset:end]

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> _Reader:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def _call(app: Any, events: list[Any] | None = None) -> list[Any]:
    """Run an ASGI response; ``events`` (where its reader records) with the messages it
    sent."""
    events = [] if events is None else events

    async def receive() -> dict[str, Any]:
        await asyncio.Event().wait()  # the client never goes away
        raise AssertionError

    async def send(message: dict[str, Any]) -> None:
        events.append(message)

    async def main() -> None:
        await app({"type": "http", "method": "GET"}, receive, send)

    asyncio.run(main())
    return events


def test_a_stored_body_is_read_one_chunk_at_a_time_once_the_last_has_drained() -> None:
    data = bytes(range(256)) * 4000  # 1,024,000 bytes: 4 chunks, the last one short
    events: list[Any] = []
    reader = _Reader(data, events)
    events = _call(StoredBody(reader, plan_id="0" * 64, what="response", first=5), events)
    reads = [e for e in events if isinstance(e, tuple)]
    assert reads[0] == ("read", 5, CHUNK_BYTES - 5)  # then aligned to the chunks
    assert all(at % CHUNK_BYTES == 0 and n <= CHUNK_BYTES for _, at, n in reads[1:])
    assert events[1]["type"] == "http.response.start"  # after the first read
    assert dict(events[1]["headers"])[b"content-length"] == str(len(data) - 5).encode()
    bodies = [e for e in events if not isinstance(e, tuple) and e["type"] == "http.response.body"]
    assert b"".join(bytes(e["body"]) for e in bodies) == data[5:]
    assert [e["more_body"] for e in bodies][-1] is False
    # between two reads: the chunk read, then an empty message (held until it drained)
    for i, e in enumerate(events):
        if isinstance(e, tuple) and i > 0:
            assert events[i - 1]["body"] == b"" and events[i - 2]["body"]
    assert reader.closed


def test_a_body_in_memory_is_sent_as_slices_of_itself() -> None:
    body = os.urandom(3 * CHUNK_BYTES + 7)
    events = _call(MemoryBody(content=body, media_type="application/json"))
    assert dict(events[0]["headers"])[b"content-length"] == str(len(body)).encode()
    slices = [e["body"] for e in events[1:]]
    assert [len(s) for s in slices] == [CHUNK_BYTES] * 3 + [7]
    assert all(isinstance(s, memoryview) and s.obj is body for s in slices)  # no copy
    assert [e["more_body"] for e in events[1:]] == [True, True, True, False]


def test_a_read_that_fails_mid_body_leaves_the_body_incomplete(
    caplog: pytest.LogCaptureFixture,
) -> None:
    data = os.urandom(3 * CHUNK_BYTES)
    events: list[Any] = []
    reader = _Reader(data, events, fail_at=2 * CHUNK_BYTES)
    with caplog.at_level(logging.WARNING, "holoplan"):
        _call(StoredBody(reader, plan_id="0" * 64, what="response"), events)
    bodies = [e for e in events if not isinstance(e, tuple) and e["type"] == "http.response.body"]
    assert sum(len(e["body"]) for e in bodies) == 2 * CHUNK_BYTES  # short of Content-Length
    assert all(e["more_body"] for e in bodies)  # never completed: the server closes it
    assert reader.closed
    assert "connection is closed with the body incomplete" in caplog.text


def test_a_read_that_fails_before_the_headers_is_the_routes_error() -> None:
    reader = _Reader(b"x" * 10, [], fail_at=0)
    with pytest.raises(ServiceError) as raised:
        _call(StoredBody(reader, plan_id="0" * 64, what="response"))
    assert (raised.value.status, raised.value.code) == (404, "plan_corrupt")
    assert reader.closed


# -- damage on disk --------------------------------------------------------------------


def _flip(path: Path, offset: int) -> None:
    """Flip one bit of ``path`` in place (same inode: its mtime and ctime change)."""
    fd = os.open(path, os.O_RDWR)
    try:
        byte = os.pread(fd, 1, offset)
        os.pwrite(fd, bytes([byte[0] ^ 0x01]), offset)
    finally:
        os.close(fd)


def _response_offset(plan_file: Path) -> int:
    header = PlanHeader.decode(plan_file.name[:64], plan_file.read_bytes()[:HEADER_BYTES])
    assert header is not None
    return header.part("response")[0]


def test_a_damaged_stored_part_is_never_served(tmp_path: Path, small_chunks: None) -> None:
    root = tmp_path / "store"
    with make_client(root) as client:
        posted = client.post("/plan", json=CHAINED)
        pid = posted.json()["id"]
        log = client.get(f"/plans/{pid}/log.mcap").content
        png = client.get(f"/plans/{pid}/figure.png").content
        shard = root / pid[:2]
        time.sleep(1.1)  # past the racy window: the next reads' verifications are kept
        assert client.get(f"/plans/{pid}").content == posted.content  # verified, kept

        _flip(shard / f"{pid}.log.mcap", len(log) - 3)  # near the end: its last chunk
        r = client.get(f"/plans/{pid}/log.mcap")
        assert r.content == log  # never the damaged bytes: written again
        assert (shard / f"{pid}.log.mcap").read_bytes() == log
        ranged = client.get(f"/plans/{pid}/log.mcap", headers={"Range": "bytes=-10"})
        assert ranged.content == log[-10:]

        _flip(shard / f"{pid}.figure.png", len(png) // 2)
        assert client.get(f"/plans/{pid}/figure.png").content == png  # drawn again

        plan_file = shard / f"{pid}.plan"
        _flip(plan_file, _response_offset(plan_file) + len(posted.content) - 1)
        for method in ("GET", "HEAD"):
            r = client.request(method, f"/plans/{pid}")
            assert r.status_code == 404, method
        assert client.get(f"/plans/{pid}").json()["code"] == "plan_corrupt"
        assert client.post("/plan", json=CHAINED).content == posted.content  # recomputed


def test_a_file_changed_mid_body_ends_the_body_short(
    tmp_path: Path, small_chunks: None, caplog: pytest.LogCaptureFixture
) -> None:
    """The stored response verified, its headers sent, then its file rewritten in
    place while it streams: the body stops short of its Content-Length."""
    root = tmp_path / "store"
    with make_client(root) as client:
        posted = client.post("/plan", json=CHAINED)
        pid = posted.json()["id"]
        store = PlanStore(root, max_bytes=1 << 30)
        plan_file = root / pid[:2] / f"{pid}.plan"
        at = _response_offset(plan_file) + len(posted.content) // 2

        class Damaging:
            """The store, whose response reader damages its file after the 3rd read."""

            def __getattr__(self, name: str) -> Any:
                return getattr(store, name)

            def open_response(self, plan_id: str) -> Any:
                reader = store.open_response(plan_id)
                assert reader is not None
                read, reads = reader.read, []

                def damaging(offset: int = 0, length: int | None = None) -> bytes:
                    reads.append(offset)
                    if len(reads) == 3:
                        _flip(plan_file, at)
                    return read(offset, length)

                reader.read = damaging  # type: ignore[method-assign]
                return reader

        client.app.dependency_overrides[get_store] = lambda: Damaging()  # type: ignore[attr-defined]
        with caplog.at_level(logging.WARNING, "holoplan"):
            r = client.get(f"/plans/{pid}")
        assert r.status_code == 200
        assert int(r.headers["content-length"]) == len(posted.content)
        assert len(r.content) == 2 * SMALL_CHUNK < len(posted.content)  # short: detectable
        assert posted.content.startswith(r.content)
        assert "body incomplete" in caplog.text


# -- admission before the plan is read --------------------------------------------------


@pytest.mark.parametrize("artefact", ["figure.png", "log.mcap"])
def test_a_render_refused_busy_reads_nothing_of_the_plan(tmp_path: Path, artefact: str) -> None:
    root = tmp_path / "store"
    store = PlanStore(root, max_bytes=1 << 30)
    calls: list[str] = []

    class Spy:
        def __getattr__(self, name: str) -> Any:
            calls.append(name)
            return getattr(store, name)

    with make_client(root, planning_workers=1, max_queue=0) as client:
        pid = client.post("/plan", json=CHAINED).json()["id"]
        client.app.dependency_overrides[get_store] = lambda: Spy()  # type: ignore[attr-defined]
        admission = client.app.state.admission.get()  # type: ignore[attr-defined]
        release = threading.Event()

        def blocker(deadline: Deadline) -> None:
            while not release.wait(0.01):
                deadline.check("the test's blocking job")

        assert client.portal is not None
        job = client.portal.start_task_soon(admission.run, "blocker", blocker)
        try:
            end = time.monotonic() + 10
            while admission.load().running < 1:
                assert time.monotonic() < end, "the blocking job never started"
                time.sleep(0.01)
            r = client.get(f"/plans/{pid}/{artefact}")
            assert (r.status_code, r.json()["code"]) == (503, "busy")
            assert "retry-after" in r.headers
            assert calls == ["open_artefact"]  # is it stored? then nothing of the plan
        finally:
            release.set()
            job.result(timeout=10)
        calls.clear()
        assert client.get(f"/plans/{pid}/{artefact}").status_code == 200
        assert "get_request" in calls  # rendered from the stored request


# -- a real server: memory with stalled readers -------------------------------------------

BIG = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "holonomy": {"form": "48"},
    "duration": 9.99,
    "sample_rate": 10000,
}
"""A ~37 MB plan (99,901 arm samples)."""
STALLED = 60
"""Clients that GET the big plan and never read."""
PER_READER = 1024**2 + CHUNK_BYTES
"""Bound on what one stalled reader may cost the server: its transport's buffer (at
most a chunk and the high-water mark) and the connection's objects, with slack."""
MARGIN = 48 * 1024**2
"""Bound on the rest: thread-pool threads, allocator arenas."""
HEALTHZ_MAX_S = 1.0


def _tree(pid: int) -> list[int]:
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except FileNotFoundError:
        return []
    return [pid, *(p for child in children for p in _tree(int(child)))]


def _rss(pid: int) -> int:
    """VmRSS of ``pid`` and its descendants, bytes."""
    total = 0
    for p in _tree(pid):
        try:
            status = Path(f"/proc/{p}/status").read_text()
        except FileNotFoundError:
            continue
        for line in status.splitlines():
            if line.startswith("VmRSS:"):
                total += int(line.split()[1]) * 1024
    return total


def _healthz_s(url: str) -> float:
    start = time.monotonic()
    with urllib.request.urlopen(f"{url}/healthz", timeout=10) as r:
        assert r.status == 200
        r.read()
    return time.monotonic() - start


def _stalled_get(host: str, port: int, path: str) -> socket.socket:
    """A GET that reads nothing (a small receive buffer: the kernel takes little)."""
    s = socket.create_connection((host, port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: test\r\n\r\n".encode())
    return s


def _read_all(s: socket.socket, start: bytes) -> tuple[bytes, bytes]:
    """Head and body of a response (``start`` of it read already) read until the server
    closes the connection."""
    s.settimeout(20)
    data = bytearray(start)
    with contextlib.suppress(ConnectionResetError):  # aborted (its last bytes unsent)
        while chunk := s.recv(1 << 20):
            data += chunk
    head, _, body = bytes(data).partition(b"\r\n\r\n")
    return head, body


@pytest.fixture(scope="module")
def big_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Path]]:
    tmp = tmp_path_factory.mktemp("streaming")
    with run_server(tmp, store=tmp / "store", workers=1) as server:
        yield server, tmp / "store"


def test_stalled_readers_of_a_big_plan_cost_about_a_chunk_each(big_server: Any) -> None:
    server, root = big_server
    host, port = server.url.removeprefix("http://").split(":")
    posted = httpx.post(f"{server.url}/plan", json=BIG, timeout=120)
    assert posted.status_code == 200, posted.text
    size, pid = len(posted.content), posted.json()["id"]
    assert size > 30 * 1024**2
    time.sleep(1.1)  # past the racy window: the GET's verification is kept
    got = httpx.get(f"{server.url}/plans/{pid}", timeout=60)
    assert got.content == posted.content
    assert got.headers["content-length"] == str(size)

    rest = _rss(server.proc.pid)
    sockets = [_stalled_get(host, int(port), f"/plans/{pid}") for _ in range(STALLED)]
    try:
        peak, latencies = rest, []
        for _ in range(8):
            time.sleep(0.5)
            peak = max(peak, _rss(server.proc.pid))
            latencies.append(_healthz_s(server.url))
        growth = peak - rest
        bound = STALLED * PER_READER + MARGIN
        print(
            f"\n{STALLED} stalled readers of a {size / 2**20:.1f} MiB plan: RSS {rest / 2**20:.0f}"
            f" -> {peak / 2**20:.0f} MiB (+{growth / 2**20:.1f} MiB, bound {bound / 2**20:.0f});"
            f" /healthz max {max(latencies) * 1000:.1f} ms"
        )
        assert growth < bound, f"RSS grew {growth / 2**20:.1f} MiB (bound {bound / 2**20:.0f})"
        assert max(latencies) < HEALTHZ_MAX_S, latencies
        starts = []
        for s in sockets:  # each one is being served (not refused): its 200 has begun
            s.settimeout(10)
            starts.append(s.recv(16))
            assert starts[-1].startswith(b"HTTP/1.1 200 "), "a stalled GET was not served"

        # the plan file damaged while they stream: no reader gets a whole body
        plan_file = root / pid[:2] / f"{pid}.plan"
        _flip(plan_file, _response_offset(plan_file) + size - 100)
        head, body = _read_all(sockets[0], starts[0])
        assert f"content-length: {size}".encode() in head.lower()
        assert len(body) < size, "a body read after its file changed was served whole"
        assert posted.content.startswith(body)  # what was sent had been verified
    finally:
        for s in sockets:
            s.close()
    r = httpx.get(f"{server.url}/plans/{pid}", timeout=60)
    assert (r.status_code, r.json()["code"]) == (404, "plan_corrupt")


def test_a_big_computed_body_is_answered_from_the_store(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Over STREAM_STORED_BYTES, POST streams the stored body (its computed bytes are
    released): the same bytes as a body sent from memory, and as GET /plans/{id}."""
    from service.http import plans

    with make_client(tmp_path / "memory") as client:
        whole = client.post("/plan", json=CHAINED)
    monkeypatch.setattr(plans, "STREAM_STORED_BYTES", 0)
    opened: list[str] = []
    real = PlanStore.open_response

    def spy(self: PlanStore, pid: str) -> Any:
        opened.append(pid)
        return real(self, pid)

    monkeypatch.setattr(PlanStore, "open_response", spy)
    with make_client(tmp_path / "stored") as client:
        streamed = client.post("/plan", json=CHAINED)
        again = client.get(f"/plans/{streamed.json()['id']}")
    assert whole.status_code == streamed.status_code == 200
    assert streamed.content == whole.content == again.content
    assert streamed.headers["content-length"] == whole.headers["content-length"]
    assert opened[-2:] == [streamed.json()["id"]] * 2  # the POST's answer, then the GET


@pytest.mark.parametrize(
    ("body", "key"),
    [
        (
            b'{"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], '
            b'"duration": 4, "duration": 100}',
            "duration",
        ),
        (
            b'{"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], '
            b'"duration": 4, "feedback": {"rate": 100, "rate": 200}}',
            "rate",
        ),
    ],
)
def test_a_key_given_twice_is_refused(tmp_path: Path, body: bytes, key: str) -> None:
    """The parser keeps the last of two equal keys, a proxy or a reader may keep the
    first: ambiguous, so 422 json_invalid naming the key, and nothing planned."""
    with make_client(tmp_path / "s") as client:
        response = client.post("/plan", content=body, headers={"content-type": "application/json"})
        assert response.status_code == 422, response.text[:300]
        error = response.json()
        assert error["code"] == "json_invalid" and error["argument"] == key, error
        assert "twice" in error["detail"]
        single = body.replace(b', "duration": 100', b"").replace(b', "rate": 200', b"")
        assert (
            client.post(
                "/plan", content=single, headers={"content-type": "application/json"}
            ).status_code
            == 200
        )
