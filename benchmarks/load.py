"""A small closed-loop HTTP/1.1 load driver on asyncio streams (keep-alive, loopback only).

``concurrency`` connections each send a request, wait for the whole response, and send
the next, until ``count`` requests are done or ``seconds`` have passed (both bounds
always apply). Latency is measured per request from writing it to having read the whole
body. No HTTP library sits in the measured path: the client parses only the status line
and Content-Length, which is what uvicorn sends for these routes.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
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
) -> dict[str, Any]:
    counter = itertools.count()
    latencies: list[float] = []
    statuses: dict[int, int] = {}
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

    async def client(conn: Connection) -> None:
        while time.perf_counter() < deadline:
            i = next(counter)
            if i >= count:
                break
            method, path, body = make(i)
            t0 = time.perf_counter()
            reply = await conn.send(method, path, body)
            latencies.append(time.perf_counter() - t0)
            statuses[reply.status] = statuses.get(reply.status, 0) + 1
            sizes.append(len(reply.body))

    try:
        await asyncio.gather(*(client(c) for c in conns))
        wall = time.perf_counter() - t_start
    finally:
        for conn in conns:
            await conn.close()
    lat = sorted(latencies)
    return {
        "concurrency": concurrency,
        "requests": len(lat),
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
) -> dict[str, Any]:
    """Closed-loop load: at most ``count`` requests and about ``seconds`` of wall time.

    Connection ``k`` opens ``k * stagger`` seconds after the first (see :data:`STAGGER`);
    the clock starts when all are open. ``latencies_in_order`` (completion order) is for
    the caller to digest; it is not meant for the JSON report.
    """
    return asyncio.run(_run(port, make, concurrency, count, seconds, stagger))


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
