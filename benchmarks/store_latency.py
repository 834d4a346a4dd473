"""POST /plan with the Redis store against the file store, in the same run.

Two real ``python -m service`` (one worker each): one on a fresh file store, one on a
fresh ``redis-server`` (loopback, free port, ``--appendonly yes --appendfsync always``,
so an acknowledged plan is on disk) through ``HOLOPLAN_STORE_URL``. Distinct case A
requests (each planned, validated, logged and stored), one at a time, interleaved file /
Redis so both see the same machine load. Skipped (with the reason) without the
``redis-server`` binary.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmarks import load
from benchmarks.cases import Case
from benchmarks.server import Server, free_port
from benchmarks.service_load import DistinctBodies
from benchmarks.timing import percentile, summarize

START_SECONDS = 10.0
"""Longest wait for redis-server to answer PING."""


@contextlib.contextmanager
def redis_server(workdir: Path) -> Iterator[str]:
    """A persistent redis-server on a free loopback port; yields its store URL."""
    binary = shutil.which("redis-server")
    if binary is None:
        raise FileNotFoundError("redis-server")
    import redis

    port = free_port()
    args = [
        binary,
        "--port", str(port),
        "--bind", "127.0.0.1",
        "--dir", str(workdir),
        "--save", "",
        "--maxmemory-policy", "noeviction",
        "--daemonize", "no",
        "--appendonly", "yes",
        "--appendfsync", "always",
    ]  # fmt: skip
    with (workdir / "redis.log").open("wb") as log:
        proc = subprocess.Popen(
            args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
    try:
        client = redis.Redis(host="127.0.0.1", port=port, socket_timeout=5)
        deadline = time.monotonic() + START_SECONDS
        while True:
            with contextlib.suppress(redis.exceptions.RedisError):
                if client.ping():
                    break
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = (workdir / "redis.log").read_text(errors="replace")[-1000:]
                raise RuntimeError(f"redis-server did not start: {tail}")
            time.sleep(0.05)
        client.close()
        yield f"redis://127.0.0.1:{port}/0"
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def measure(case: Case, *, plans: int, warmup: int = 3) -> dict[str, Any]:
    """Median and p99 of POST /plan (distinct ``case`` requests) per store."""
    if shutil.which("redis-server") is None:
        return {"skipped": "the redis-server binary is not installed"}
    distinct = DistinctBodies(case)
    times: dict[str, list[float]] = {"file": [], "redis": []}
    missing_log = {"file": 0, "redis": 0}
    with (
        tempfile.TemporaryDirectory(prefix="holoplan-bench-redis-") as tmp,
        redis_server(Path(tmp)) as url,
        Server(workers=1) as file_server,
        Server(workers=1, env={"HOLOPLAN_STORE_URL": url}) as redis_srv,
    ):
        servers = (("file", file_server), ("redis", redis_srv))
        for _ in range(warmup):
            for _name, server in servers:
                load.fetch(server.port, "POST", "/plan", distinct.next_body())
        for _ in range(plans):
            for name, server in servers:
                reply, seconds = load.fetch(server.port, "POST", "/plan", distinct.next_body())
                if reply.status != 200:
                    raise RuntimeError(f"POST /plan ({name} store) answered {reply.status}")
                if b'"log_url":null' in reply.body:
                    missing_log[name] += 1
                times[name].append(seconds)
    out: dict[str, Any] = {
        "case": case.name,
        "plans": plans,
        "workers": 1,
        "redis_config": "appendonly yes, appendfsync always",
        "not_stored": missing_log,
    }
    for name, values in times.items():
        ordered = sorted(values)
        out[name] = {
            "latency": summarize(values).as_dict(),
            "p99": percentile(ordered, 99),
        }
    out["redis_over_file_median"] = (
        out["redis"]["latency"]["median"] / out["file"]["latency"]["median"]
    )
    return out
