"""Connections and processes of a real ``python -m service`` on loopback.

Slow clients (a silent connection, headers a byte at a time, a body never completed or
trickled, a partial request after a keep-alive response) are closed within their
deadline (service/server.py, ``HOLOPLAN_HEADER_TIMEOUT`` / ``HOLOPLAN_BODY_TIMEOUT``, 1 s
here) while /healthz keeps answering; the connection cap (``HOLOPLAN_MAX_CONCURRENCY``)
answers 503 at once; workers die with a SIGKILLed master, so the port can be bound
again; SIGTERM ends a server within the graceful bound even with a request stuck.
Every wait below is bounded; each test takes < 60 s.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from service.runtime import GRACEFUL_SHUTDOWN_S, HARD_EXIT_MARGIN_S

from ..service.conftest import SECTION4
from .load import REPO, Server, free_port, run_server, stop_server, wait_healthy

HEADER_TIMEOUT_S = 1.0
BODY_TIMEOUT_S = 1.0
SLACK_S = 1.0
"""A slow connection must be closed within its deadline + this."""
FAST_S = 1.0
"""Bound on a /healthz (or a 503) answer while slow clients hold connections."""


# -- raw HTTP on a socket --------------------------------------------------------------


def connect(url: str) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    return socket.create_connection((host, int(port)), timeout=10)


def read_until_closed(sock: socket.socket, limit: float) -> tuple[float | None, bytes]:
    """(seconds until the server closed, None if it did not within ``limit``; bytes read)."""
    start = time.monotonic()
    data = b""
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


def trickle(
    sock: socket.socket, payload: bytes, interval: float, limit: float
) -> tuple[float | None, bytes]:
    """Send ``payload`` a byte every ``interval`` s (then nothing); as read_until_closed."""
    start = time.monotonic()
    for byte in payload:
        if time.monotonic() - start > limit:
            return None, b""
        try:
            sock.sendall(bytes([byte]))
        except OSError:  # reset: the server closed
            return time.monotonic() - start, b""
        readable, _, _ = select.select([sock], [], [], interval)
        if readable:
            break
    closed, data = read_until_closed(sock, limit - (time.monotonic() - start))
    return (None if closed is None else time.monotonic() - start), data


def request(sock: socket.socket, method: str, path: str, body: bytes = b"") -> tuple[int, bytes]:
    """One HTTP/1.1 request on ``sock``; (status, body) by Content-Length."""
    head = f"{method} {path} HTTP/1.1\r\nHost: t\r\nContent-Length: {len(body)}\r\n"
    if body:
        head += "Content-Type: application/json\r\n"
    sock.sendall(head.encode() + b"\r\n" + body)
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"closed before the response's headers: {data!r}"
        data += chunk
    header, _, rest = data.partition(b"\r\n\r\n")
    lines = header.decode("latin-1").split("\r\n")
    fields = {k.strip().lower(): v.strip() for k, _, v in (x.partition(":") for x in lines[1:])}
    length = int(fields["content-length"])
    while len(rest) < length:
        chunk = sock.recv(65536)
        assert chunk, "closed mid-body"
        rest += chunk
    return int(lines[0].split()[1]), rest


def healthz_s(url: str) -> float:
    """Seconds a fresh /healthz took; it must answer 200."""
    start = time.monotonic()
    with urllib.request.urlopen(f"{url}/healthz", timeout=10) as r:
        assert r.status == 200
    return time.monotonic() - start


def post_headers(length: int) -> bytes:
    return (
        b"POST /plan HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
        b"Content-Length: " + str(length).encode() + b"\r\n\r\n"
    )


# -- slow clients ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def slow_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("slow")
    env = {
        "HOLOPLAN_HEADER_TIMEOUT": str(HEADER_TIMEOUT_S),
        "HOLOPLAN_BODY_TIMEOUT": str(BODY_TIMEOUT_S),
        "HOLOPLAN_LOG_LEVEL": "info",
    }
    with run_server(tmp, store=tmp / "store", workers=1, env=env) as server:
        yield server
    assert "Traceback" not in server.log_text()


def test_silent_connection_closed_within_header_timeout(slow_server: Server) -> None:
    with connect(slow_server.url) as sock:
        closed, data = read_until_closed(sock, HEADER_TIMEOUT_S + SLACK_S)
    print(f"\nsilent connection closed after {closed} s")
    assert closed is not None and closed >= HEADER_TIMEOUT_S * 0.9
    assert data == b""  # nothing to answer: no request began


def test_slowloris_headers_closed_within_header_timeout(slow_server: Server) -> None:
    """Headers a byte every 0.1 s, never finished; 4 at once, /healthz still answers."""
    payload = b"GET /healthz HTTP/1.1\r\nHost: t\r\nX-Slow: " + b"a" * 1000
    results: list[float | None] = [None] * 4

    def one(i: int) -> None:
        with connect(slow_server.url) as sock:
            results[i] = trickle(sock, payload, 0.1, HEADER_TIMEOUT_S + SLACK_S + 1)[0]

    threads = [threading.Thread(target=one, args=(i,)) for i in range(len(results))]
    for t in threads:
        t.start()
    time.sleep(0.3)
    latencies = [healthz_s(slow_server.url) for _ in range(5)]
    for t in threads:
        t.join(timeout=10)
    print(f"\nslowloris closed after {results} s; /healthz meanwhile {max(latencies):.4f} s")
    assert all(r is not None and r <= HEADER_TIMEOUT_S + SLACK_S for r in results), results
    assert max(latencies) < FAST_S


def test_partial_headers_get_408(slow_server: Server) -> None:
    with connect(slow_server.url) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: t\r\n")
        closed, data = read_until_closed(sock, HEADER_TIMEOUT_S + SLACK_S)
    assert closed is not None and closed <= HEADER_TIMEOUT_S + SLACK_S
    assert data.startswith(b"HTTP/1.1 408 ")
    assert json.loads(data.partition(b"\r\n\r\n")[2])["code"] == "request_timeout"


def test_partial_request_after_keep_alive_response(slow_server: Server) -> None:
    """A second request begun on a kept-alive connection has the header deadline too."""
    with connect(slow_server.url) as sock:
        assert request(sock, "GET", "/healthz")[0] == 200
        time.sleep(0.2)
        sock.sendall(b"GET /heal")
        closed, data = read_until_closed(sock, HEADER_TIMEOUT_S + SLACK_S + 1)
    print(f"\npartial second request closed after {closed} s")
    assert closed is not None and closed <= HEADER_TIMEOUT_S + SLACK_S
    assert data.startswith(b"HTTP/1.1 408 ")


@pytest.mark.parametrize("mode", ["stalled", "trickled"])
def test_half_sent_body_gets_408_within_body_timeout(slow_server: Server, mode: str) -> None:
    """Content-Length 200, 10 bytes sent (then nothing, or a byte every 0.1 s)."""
    body = json.dumps(SECTION4).encode().ljust(200)
    with connect(slow_server.url) as sock:
        sock.sendall(post_headers(len(body)) + body[:10])
        start = time.monotonic()
        if mode == "trickled":
            closed, data = trickle(sock, body[10:30], 0.1, BODY_TIMEOUT_S + SLACK_S + 1)
        else:
            closed, data = read_until_closed(sock, BODY_TIMEOUT_S + SLACK_S + 1)
        elapsed = time.monotonic() - start
    print(f"\n{mode} body: closed after {elapsed:.3f} s: {data[:30]!r}")
    assert closed is not None and elapsed <= BODY_TIMEOUT_S + SLACK_S
    assert data.startswith(b"HTTP/1.1 408 Request Timeout\r\n")
    error = json.loads(data.partition(b"\r\n\r\n")[2])
    assert error["code"] == "request_timeout" and set(error) == {"code", "detail", "argument"}
    assert healthz_s(slow_server.url) < FAST_S


def test_body_trickled_after_an_early_answer_is_closed(slow_server: Server) -> None:
    """A declared body over the limit is answered 413 at once; trickling it on is cut."""
    with connect(slow_server.url) as sock:
        sock.sendall(post_headers(10_000_000) + b"{")
        start = time.monotonic()
        closed, data = trickle(sock, b"a" * 1000, 0.1, BODY_TIMEOUT_S + SLACK_S + 1)
    assert closed is not None and closed <= BODY_TIMEOUT_S + SLACK_S
    assert data.startswith(b"HTTP/1.1 413 ")
    print(f"\nbody trickled after a 413: closed after {time.monotonic() - start:.3f} s")


def test_normal_requests_unaffected(slow_server: Server) -> None:
    """A complete POST and keep-alive reuse within the deadlines work as before."""
    with connect(slow_server.url) as sock:
        status, body = request(sock, "POST", "/plan", json.dumps(SECTION4).encode())
        assert status == 200, body[:300]
        time.sleep(HEADER_TIMEOUT_S + 0.5)  # idle beyond the header deadline: keep-alive's job
        assert request(sock, "GET", "/healthz")[0] == 200


# -- the connection cap ----------------------------------------------------------------

CAP = 4
CAPPED = "/openapi.json"
"""A path the connection cap applies to (not /healthz)."""


def test_connection_cap_gives_503_at_once(tmp_path: Path) -> None:
    """The connection cap, HOLOPLAN_MAX_CONCURRENCY, as uvicorn's limit_concurrency was.

    A request is answered 503 ``over_capacity`` (the service's JSON error, Retry-After,
    ``connection: close``) when the worker has >= cap connections open, the requesting one
    and idle ones included (or >= cap requests in flight); connections are still accepted
    beyond it.
    So with cap 4, three open connections are served, a fourth's requests get 503, and
    once 4 or more are open even an existing connection's requests get 503; ``GET
    /healthz`` is exempt (tests/robustness/test_http_limits.py), so another path is asked.
    """
    env = {
        "HOLOPLAN_MAX_CONCURRENCY": str(CAP),
        "HOLOPLAN_HEADER_TIMEOUT": "30",
        "HOLOPLAN_FIRST_BYTE_TIMEOUT": "30",
    }
    with run_server(tmp_path, store=tmp_path / "store", workers=1, env=env) as server:
        held = [connect(server.url) for _ in range(CAP - 1)]
        try:
            time.sleep(0.2)
            assert request(held[0], "GET", CAPPED)[0] == 200
            with connect(server.url) as extra:
                time.sleep(0.1)
                start = time.monotonic()
                status, body = request(extra, "GET", CAPPED)
                took = time.monotonic() - start
                closed, _ = read_until_closed(extra, 2)
            print(f"\nconnection {CAP} of cap {CAP}: {status} {body!r} in {took:.4f} s")
            assert status == 503 and took < FAST_S
            assert json.loads(body)["code"] == "over_capacity"
            assert closed is not None  # the 503 closes its connection, freeing the slot
            time.sleep(0.1)
            assert request(held[1], "GET", CAPPED)[0] == 200  # back to 3 open
            more = [connect(server.url) for _ in range(2)]
            time.sleep(0.2)
            status, _ = request(held[2], "GET", CAPPED)
            assert status == 503  # 5 open: an existing connection is refused too
            for sock in more:
                sock.close()
        finally:
            for sock in held:
                sock.close()
        time.sleep(0.2)
        assert healthz_s(server.url) < FAST_S
        assert "Exceeded concurrency limit." in server.log_text()


# -- processes -------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except FileNotFoundError:
        return []
    return [int(p) for p in text.split()]


def _running(pid: int) -> bool:
    """Alive and not a zombie (a reparented zombie holds no socket)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def _workers(pid: int) -> list[int]:
    out = []
    for child in _children(pid):
        with contextlib.suppress(FileNotFoundError):
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
            if b"spawn_main" in cmdline and b"resource_tracker" not in cmdline:
                out.append(child)
    return out


def _wait(condition: Callable[[], bool], timeout: float, what: str) -> float:
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout, f"not within {timeout} s: {what}"
        time.sleep(0.05)
    return time.monotonic() - start


def test_master_sigkill_takes_its_workers_and_frees_the_port(tmp_path: Path) -> None:
    port = free_port()
    store = tmp_path / "store"
    with run_server(tmp_path, store=store, workers=2, port=port) as server:
        master = server.proc.pid
        _wait(lambda: len(_workers(master)) == 2, 30, "two workers")
        # A worker that dies is still replaced.
        victim = _workers(master)[0]
        os.kill(victim, signal.SIGKILL)
        replaced = _wait(
            lambda: victim not in _workers(master) and len(_workers(master)) == 2, 30, "a new one"
        )
        wait_healthy(server.url, server.proc, server.log_path)
        children = _children(master)  # the workers and multiprocessing's resource tracker
        assert len(children) >= 2
        start = time.monotonic()
        os.kill(master, signal.SIGKILL)
        server.proc.wait(timeout=10)
        gone = _wait(lambda: not any(_running(c) for c in children), 10, f"{children} exit")
        with socket.socket() as probe:  # what a restart does: uvicorn sets SO_REUSEADDR too
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind(("127.0.0.1", port))
        freed = time.monotonic() - start
    print(
        f"\nworker replaced in {replaced:.2f} s; after the master's SIGKILL its {len(children)}"
        f" children were gone in {gone:.2f} s, port free in {freed:.2f} s"
    )
    assert freed < 5.0
    with run_server(tmp_path, store=store, workers=2, port=port) as again:
        assert healthz_s(again.url) < 5


@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_with_requests_in_flight_ends_within_the_graceful_bound(
    tmp_path: Path, workers: int
) -> None:
    """A plan in flight at SIGTERM is answered; a body never finished is cut at the bound."""
    env = {"HOLOPLAN_BODY_TIMEOUT": "60", "HOLOPLAN_HEADER_TIMEOUT": "60"}
    with run_server(tmp_path, store=tmp_path / "store", workers=workers, env=env) as server:
        stuck = connect(server.url)
        stuck.sendall(post_headers(200) + b'{"system"')
        answer: list[int] = []

        def plan() -> None:
            plan_request = dict(SECTION4, sample_rate=2000.0)
            with connect(server.url) as sock:
                answer.append(request(sock, "POST", "/plan", json.dumps(plan_request).encode())[0])

        planner = threading.Thread(target=plan)
        planner.start()
        time.sleep(0.3)
        children = _children(server.proc.pid)
        start = time.monotonic()
        server.proc.send_signal(signal.SIGTERM)
        server.proc.wait(timeout=GRACEFUL_SHUTDOWN_S + HARD_EXIT_MARGIN_S + 10)
        ended = time.monotonic() - start
        planner.join(timeout=10)
        closed, _ = read_until_closed(stuck, 5)
        stuck.close()
        log = server.log_text()
    print(f"\nworkers={workers}: SIGTERM to exit {ended:.2f} s, plan in flight: {answer}")
    assert ended <= GRACEFUL_SHUTDOWN_S + 2.0
    assert answer == [200]
    assert closed is not None
    assert "timeout graceful shutdown exceeded" in log
    # The workers were joined; multiprocessing's resource tracker follows at its EOF.
    _wait(lambda: not any(_running(c) for c in children), 5, f"{children} exit")


STUCK_APP = """
import asyncio, contextlib, sys, time
from fastapi import FastAPI
import service.runtime.server as srv
import service.runtime.shutdown as shutdown

shutdown.HARD_EXIT_MARGIN_S = 2.0
port, kind, stuck = int(sys.argv[1]), sys.argv[2], sys.argv[3]

@contextlib.asynccontextmanager
async def lifespan(app):
    yield
    if stuck == "lifespan":
        time.sleep(60)  # e.g. joining an executor whose work does not end

app = FastAPI(lifespan=lifespan)

@app.get("/block")
def block() -> dict[str, str]:
    time.sleep(60)  # a sync route: runs in a worker thread that cancellation cannot stop
    return {}

@app.get("/healthz")
def healthz() -> dict[str, str]:
    return {"status": "ok"}

config = srv.ServerConfig(app, header_timeout=5, body_timeout=5, port=port,
                          http=srv.DeadlineHttpProtocol, timeout_graceful_shutdown=1)
server = srv.BoundedServer(config) if kind == "bounded" else srv.uvicorn.Server(config)
server.run()
"""
STUCK_GRACEFUL_S = 1.0
STUCK_MARGIN_S = 2.0


@pytest.mark.parametrize("stuck", ["route", "lifespan"])
@pytest.mark.parametrize("kind", ["bounded", "plain"])
def test_shutdown_is_bounded_with_stuck_work(tmp_path: Path, kind: str, stuck: str) -> None:
    """A sync route blocked in its thread: uvicorn's graceful bound (1 s here) suffices,
    BoundedServer or not. A lifespan shutdown that blocks: only BoundedServer ends (hard,
    status 1) after the margin (2 s here); the plain uvicorn case documents why (it would
    fail if uvicorn ever bounded this itself)."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log_path = tmp_path / "stuck.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", STUCK_APP, str(port), kind, stuck],
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    bound = STUCK_GRACEFUL_S + STUCK_MARGIN_S + 1.5
    ended: float | None = None
    try:
        wait_healthy(url, proc, log_path)
        with connect(url) as sock:
            sock.sendall(b"GET /block HTTP/1.1\r\nHost: t\r\n\r\n")
            time.sleep(0.3)
            start = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=bound)
                ended = time.monotonic() - start
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)  # nothing graceful is left to wait for
    finally:
        stop_server(proc)
    print(f"\n{kind}, stuck {stuck}: SIGTERM to exit {ended} s (status {proc.returncode})")
    if stuck == "route":
        assert ended is not None and ended <= STUCK_GRACEFUL_S + 1.0
        assert proc.returncode == -signal.SIGTERM
    elif kind == "bounded":
        assert ended is not None and STUCK_GRACEFUL_S + STUCK_MARGIN_S <= ended <= bound
        assert proc.returncode == 1
        assert "exiting hard" in log_path.read_text()
    else:
        assert ended is None
