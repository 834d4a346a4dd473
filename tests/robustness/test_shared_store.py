"""Replicas sharing one Redis store: real ``python -m service`` processes, a real redis-server.

- two services (different HOLOPLAN_PORT, the same HOLOPLAN_STORE_URL): a plan POSTed to
  one is served byte-identical (response, log, ranges) by the other;
- kill -9 of a service mid-write: every plan acknowledged before is still stored intact;
- Redis SIGKILLed mid-load with ``appendonly yes``/``appendfsync always`` and restarted:
  no acknowledged plan is lost; meanwhile POSTs are 200 with ``log_url`` null (or 503
  busy), never a 5xx else; GETs are 503 ``store_unavailable``; /healthz says
  ``store: unavailable``, then ``ok`` again without a restart of the service (within the
  circuit breaker's cool-down, ``COOLDOWN_S``, of Redis being back).

Loopback only; each test bounded well under 60 s. ``python tests/robustness/test_shared_store.py``
measures POST /plan with the Redis store against the file store (docs/deployment.md).
"""

from __future__ import annotations

import os
import random
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

if __name__ == "__main__":  # run as a script: the repository on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from service.store.breaker import COOLDOWN_S
from service.store.redis_store import RedisPlanStore
from tests.robustness.load import run_server
from tests.service.test_redis_store import REDIS_SERVER, RedisServer, redis_server

pytestmark = [
    pytest.mark.faults,
    pytest.mark.skipif(
        REDIS_SERVER is None,
        reason="the redis-server binary is not installed (apt-get install redis-server; "
        ".ci/run installs it)",
    ),
]

TIMEOUT = httpx.Timeout(30.0, connect=5.0)


def chained(n: int, *, sample_rate: float = 10.0) -> dict[str, Any]:
    """A distinct chained-form request per ``n``."""
    return {
        "system": "chained_form",
        "start": [0, 0, 0],
        "goal": [1 + n * 1e-3, 1, 1],
        "duration": 4.0,
        "sample_rate": sample_rate,
    }


def env_of(server: RedisServer) -> dict[str, str]:
    """A service's environment for the shared store."""
    return {"HOLOPLAN_STORE_URL": server.url, "HOLOPLAN_PLANNING_WORKERS": "2"}


def test_a_plan_posted_to_one_replica_is_served_identically_by_the_other(
    tmp_path: Path,
) -> None:
    with (
        redis_server(tmp_path / "redis") as redis,
        run_server(tmp_path, store=tmp_path / "a", workers=1, env=env_of(redis)) as a,
        run_server(tmp_path, store=tmp_path / "b", workers=1, env=env_of(redis)) as b,
        httpx.Client(timeout=TIMEOUT) as client,
    ):
        for n in range(4):
            posted = client.post(f"{a.url}/plan", json=chained(n, sample_rate=200.0))
            assert posted.status_code == 200, posted.text
            body = posted.json()
            assert body["log_url"], "stored with its log"
            pid = body["id"]
            got = client.get(f"{b.url}/plans/{pid}")
            assert got.status_code == 200 and got.content == posted.content
            log_a = client.get(f"{a.url}{body['log_url']}")
            log_b = client.get(f"{b.url}{body['log_url']}")
            assert log_a.status_code == log_b.status_code == 200
            assert log_a.content == log_b.content and log_a.content.startswith(b"\x89MCAP")
            part = client.get(f"{b.url}{body['log_url']}", headers={"Range": "bytes=10-99"})
            assert part.status_code == 206 and part.content == log_a.content[10:100]
            again = client.post(f"{b.url}/plan", json=chained(n, sample_rate=200.0))
            assert again.content == posted.content  # from the store, identical
        for server in (a, b):
            health = client.get(f"{server.url}/healthz").json()
            assert health["status"] == "ok" and health["store"] == "ok"
        assert "Traceback" not in a.log_text() + b.log_text()


def test_kill_9_of_a_service_mid_write_loses_nothing_stored(tmp_path: Path) -> None:
    acked: dict[str, bytes] = {}
    with redis_server(tmp_path / "redis") as redis:
        with run_server(tmp_path, store=tmp_path / "a", workers=1, env=env_of(redis)) as a:
            stop = threading.Event()

            def post(worker: int) -> None:
                with httpx.Client(timeout=TIMEOUT) as client:
                    n = worker * 10_000
                    while not stop.is_set():
                        n += 1
                        try:
                            r = client.post(f"{a.url}/plan", json=chained(n, sample_rate=2000.0))
                        except httpx.HTTPError:
                            return  # the kill cut it
                        if r.status_code == 200 and r.json()["log_url"]:
                            acked[r.json()["id"]] = r.content

            threads = [threading.Thread(target=post, args=(w,)) for w in range(3)]
            for t in threads:
                t.start()
            time.sleep(random.uniform(3.0, 5.0))
            os.killpg(a.proc.pid, signal.SIGKILL)  # supervisor and worker, mid-write
            stop.set()
            for t in threads:
                t.join(timeout=40)
        assert len(acked) >= 3, "the load stored plans before the kill"
        store = RedisPlanStore(redis.url, max_bytes=10**12)
        for pid, body in acked.items():
            assert store.get_response(pid) == body
            assert store.get_request(pid) is not None  # verified against its sha256
        # Nothing half-written anywhere: every stored plan verifies, request and response,
        # and so does its log if one was rendered (on its first GET) and stored.
        for member in redis.client().zrange("holoplan:recency", 0, -1):
            pid = member.decode()
            assert store.get_response(pid) is not None
            assert store.get_request(pid) is not None
            store.get_artefact(pid, "log.mcap")  # None or verified, never CorruptPlanError
        with (
            run_server(tmp_path, store=tmp_path / "b", workers=1, env=env_of(redis)) as b,
            httpx.Client(timeout=TIMEOUT) as client,
        ):
            for pid, body in list(acked.items())[:5]:
                assert client.get(f"{b.url}/plans/{pid}").content == body


def test_redis_restarted_mid_load_loses_no_acknowledged_plan(tmp_path: Path) -> None:
    acked: dict[str, bytes] = {}
    statuses: list[tuple[float, int, bool]] = []
    """(time, status, stored) of every POST."""
    health: list[tuple[float, str]] = []
    gets: list[tuple[float, int, str]] = []
    stop = threading.Event()
    with (
        redis_server(tmp_path / "redis", persistent=True) as redis,
        run_server(tmp_path, store=tmp_path / "a", workers=1, env=env_of(redis)) as a,
    ):

        def post(worker: int) -> None:
            with httpx.Client(timeout=TIMEOUT) as client:
                n = worker * 10_000
                while not stop.is_set():
                    n += 1
                    r = client.post(f"{a.url}/plan", json=chained(n, sample_rate=100.0))
                    stored = r.status_code == 200 and bool(r.json()["log_url"])
                    statuses.append((time.monotonic(), r.status_code, stored))
                    if stored:
                        acked[r.json()["id"]] = r.content
                    elif r.status_code == 200 and acked:
                        pid = next(iter(acked))
                        g = client.get(f"{a.url}/plans/{pid}")
                        gets.append((time.monotonic(), g.status_code, g.json().get("code", "")))

        def watch() -> None:
            with httpx.Client(timeout=TIMEOUT) as client:
                while not stop.is_set():
                    h = client.get(f"{a.url}/healthz")
                    assert h.status_code == 200
                    health.append((time.monotonic(), h.json()["store"]))
                    time.sleep(0.1)

        threads = [threading.Thread(target=post, args=(w,)) for w in range(2)]
        threads.append(threading.Thread(target=watch))
        for t in threads:
            t.start()
        time.sleep(2.0)
        killed = time.monotonic()
        redis.kill()
        time.sleep(3.0)
        restarted = time.monotonic()
        redis.start()  # same port, same directory: it loads its AOF
        time.sleep(COOLDOWN_S + 3.0)  # the breaker tries Redis again within its cool-down
        stop.set()
        for t in threads:
            t.join(timeout=40)
        log = a.log_text()
        # Kill it once more (no shutdown save), reload the AOF: every plan acknowledged,
        # before the first kill or after the restart, is there, intact.
        redis.kill()
        redis.start()
        store = RedisPlanStore(redis.url, max_bytes=10**12)
        lost = [pid for pid, body in acked.items() if store.get_response(pid) != body]
        assert not lost, f"{len(lost)} of {len(acked)} acknowledged plans lost"
        assert all(store.get_request(pid) is not None for pid in acked)

    assert not any(t.is_alive() for t in threads)
    codes = {s for _, s, _ in statuses}
    assert codes <= {200, 503}, f"statuses seen: {codes}"
    during = [(s, stored) for t, s, stored in statuses if killed + 0.5 < t < restarted]
    assert during and all(not stored for _, stored in during), "no log_url while Redis is down"
    assert any(s == 200 for s, _ in during), "plans are still answered while Redis is down"
    assert any(stored for t, _, stored in statuses if t > restarted + 1.5), "stored again"
    assert any(stored for t, _, stored in statuses if t < restarted + COOLDOWN_S + 1.5), (
        "stored again within the breaker's cool-down"
    )
    assert any(code == 503 and reason == "store_unavailable" for _, code, reason in gets)
    states = [s for _, s in health]
    assert "unavailable" in states, states
    down = states.index("unavailable")
    assert "ok" in states[:down] and "ok" in states[down:], states
    assert "Traceback" not in log
    print(
        f"{len(acked)} plans acknowledged, none lost; {len(during)} POSTs while Redis was "
        f"down, all without log_url; statuses {sorted(codes)}"
    )


# -- POST /plan latency, Redis store against file store (docs/deployment.md) -------------


def measure(plans: int = 100) -> dict[str, tuple[float, float]]:
    """Median and p99 (ms) of POST /plan of ``plans`` distinct chained plans per store."""
    results: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        with (
            redis_server(work / "redis", persistent=True) as redis,
            run_server(work, store=work / "file", workers=1) as file_server,
            run_server(work, store=work / "unused", workers=1, env=env_of(redis)) as redis_srv,
            httpx.Client(timeout=TIMEOUT) as client,
        ):
            for server in (file_server, redis_srv):
                client.post(f"{server.url}/plan", json=chained(-1))  # warm up
            times: dict[str, list[float]] = {"file": [], "redis": []}
            for n in range(plans):  # interleaved, so both see the same machine load
                for name, server in (("file", file_server), ("redis", redis_srv)):
                    t0 = time.perf_counter()
                    r = client.post(f"{server.url}/plan", json=chained(n, sample_rate=100.0))
                    times[name].append((time.perf_counter() - t0) * 1000)
                    assert r.status_code == 200 and r.json()["log_url"]
            for name, values in times.items():
                values.sort()
                p99 = values[min(len(values) - 1, int(0.99 * len(values)))]
                results[name] = (statistics.median(values), p99)
    return results


def test_post_latency_with_redis_is_close_to_the_file_store() -> None:
    results = measure(40)
    print(results)
    assert results["redis"][0] < results["file"][0] * 3 + 20


if __name__ == "__main__":
    for store_name, (median, p99) in measure(100).items():
        print(f"{store_name}: median {median:.1f} ms, p99 {p99:.1f} ms")
