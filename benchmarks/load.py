"""A small closed-loop HTTP/1.1 load driver on asyncio streams (keep-alive, loopback only).

``concurrency`` connections each send a request, wait for the whole response, and send
the next, until ``count`` requests are done or ``seconds`` have passed (both bounds
always apply). Latency is measured per request from writing it to having read the whole
body. No HTTP library sits in the measured path: the client parses only the status line
and Content-Length, which is what uvicorn sends for these routes.

Also: :func:`probe_healthz`, a blocking /healthz prober meant for a process of its own
(``python -m benchmarks.load probe PORT INTERVAL``), and :func:`wrk`, which runs the
``wrk`` load generator, with :func:`wrk_summary` to read its output.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.timing import percentile, summarize

STAGGER = 0.02
"""s between opening two connections of a run. Opened at the same instant, they are all
accepted by whichever uvicorn worker wakes first (measured here: at concurrency 8 one
worker did all the work and the other idled); opened apart, they spread over the workers.
The clock starts once all are open."""
Request = tuple[str, str, bytes | None]
"""(method, path, JSON body or None)."""
HOST = "127.0.0.1"
REPO = Path(__file__).resolve().parent.parent
LIMIT = asyncio.LimitOverrunError
"""A response head longer than the reader's limit (a failure of the request)."""


@dataclass(frozen=True)
class Reply:
    """Status, headers (lower-case names) and body of one response."""

    status: int
    headers: dict[str, str]
    body: bytes


class Connection:
    """One keep-alive connection to ``127.0.0.1:port``."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        """Connect."""
        self.reader, self.writer = await asyncio.open_connection(HOST, self.port, limit=1 << 20)

    async def close(self) -> None:
        """Close the socket."""
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(OSError):
                await self.writer.wait_closed()

    async def send(self, method: str, path: str, body: bytes | None = None) -> Reply:
        """One request and its complete response."""
        assert self.reader is not None and self.writer is not None
        head = f"{method} {path} HTTP/1.1\r\nHost: {HOST}:{self.port}\r\n"
        if body is not None:
            head += f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n"
        self.writer.write(head.encode() + b"\r\n" + (body or b""))
        raw = await self.reader.readuntil(b"\r\n\r\n")
        lines = raw.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        headers = {}
        for line in lines[1:]:
            if line:
                k, _, v = line.partition(":")
                headers[k.strip().lower()] = v.strip()
        if "content-length" not in headers:
            raise RuntimeError(f"response without Content-Length: {headers}")
        data = await self.reader.readexactly(int(headers["content-length"]))
        return Reply(status, headers, data)


def json_request(method: str, path: str, value: Any | None = None) -> Request:
    """A request tuple with ``value`` serialised compactly."""
    body = None if value is None else json.dumps(value, separators=(",", ":")).encode()
    return (method, path, body)


async def _run(
    port: int,
    make: Callable[[int], Request],
    concurrency: int,
    count: int,
    seconds: float,
    stagger: float,
    timeout: float | None,
    count_errors: bool,
) -> dict[str, Any]:
    counter = itertools.count()
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    errors: dict[str, int] = {}
    sizes: list[int] = []
    conns = []
    for k in range(concurrency):  # staggered, see STAGGER
        if k:
            await asyncio.sleep(stagger)
        conn = Connection(port)
        await conn.open()
        conns.append(conn)
    t_start = time.perf_counter()
    deadline = t_start + seconds

    async def client(slot: int) -> None:
        while time.perf_counter() < deadline:
            i = next(counter)
            if i >= count:
                break
            method, path, body = make(i)
            t0 = time.perf_counter()
            try:
                reply = await asyncio.wait_for(conns[slot].send(method, path, body), timeout)
            except (OSError, EOFError, TimeoutError, RuntimeError, ValueError, LIMIT) as exc:
                if not count_errors:
                    raise
                name = type(exc).__name__
                errors[name] = errors.get(name, 0) + 1
                await conns[slot].close()  # its state is unknown: start a fresh one
                conns[slot] = Connection(port)
                with contextlib.suppress(OSError):
                    await conns[slot].open()
                continue
            latencies.append(time.perf_counter() - t0)
            statuses[reply.status] = statuses.get(reply.status, 0) + 1
            sizes.append(len(reply.body))

    try:
        await asyncio.gather(*(client(k) for k in range(concurrency)))
        wall = time.perf_counter() - t_start
    finally:
        for conn in conns:
            await conn.close()
    lat = sorted(latencies)
    return {
        "concurrency": concurrency,
        "requests": len(lat),
        "sent": len(lat) + sum(errors.values()),
        "errors": errors,
        "count_bound": count,
        "seconds_bound": seconds,
        "wall_seconds": wall,
        "requests_per_second": len(lat) / wall if wall > 0 else float("nan"),
        "ok_per_second": statuses.get(200, 0) / wall if wall > 0 else float("nan"),
        "statuses": {str(k): v for k, v in sorted(statuses.items())},
        "latency": summarize(lat).as_dict() if lat else None,
        "p50": percentile(lat, 50),
        "p90": percentile(lat, 90),
        "p99": percentile(lat, 99),
        "response_bytes_median": sorted(sizes)[len(sizes) // 2] if sizes else 0,
        "latencies_in_order": latencies,
    }


def run(
    port: int,
    make: Callable[[int], Request],
    *,
    concurrency: int,
    count: int,
    seconds: float,
    stagger: float = STAGGER,
    timeout: float | None = None,
    count_errors: bool = False,
) -> dict[str, Any]:
    """Closed-loop load: at most ``count`` requests and about ``seconds`` of wall time.

    Connection ``k`` opens ``k * stagger`` seconds after the first (see :data:`STAGGER`);
    the clock starts when all are open. ``latencies_in_order`` (completion order) is for
    the caller to digest; it is not meant for the JSON report. ``timeout``: longest wait
    for one response, s (None: no bound). A request that fails (connection error,
    timeout, malformed response) raises, or with ``count_errors`` is counted in
    ``errors`` by exception type (``sent`` includes it) and its connection replaced.
    """
    return asyncio.run(
        _run(port, make, concurrency, count, seconds, stagger, timeout, count_errors)
    )


def fetch(port: int, method: str, path: str, body: bytes | None = None) -> tuple[Reply, float]:
    """One request on a fresh connection, and its latency in seconds."""

    async def once() -> tuple[Reply, float]:
        conn = Connection(port)
        await conn.open()
        try:
            t0 = time.perf_counter()
            reply = await conn.send(method, path, body)
            return reply, time.perf_counter() - t0
        finally:
            await conn.close()

    return asyncio.run(once())


def wrk(args: list[str], seconds: float) -> tuple[str, str]:
    """Run ``wrk`` (Debian's, on the PATH) with ``args`` in the repository; (its
    command line, its stdout). Raises RuntimeError if it fails."""
    done = subprocess.run(
        ["wrk", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=seconds + 60,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"wrk {' '.join(args)} failed: {done.stderr[-500:]}")
    return "wrk " + " ".join(args), done.stdout


def _wrk_seconds(text: str) -> float:
    """A wrk duration (``850.00us``, ``1.20ms``, ``2.00s``, ``1.00m``) in s."""
    m = re.fullmatch(r"([\d.]+)(us|ms|s|m)", text.strip())
    if not m:
        return float("nan")
    return float(m[1]) * {"us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0}[m[2]]


def wrk_summary(out: str) -> dict[str, Any]:
    """Requests, req/s, non-2xx, socket errors and latency percentiles of wrk's output."""
    total = re.search(r"(\d+) requests in ([\d.]+\w+)", out)
    rps = re.search(r"Requests/sec:\s+([\d.]+)", out)
    non2xx = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    sock = re.search(r"Socket errors: connect (\d+), read (\d+), write (\d+), timeout (\d+)", out)
    pct = {f"p{int(p)}": _wrk_seconds(v) for p, v in re.findall(r"^\s+(\d+)%\s+(\S+)$", out, re.M)}
    return {
        "requests": int(total[1]) if total else 0,
        "seconds": _wrk_seconds(total[2]) if total else float("nan"),
        "requests_per_second": float(rps[1]) if rps else float("nan"),
        "non_2xx": int(non2xx[1]) if non2xx else 0,
        "socket_errors": dict(
            zip(("connect", "read", "write", "timeout"), map(int, sock.groups()), strict=True)
        )
        if sock
        else {},
        "latency": pct,
    }


def _read_reply(sock: socket.socket, buf: bytearray) -> bytes:
    """One response (head and Content-Length body) from a blocking socket; its body."""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(65536)
        if not chunk:
            raise EOFError("connection closed")
        buf += chunk
    end = buf.index(b"\r\n\r\n") + 4
    status_line = bytes(buf[:end]).decode("latin-1").split("\r\n", 1)[0]
    head = bytes(buf[:end]).decode("latin-1").lower()
    if "content-length:" not in head:
        raise ValueError(f"no Content-Length: {status_line}")
    length = int(head.split("content-length:", 1)[1].split("\r\n", 1)[0])
    while len(buf) < end + length:
        chunk = sock.recv(65536)
        if not chunk:
            raise EOFError("connection closed")
        buf += chunk
    body = bytes(buf[end : end + length])
    del buf[: end + length]
    if not head.startswith("http/1.1 200"):
        raise RuntimeError(status_line)
    return body


def probe_healthz(port: int, interval: float, stop: threading.Event) -> dict[str, Any]:
    """GET /healthz every ``interval`` s on one keep-alive connection until ``stop``.

    Blocking sockets, meant for a process of its own (see :func:`main`), so that nothing
    else in the client delays a probe. Per probe: its latency, s; a failed one (error,
    non-200, 5 s without an answer) is counted in ``errors``, its wait kept among the
    latencies, and the connection reopened. Also the
    highest ``planning.queued`` and ``planning.running`` its answers reported.
    """
    latencies: list[float] = []
    errors: dict[str, int] = {}
    peaks = {"queued": 0, "running": 0}
    request = f"GET /healthz HTTP/1.1\r\nHost: {HOST}:{port}\r\n\r\n".encode()
    sock: socket.socket | None = None
    buf = bytearray()
    next_at = time.perf_counter()
    while not stop.is_set():
        t0 = time.perf_counter()
        try:
            if sock is None:
                sock = socket.create_connection((HOST, port), timeout=5.0)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                buf.clear()  # (a reconnect, after a failure, is timed with its probe)
            sock.sendall(request)
            body = _read_reply(sock, buf)
            latencies.append(time.perf_counter() - t0)
            planning = json.loads(body).get("planning") or {}
            for key in peaks:
                peaks[key] = max(peaks[key], int(planning.get(key, 0)))
        except (OSError, EOFError, RuntimeError, ValueError) as exc:
            latencies.append(time.perf_counter() - t0)  # a failure counts as its wait
            key = str(exc) if isinstance(exc, RuntimeError) else type(exc).__name__
            errors[key] = errors.get(key, 0) + 1
            if sock is not None:
                sock.close()
            sock = None
        next_at = max(next_at + interval, time.perf_counter())
        stop.wait(max(0.0, next_at - time.perf_counter()))
    if sock is not None:
        sock.close()
    return {"interval": interval, "latencies": latencies, "errors": errors, "peaks": peaks}


def main(argv: list[str]) -> int:
    """``python -m benchmarks.load probe PORT INTERVAL``: :func:`probe_healthz` until a
    line (or end of file) on stdin, then its result as one JSON line on stdout."""
    if len(argv) != 3 or argv[0] != "probe":
        print("usage: python -m benchmarks.load probe PORT INTERVAL", file=sys.stderr)
        return 2
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
    result = probe_healthz(int(argv[1]), float(argv[2]), stop)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
