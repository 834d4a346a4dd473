"""Bounded in memory and connections: a real ``python -m service`` (one worker, a
subprocess on a free loopback port) and raw sockets.

Strict framing (RFC 9112): Content-Length with Transfer-Encoding or two Content-Length
values, 400 and closed, a request hidden in the body not run; a head over
HOLOPLAN_MAX_HEADER_BYTES or HOLOPLAN_MAX_HEADER_COUNT, 431 and closed, also when it
arrives in one write; absolute-form targets served; HTTP versions other than 1.0 and 1.1,
505 and closed; two Range fields, 400 and kept. Deadlines: a silent connection is closed
after HOLOPLAN_FIRST_BYTE_TIMEOUT, a client that takes no byte of its response is reset
after HOLOPLAN_SEND_TIMEOUT. Caps: /healthz answers through 300 idle connections of one
address; beyond HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT a request gets 503 (the connections
beyond do not count against HOLOPLAN_MAX_CONCURRENCY, so another address is served).
Every wait is bounded; the whole file takes well under 2 minutes.
"""

from __future__ import annotations

import contextlib
import json
import re
import resource
import select
import selectors
import socket
import statistics
import time
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

from .load import Server, run_server

FIRST_BYTE_TIMEOUT_S = 2.0
"""HOLOPLAN_FIRST_BYTE_TIMEOUT's default, as the server below runs with."""
SEND_TIMEOUT_S = 1.0
MAX_HEADER_BYTES = 16 * 1024
MAX_HEADER_COUNT = 100
"""The defaults of HOLOPLAN_MAX_HEADER_BYTES and HOLOPLAN_MAX_HEADER_COUNT."""
FAST_S = 1.0
"""Bound on a /healthz answer while idle connections are held."""
IDLE_CONNECTIONS = 300
ARM = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "holonomy": {"form": "48"},
    "duration": 5,
    "sample_rate": 10000,
}
"""An arm plan whose stored body is ~18 MB: far more than the socket buffers hold."""
HEALTHZ = b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n"
STALLED = re.compile(r"took no byte of the response for ([\d.]+) s \((\d+) bytes waiting")
"""The server's log line of a send timeout: the stall, s, and the bytes not taken."""


@pytest.fixture(scope="module", autouse=True)
def open_files() -> None:
    """Room for the idle connections (the server, a subprocess, inherits the limit)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 4 * IDLE_CONNECTIONS + 256
    if soft != resource.RLIM_INFINITY and soft < want:
        top = want if hard == resource.RLIM_INFINITY else min(want, hard)
        resource.setrlimit(resource.RLIMIT_NOFILE, (top, hard))


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, open_files: None) -> Iterator[Server]:
    """The default limits and caps, but a 1 s send timeout."""
    tmp = tmp_path_factory.mktemp("limits")
    env = {"HOLOPLAN_SEND_TIMEOUT": str(SEND_TIMEOUT_S), "HOLOPLAN_LOG_LEVEL": "info"}
    with run_server(tmp, store=tmp / "store", workers=1, env=env) as running:
        yield running
    assert "Traceback" not in running.log_text()


@pytest.fixture(scope="module")
def capped(tmp_path_factory: pytest.TempPathFactory, open_files: None) -> Iterator[Server]:
    """Small caps (8 connections, 4 per address), long read deadlines."""
    tmp = tmp_path_factory.mktemp("capped")
    env = {
        "HOLOPLAN_MAX_CONCURRENCY": "8",
        "HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT": "4",
        "HOLOPLAN_FIRST_BYTE_TIMEOUT": "30",
        "HOLOPLAN_HEADER_TIMEOUT": "30",
        "HOLOPLAN_LOG_LEVEL": "info",
    }
    with run_server(tmp, store=tmp / "store", workers=1, env=env) as running:
        yield running
    assert "Traceback" not in running.log_text()


# -- raw HTTP on a socket --------------------------------------------------------------


def connect(url: str, source: str | None = None, rcvbuf: int | None = None) -> socket.socket:
    """A connection to the server, from the loopback address ``source`` if given."""
    host, port = url.removeprefix("http://").split(":")
    sock = socket.socket()
    sock.settimeout(10)
    if rcvbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    if source is not None:
        sock.bind((source, 0))
    sock.connect((host, int(port)))
    return sock


class Response:
    def __init__(self, status: int, headers: dict[str, str], body: bytes) -> None:
        self.status, self.headers, self.body = status, headers, body

    def error(self, status: int, code: str) -> dict[str, Any]:
        """The JSON error body, after checking status, code and the error headers."""
        assert self.status == status, (self.status, self.body[:300])
        body: dict[str, Any] = json.loads(self.body)
        assert set(body) == {"argument", "code", "detail"} and body["code"] == code, body
        assert self.headers["content-type"] == "application/json"
        assert self.headers["cache-control"] == "no-store"
        return body


def read_response(sock: socket.socket, *, head: bool = False) -> Response:
    """One response, by its Content-Length (none for a HEAD)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"closed before a response's head: {data!r}"
        data += chunk
    status_and_fields, _, body = data.partition(b"\r\n\r\n")
    lines = status_and_fields.decode("latin-1").split("\r\n")
    fields = {k.strip().lower(): v.strip() for k, _, v in (x.partition(":") for x in lines[1:])}
    length = 0 if head else int(fields["content-length"])
    while len(body) < length:
        chunk = sock.recv(65536)
        assert chunk, "closed mid-body"
        body += chunk
    assert len(body) == length, f"more than one response: {body[length:][:200]!r}"
    return Response(int(lines[0].split()[1]), fields, body)


def exchange(sock: socket.socket, raw: bytes) -> Response:
    sock.sendall(raw)
    return read_response(sock, head=raw.startswith(b"HEAD "))


def get(path: str, headers: str = "") -> bytes:
    return f"GET {path} HTTP/1.1\r\nHost: t\r\n{headers}\r\n".encode()


def closed_after(sock: socket.socket, limit: float) -> tuple[float | None, bytes]:
    """(seconds until the server closed or reset, None if not within ``limit``; bytes read)."""
    start, data = time.monotonic(), b""
    while (left := limit - (time.monotonic() - start)) > 0:
        readable, _, _ = select.select([sock], [], [], left)
        if not readable:
            break
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:
            chunk = b""
        if not chunk:
            return time.monotonic() - start, data
        data += chunk
    return None, data


def assert_closed(sock: socket.socket) -> None:
    """The server closes the connection after its response, and sends nothing more."""
    closed, extra = closed_after(sock, 3.0)
    assert closed is not None, "the connection was kept"
    assert extra == b"", f"more after the response: {extra[:200]!r}"


def assert_kept(sock: socket.socket) -> None:
    """A second request on the connection is served."""
    assert exchange(sock, HEALTHZ).status == 200


def healthz_s(url: str) -> float:
    """Seconds of a /healthz as the container's HEALTHCHECK does it (urllib, timeout 4)."""
    start = time.monotonic()
    with urllib.request.urlopen(f"{url}/healthz", timeout=4) as r:
        assert r.status == 200
        r.read()
    return time.monotonic() - start


def access_lines(server: Server, needle: str) -> int:
    return sum(needle in line for line in server.log_text().splitlines())


# -- framing ---------------------------------------------------------------------------

HIDDEN = b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n"
CHUNKED_END = b"0\r\n\r\n"
SMUGGLED = {
    "Content-Length then Transfer-Encoding": (
        b"Content-Length: %d\r\nTransfer-Encoding: chunked\r\n" % len(CHUNKED_END),
        CHUNKED_END + HIDDEN,
    ),
    "Transfer-Encoding then Content-Length": (
        b"Transfer-Encoding: chunked\r\nContent-Length: %d\r\n" % (len(CHUNKED_END) + len(HIDDEN)),
        CHUNKED_END + HIDDEN,
    ),
    "Transfer-Encoding identity with Content-Length": (
        b"Transfer-Encoding: identity\r\nContent-Length: 2\r\n",
        b"{}" + HIDDEN,
    ),
    "two Content-Length values": (
        b"Content-Length: 2\r\nContent-Length: %d\r\n" % (2 + len(HIDDEN)),
        b"{}" + HIDDEN,
    ),
}


@pytest.mark.parametrize("fields", SMUGGLED.values(), ids=SMUGGLED.keys())
def test_ambiguous_length_is_400_and_closed_and_hides_nothing(
    server: Server, fields: tuple[bytes, bytes]
) -> None:
    """The request (a POST /plan) is not run, nor the GET hidden in its body."""
    lengths, body = fields
    posts, gets = access_lines(server, '"POST /plan '), access_lines(server, '"GET /healthz ')
    with connect(server.url) as sock:
        sock.sendall(
            b"POST /plan HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
            + lengths
            + b"\r\n"
            + body
        )
        error = read_response(sock).error(400, "bad_request")
        assert_closed(sock)  # and no second response: the hidden GET did not run
    print(f"\n{error['detail']}")
    time.sleep(0.1)
    assert access_lines(server, '"POST /plan ') == posts
    assert access_lines(server, '"GET /healthz ') == gets


def many_fields(count: int) -> bytes:
    return b"".join(b"X-Field-%d: v\r\n" % i for i in range(count))


OVERSIZE = {
    "a 70 KB header": (get("/healthz", "X-Big: " + "a" * 70_000 + "\r\n"), "HEADER_BYTES"),
    "a 70 KB target": (get("/healthz?" + "a" * 70_000), "HEADER_BYTES"),
    "3,000 headers": (b"GET /healthz HTTP/1.1\r\n" + many_fields(3000) + b"\r\n", "HEADER_COUNT"),
    "101 headers": (b"GET /healthz HTTP/1.1\r\n" + many_fields(101) + b"\r\n", "HEADER_COUNT"),
}


@pytest.mark.parametrize("case", OVERSIZE.values(), ids=OVERSIZE.keys())
def test_oversize_head_in_one_write_is_431_and_closed(
    server: Server, case: tuple[bytes, str]
) -> None:
    raw, setting = case
    with connect(server.url) as sock:
        sock.sendall(raw)  # one write: httptools gets the whole head in one buffer
        error = read_response(sock).error(431, "headers_too_large")
        assert_closed(sock)
    assert f"HOLOPLAN_MAX_{setting}" in error["detail"]
    limit = MAX_HEADER_BYTES if setting == "HEADER_BYTES" else MAX_HEADER_COUNT
    assert str(limit) in error["detail"]


def test_oversize_head_in_pieces_is_431_before_it_ends(server: Server) -> None:
    """A 70 KB header sent 1 KB at a time: answered once past the limit, not at its end."""
    raw = get("/healthz", "X-Big: " + "a" * 70_000 + "\r\n")
    sent = 0
    with connect(server.url) as sock:
        while sent < len(raw):
            try:
                sock.sendall(raw[sent : sent + 1024])
            except OSError:  # reset: the server closed
                break
            sent += 1024
            if select.select([sock], [], [], 0.005)[0]:
                break  # the answer is there
        error = read_response(sock).error(431, "headers_too_large")
        assert_closed(sock)
    print(f"\n431 after {sent} of {len(raw)} bytes sent: {error['detail']}")
    assert sent <= MAX_HEADER_BYTES + 8 * 1024


def test_heads_at_the_limits_are_served(server: Server) -> None:
    """100 fields, and a head of just under 16 KiB, on one kept connection."""
    with connect(server.url) as sock:
        assert (
            exchange(sock, b"GET /healthz HTTP/1.1\r\n" + many_fields(100) + b"\r\n").status == 200
        )
        line = b"GET /healthz HTTP/1.1\r\n"
        value = b"a" * (MAX_HEADER_BYTES - len(line) - len(b"X-Big: \r\n\r\n") - 16)
        assert exchange(sock, line + b"X-Big: " + value + b"\r\n\r\n").status == 200
        assert_kept(sock)


def test_absolute_form_target_is_served_as_its_path(server: Server) -> None:
    host = server.url.removeprefix("http://")
    with connect(server.url) as sock:
        response = exchange(sock, get(f"http://{host}/healthz"))
        assert response.status == 200 and json.loads(response.body)["status"] == "ok"
        assert exchange(sock, get(f"http://{host}/openapi.json")).status == 200
        assert_kept(sock)


@pytest.mark.parametrize("version", ["0.9", "2.0", "1.2", "3.0", None])
def test_other_http_versions_are_505_and_closed(server: Server, version: str | None) -> None:
    """Versions httptools parses (0.9, 2.0, a request line without one: 0.9) and ones it
    refuses (1.2, 3.0)."""
    line = "GET /healthz" if version is None else f"GET /healthz HTTP/{version}"
    with connect(server.url) as sock:
        sock.sendall(line.encode() + b"\r\nHost: t\r\n\r\n")
        error = read_response(sock).error(505, "http_version_not_supported")
        assert_closed(sock)
    assert "HTTP/1.1" in error["detail"]


def test_http_1_0_is_served(server: Server) -> None:
    with connect(server.url) as sock:
        assert exchange(sock, b"GET /healthz HTTP/1.0\r\n\r\n").status == 200
        assert_closed(sock)  # HTTP/1.0 without keep-alive


def test_two_range_headers_are_400_and_the_connection_kept(server: Server) -> None:
    with connect(server.url) as sock:
        raw = get("/openapi.json", "Range: bytes=0-1\r\nRange: bytes=2-3\r\n")
        error = exchange(sock, raw).error(400, "bad_request")
        assert "Range" in error["detail"]
        assert_kept(sock)
        one = exchange(sock, get("/openapi.json", "Range: bytes=0-1\r\n"))
        assert one.status != 400  # one Range field is the app's to answer


# -- deadlines -------------------------------------------------------------------------


def test_silent_connection_closed_after_first_byte_timeout(server: Server) -> None:
    with connect(server.url) as sock:
        closed, data = closed_after(sock, FIRST_BYTE_TIMEOUT_S + 2.0)
    print(f"\nsilent connection closed after {closed} s")
    assert closed is not None and FIRST_BYTE_TIMEOUT_S * 0.9 <= closed <= FIRST_BYTE_TIMEOUT_S + 1
    assert data == b""


def test_first_byte_in_time_leaves_the_header_deadline(server: Server) -> None:
    """A first byte within the first-byte timeout, the rest after it: served (the head
    has HOLOPLAN_HEADER_TIMEOUT, 10 s, from the opening)."""
    with connect(server.url) as sock:
        time.sleep(FIRST_BYTE_TIMEOUT_S / 2)
        sock.sendall(HEALTHZ[:5])
        time.sleep(FIRST_BYTE_TIMEOUT_S)
        sock.sendall(HEALTHZ[5:])
        assert read_response(sock).status == 200


@pytest.fixture(scope="module")
def arm_plan(server: Server) -> tuple[str, int]:
    """(id, size of GET /plans/{id}) of a stored arm plan of ~18 MB."""
    request = urllib.request.Request(
        f"{server.url}/plan",
        data=json.dumps(ARM).encode(),
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(request, timeout=60) as r:
        body = r.read()
    return json.loads(body)["id"], len(body)


def hung_up(sock: socket.socket) -> bool:
    """The server closed or reset (without reading what it sent)."""
    poller = select.poll()
    poller.register(sock, select.POLLRDHUP | select.POLLHUP | select.POLLERR)
    return bool(poller.poll(0))


def test_client_that_reads_nothing_is_reset_after_send_timeout(
    server: Server, arm_plan: tuple[str, int]
) -> None:
    """The app fills the socket's and the connection's buffers (a few MB: the client's
    window is 64 KiB), then waits for the client; SEND_TIMEOUT after the last byte the
    client took, the connection is reset (the server logs how long the stall was)."""
    pid, size = arm_plan
    stalls = STALLED.findall(server.log_text())
    with connect(server.url, rcvbuf=64 * 1024) as sock:
        sock.sendall(get(f"/plans/{pid}"))
        asked = time.monotonic()
        assert select.select([sock], [], [], 30)[0], "no response"
        start = time.monotonic()  # the response began: from here the client reads nothing
        while not hung_up(sock) and time.monotonic() - start < SEND_TIMEOUT_S + 10:
            time.sleep(0.02)
        reset = time.monotonic() - start
    time.sleep(0.1)
    (stall, waiting) = STALLED.findall(server.log_text())[len(stalls) :][0]
    print(
        f"\n{size} B response, nothing read: first byte after {start - asked:.2f} s, reset "
        f"{reset:.2f} s later, {float(stall):.2f} s after the last byte taken, with "
        f"{int(waiting)} B not taken"
    )
    assert SEND_TIMEOUT_S <= float(stall) <= SEND_TIMEOUT_S + 0.5
    assert SEND_TIMEOUT_S <= reset <= SEND_TIMEOUT_S + 5
    assert healthz_s(server.url) < FAST_S


def test_client_that_reads_slowly_gets_the_whole_response(
    server: Server, arm_plan: tuple[str, int]
) -> None:
    """Reading 64 KiB every 0.3 s for 3 s (3 send timeouts), then the rest: the
    transport's buffer alone would not shrink (the kernel's takes the first MBs)."""
    pid, size = arm_plan
    with connect(server.url, rcvbuf=64 * 1024) as sock:
        sock.sendall(get(f"/plans/{pid}"))
        data, start = b"", time.monotonic()
        while time.monotonic() - start < 3 * SEND_TIMEOUT_S:
            goal = len(data) + 64 * 1024
            while len(data) < goal:
                chunk = sock.recv(65536)
                assert chunk, f"closed after {len(data)} B"
                data += chunk
            time.sleep(0.3)
        slow = len(data)
        sock.settimeout(10)
        while not whole(data, size):
            chunk = sock.recv(1 << 20)
            assert chunk, f"closed after {len(data)} B"
            data += chunk
    print(f"\nslow reader: {slow} B in 3 s, then the rest: {len(data)} B")


def whole(data: bytes, size: int) -> bool:
    """``data`` holds a whole response with a body of ``size`` bytes (Content-Length,
    or chunked: then its terminating chunk)."""
    head, sep, body = data.partition(b"\r\n\r\n")
    if not sep:
        return False
    if b"transfer-encoding: chunked" in head.lower():
        return body.endswith(b"\r\n0\r\n\r\n") and len(body) > size
    assert len(body) <= size
    return len(body) == size


# -- caps ------------------------------------------------------------------------------


def test_healthz_answers_through_300_idle_connections(server: Server) -> None:
    """300 silent connections of one address, re-opened as the server closes them (after
    the first-byte timeout), for 5 s: /healthz, probed every 0.1 s as the container's
    HEALTHCHECK does, answers 200 throughout; a request for anything else on a new
    connection gets 503 (beyond HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT, 128)."""
    selector = selectors.DefaultSelector()
    opened: dict[socket.socket, float] = {}
    lifetimes: list[float] = []

    def open_one() -> None:
        sock = connect(server.url)
        opened[sock] = time.monotonic()
        selector.register(sock, selectors.EVENT_READ)

    latencies: list[float] = []
    try:
        for _ in range(IDLE_CONNECTIONS):
            open_one()
        time.sleep(0.2)
        with connect(server.url) as extra:
            refused = exchange(extra, get("/openapi.json"))
            body = refused.error(503, "over_capacity")
            assert "HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT" in body["detail"]
            assert refused.headers["retry-after"] == "1"
            assert_closed(extra)
        start = time.monotonic()
        while time.monotonic() - start < 5.0:
            latencies.append(healthz_s(server.url))
            until = time.monotonic() + 0.1
            while (left := until - time.monotonic()) > 0:
                for key, _ in selector.select(left):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    with contextlib.suppress(ConnectionResetError):
                        assert sock.recv(1024) == b""  # closed without an answer
                    lifetimes.append(time.monotonic() - opened.pop(sock))
                    selector.unregister(sock)
                    sock.close()
                    open_one()
    finally:
        for sock in opened:
            sock.close()
        selector.close()
    print(
        f"\n{len(latencies)} /healthz during {IDLE_CONNECTIONS} idle connections: median "
        f"{statistics.median(latencies) * 1000:.1f} ms, max {max(latencies) * 1000:.1f} ms; "
        f"{len(lifetimes)} idle connections closed after {min(lifetimes):.2f}-"
        f"{max(lifetimes):.2f} s (median {statistics.median(lifetimes):.2f} s)"
    )
    assert len(latencies) >= 25 and max(latencies) < FAST_S
    assert len(lifetimes) >= IDLE_CONNECTIONS
    assert min(lifetimes) >= FIRST_BYTE_TIMEOUT_S * 0.9
    assert max(lifetimes) <= FIRST_BYTE_TIMEOUT_S + 1.5
    time.sleep(0.3)  # the server sees the closes


def test_per_client_cap(capped: Server) -> None:
    """Cap 4 per address: a request on an address's 5th or later open connection gets 503
    and is closed, its oldest 4 are served, /healthz is served on any; the connections
    beyond do not count against the connection cap (8): another address is served."""
    held = [connect(capped.url) for _ in range(10)]
    try:
        time.sleep(0.2)
        refused = exchange(held[9], get("/openapi.json"))
        body = refused.error(503, "over_capacity")
        assert "HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT" in body["detail"] and "4" in body["detail"]
        assert refused.headers["retry-after"] == "1"
        assert_closed(held[9])
        assert exchange(held[0], get("/openapi.json")).status == 200
        assert exchange(held[3], get("/openapi.json")).status == 200
        assert exchange(held[8], HEALTHZ).status == 200  # exempt, and kept
        assert exchange(held[8], get("/openapi.json")).status == 503
        assert_closed(held[8])
        with connect(capped.url, source="127.0.0.2") as other:
            assert exchange(other, get("/openapi.json")).status == 200  # 4 + 1 counted < 8
    finally:
        for sock in held:
            sock.close()
    time.sleep(0.3)
    log = capped.log_text()
    assert "over 4 connections from this address" in log


def test_connection_cap_exempts_healthz(capped: Server) -> None:
    """Cap 8: 4 connections each from two addresses fill it; a third address gets 503
    for anything but /healthz."""
    held = [connect(capped.url, source=f"127.0.0.{2 + i // 4}") for i in range(8)]
    try:
        time.sleep(0.2)
        with connect(capped.url, source="127.0.0.4") as late:
            body = exchange(late, get("/openapi.json")).error(503, "over_capacity")
            assert "HOLOPLAN_MAX_CONCURRENCY" in body["detail"]
            assert_closed(late)
        with connect(capped.url, source="127.0.0.4") as late:
            assert exchange(late, HEALTHZ).status == 200
            assert exchange(late, b"HEAD /healthz HTTP/1.1\r\nHost: t\r\n\r\n").status == 200
        assert healthz_s(capped.url) < FAST_S
    finally:
        for sock in held:
            sock.close()
    time.sleep(0.3)
    with connect(capped.url, source="127.0.0.4") as late:
        assert exchange(late, get("/openapi.json")).status == 200


def test_limits_leave_the_logs_readable(server: Server) -> None:
    """Each refusal is logged with its address, without a traceback."""
    log = server.log_text()
    assert "431 headers_too_large; connection closed" in log
    assert "505 http_version_not_supported; connection closed" in log
    assert "no request within 2 s of connecting; connection closed" in log
    assert "Traceback" not in log
