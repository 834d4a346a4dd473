"""RedisPlanStore against a real redis-server on a free loopback port (mirrors test_store.py).

The server is started by the tests in a temporary directory (``--save ''``, no AOF, unless
a test needs persistence) and stopped after them. Skipped only when the ``redis-server``
binary is missing (.ci/run installs it, so CI never skips).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import redis

from service.store import (
    Breaker,
    CorruptPlanError,
    InvalidPlanIdError,
    PlanStore,
    StoreAccountingError,
    StoreError,
    StoreFullError,
    StoreUnavailableError,
    open_store,
    redis_records,
    redis_store,
)
from service.store.redis_records import BLOCK_BYTES, ArtefactManifest
from service.store.redis_store import HEALTH_TTL_S, RedisPlanStore
from tests.robustness.load import free_port

REDIS_SERVER = shutil.which("redis-server")
needs_redis = pytest.mark.skipif(
    REDIS_SERVER is None,
    reason="the redis-server binary is not installed (apt-get install redis-server; "
    ".ci/run installs it)",
)
pytestmark = needs_redis

BIG = 10**12
"""A bound no test reaches."""
START_S = 10.0
"""Bound on redis-server answering PING after it is started."""


@dataclass
class RedisServer:
    """A ``redis-server`` on 127.0.0.1:``port`` with its files in ``workdir``."""

    workdir: Path
    port: int = field(default_factory=free_port)
    persistent: bool = False
    """appendonly yes, appendfsync always."""
    extra: list[str] = field(default_factory=list)
    proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        """The URL a store connects to."""
        return f"redis://127.0.0.1:{self.port}/0"

    def client(self) -> redis.Redis:
        """A client of this server (for the tests' own inspection and damage)."""
        return redis.Redis(host="127.0.0.1", port=self.port, socket_timeout=5)

    def start(self) -> None:
        """Start it (again, on the same port and directory) and wait for PING."""
        assert REDIS_SERVER is not None
        persistence = (
            ["--appendonly", "yes", "--appendfsync", "always"]
            if self.persistent
            else ["--appendonly", "no"]
        )
        args = [
            REDIS_SERVER,
            "--port", str(self.port),
            "--bind", "127.0.0.1",
            "--dir", str(self.workdir),
            "--save", "",
            "--maxmemory-policy", "noeviction",
            "--daemonize", "no",
            *persistence,
            *self.extra,
        ]  # fmt: skip
        log = (self.workdir / "redis.log").open("ab")
        self.proc = subprocess.Popen(
            args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        log.close()
        deadline = time.monotonic() + START_S
        while True:
            try:
                if self.client().ping():
                    return
            except redis.exceptions.RedisError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                tail = (self.workdir / "redis.log").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"redis-server did not start:\n{tail}")
            time.sleep(0.05)

    def kill(self) -> None:
        """SIGKILL it (no shutdown save) and wait."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        """SIGTERM it, SIGKILL it if it lingers."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.kill()


@contextlib.contextmanager
def redis_server(workdir: Path, *, persistent: bool = False) -> Iterator[RedisServer]:
    """A running redis-server in ``workdir``; stopped afterwards."""
    workdir.mkdir(parents=True, exist_ok=True)
    server = RedisServer(workdir, persistent=persistent)
    server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    with redis_server(tmp_path_factory.mktemp("redis")) as s:
        yield s


@pytest.fixture
def r(server: RedisServer) -> Iterator[redis.Redis]:
    client = server.client()
    client.flushall()
    client.config_set("maxmemory", 0)
    yield client
    client.config_set("maxmemory", 0)
    client.close()


@pytest.fixture
def store(server: RedisServer, r: redis.Redis) -> Iterator[RedisPlanStore]:
    s = RedisPlanStore(server.url, max_bytes=BIG)
    yield s
    s.close()


def plan_id(n: int | str) -> str:
    """A well-formed id derived from ``n``."""
    return hashlib.sha256(str(n).encode()).hexdigest()


def request_of(pid: str, size: int = 32) -> bytes:
    """Deterministic canonical request bytes for ``pid``."""
    return json.dumps({"request": pid, "pad": "r" * size}).encode()


def response_of(pid: str, size: int = 64) -> bytes:
    """Deterministic response bytes for ``pid``."""
    return json.dumps({"plan_id": pid, "pad": "x" * size}).encode()


def log_of(pid: str, size: int = 256) -> bytes:
    """Deterministic binary log bytes for ``pid``."""
    seed = hashlib.sha256(pid.encode()).digest()
    return (seed * (size // len(seed) + 1))[:size]


LOG = "log.mcap"


def put_plan(s: RedisPlanStore, pid: str, *, size: int = 64, log: int | None = 256) -> None:
    """Put ``pid``'s plan, then (``log`` not None) its log of ``log`` bytes as an artefact."""
    s.put(pid, request_of(pid), response_of(pid, size))
    if log is not None:
        assert s.put_artefact(pid, LOG, log_of(pid, log))


def key(pid: str, part: str) -> str:
    """The documented key of one of a plan's parts."""
    return f"holoplan:plan:{{{pid}}}:{part}"


def plan_keys(r: redis.Redis) -> dict[str, int]:
    """Every plan key and its length (the ground truth of the bound)."""
    return {k.decode(): int(r.strlen(k)) for k in r.scan_iter("holoplan:plan:*")}


def flip(r: redis.Redis, k: str, at: int) -> None:
    """Flip one bit of the value at ``k`` in place (same length)."""
    byte = r.getrange(k, at, at)
    r.setrange(k, at, bytes([byte[0] ^ 0x01]))


def fetched_keys(monkeypatch: pytest.MonkeyPatch, store: RedisPlanStore) -> list[str]:
    """The keys whose values the store fetches from now on (GET, MGET, GETRANGE)."""
    keys: list[str] = []
    client = store._redis
    real_get, real_mget, real_getrange = client.get, client.mget, client.getrange

    def get(name: str) -> Any:
        keys.append(name)
        return real_get(name)

    def mget(names: list[str]) -> Any:
        keys.extend(names)
        return real_mget(names)

    def getrange(name: str, start: int, end: int) -> Any:
        keys.append(name)
        return real_getrange(name, start, end)

    monkeypatch.setattr(client, "get", get)
    monkeypatch.setattr(client, "mget", mget)
    monkeypatch.setattr(client, "getrange", getrange)
    return keys


# -- round trip ------------------------------------------------------------------------


def test_round_trip(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id(1)
    store.put(pid, request_of(pid), response_of(pid))
    assert store.get_request(pid) == request_of(pid)
    assert store.get_response(pid) == response_of(pid)
    with store.open_response(pid) as reader:  # type: ignore[union-attr]
        assert reader.size == len(response_of(pid)) and reader.read(3, 4) == response_of(pid)[3:7]
    assert set(plan_keys(r)) == {key(pid, p) for p in ("request", "response", "manifest")}
    manifest = json.loads(r.get(key(pid, "manifest")) or b"")
    assert manifest["format"] == 2 and manifest["plan_id"] == pid
    assert manifest["request"] == {
        "sha256": hashlib.sha256(request_of(pid)).hexdigest(),
        "size": len(request_of(pid)),
    }
    assert manifest["response"]["sha256"] == hashlib.sha256(response_of(pid)).hexdigest()
    assert manifest["response"]["blocks"] == [hashlib.sha256(response_of(pid)).hexdigest()]
    assert store.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}


def test_round_trip_with_log(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("log")
    store.put(pid, request_of(pid), response_of(pid))
    assert store.get_artefact(pid, LOG) is None and store.open_artefact(pid, LOG) is None
    assert store.put_artefact(pid, LOG, log_of(pid))
    assert store.get_artefact(pid, LOG) == log_of(pid)
    with store.open_artefact(pid, LOG) as reader:  # type: ignore[union-attr]
        assert reader.size == 256 and reader.read(250) == log_of(pid)[250:]
    artefacts = json.loads(r.get(key(pid, "artefacts")) or b"")
    assert artefacts["artefacts"][LOG]["blocks"] == [hashlib.sha256(log_of(pid)).hexdigest()]
    assert store.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}


def test_empty_parts_and_empty_log(store: RedisPlanStore) -> None:
    pid = plan_id("empty")
    store.put(pid, b"", b"")
    assert store.get_request(pid) == b"" and store.get_response(pid) == b""
    assert store.put_artefact(pid, LOG, b"")
    assert store.get_artefact(pid, LOG) == b""
    with store.open_artefact(pid, LOG) as reader:  # type: ignore[union-attr]
        assert reader.size == 0 and reader.read() == b""


def test_get_request_and_artefacts_do_not_fetch_the_response(
    store: RedisPlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("no-response")
    put_plan(store, pid, size=3 * BLOCK_BYTES)
    keys = fetched_keys(monkeypatch, store)
    assert store.get_request(pid) == request_of(pid)
    assert store.get_artefact(pid, LOG) == log_of(pid)
    store.open_artefact(pid, LOG).close()  # type: ignore[union-attr]
    assert keys and key(pid, "response") not in keys


def test_re_put_keeps_the_artefacts_and_drops_a_log_of_the_old_layout(
    store: RedisPlanStore, r: redis.Redis
) -> None:
    pid = plan_id("re-put")
    put_plan(store, pid)
    r.set(key(pid, "log"), b"an old log")  # as the layout before left it, counted
    r.incrby("holoplan:bytes", len(b"an old log"))
    store.put(pid, request_of(pid), response_of(pid))
    assert store.get_artefact(pid, LOG) == log_of(pid)
    assert not r.exists(key(pid, "log"))
    assert store.stats()["bytes"] == sum(plan_keys(r).values())


def test_unknown_id_is_none_and_creates_nothing(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("unknown")
    assert store.get_request(pid) is None
    assert store.get_response(pid) is None
    assert store.open_response(pid) is None
    assert store.get_artefact(pid, "figure.png") is None
    assert store.open_artefact(pid, LOG) is None
    assert store.put_artefact(pid, LOG, b"log") is False
    assert store.delete(pid) is False
    assert not plan_keys(r)


@pytest.mark.parametrize("bad_id", ["", "abc", "A" * 64, "../" + "0" * 61, "0" * 63 + "\n"])
def test_malformed_id_is_refused_before_talking_to_redis(bad_id: str) -> None:
    nowhere = RedisPlanStore(f"redis://127.0.0.1:{free_port()}/0", max_bytes=BIG)
    for call in (
        lambda: nowhere.put(bad_id, b"{}", b"{}"),
        lambda: nowhere.get_request(bad_id),
        lambda: nowhere.get_response(bad_id),
        lambda: nowhere.open_response(bad_id),
        lambda: nowhere.delete(bad_id),
        lambda: nowhere.put_artefact(bad_id, "figure.png", b"x"),
        lambda: nowhere.get_artefact(bad_id, LOG),
        lambda: nowhere.open_artefact(bad_id, LOG),
    ):
        with pytest.raises(InvalidPlanIdError):
            call()


def test_errors_share_a_base() -> None:
    assert issubclass(StoreAccountingError, StoreUnavailableError)
    assert issubclass(StoreUnavailableError, StoreFullError)
    assert issubclass(StoreFullError, StoreError)


def test_max_bytes_must_be_positive(server: RedisServer) -> None:
    for bad in (0, -1, True, 1.5):
        with pytest.raises(ValueError, match="max_bytes"):
            RedisPlanStore(server.url, max_bytes=bad)  # type: ignore[arg-type]


# -- verification ----------------------------------------------------------------------


def read_of(s: RedisPlanStore, part: str) -> Any:
    """The whole read of ``part`` (request, response or the log)."""
    if part == LOG:
        return lambda pid: s.get_artefact(pid, LOG)
    return s.get_request if part == "request" else s.get_response


@pytest.mark.parametrize("part", ["request", "response", LOG])
@pytest.mark.parametrize("damage", ["flip", "truncate", "extend", "delete"])
def test_damaged_part_or_artefact_is_corrupt(
    server: RedisServer, store: RedisPlanStore, r: redis.Redis, part: str, damage: str
) -> None:
    pid = plan_id(9)
    put_plan(store, pid)
    k = key(pid, part)
    value = r.get(k) or b""
    if damage == "flip":
        flip(r, k, len(value) // 2)
    elif damage == "truncate":
        r.set(k, value[:-1])
    elif damage == "extend":
        r.append(k, b"\0")
    else:
        r.delete(k)
    fresh = RedisPlanStore(server.url, max_bytes=BIG)  # nothing verified yet
    with pytest.raises(CorruptPlanError, match=pid):
        read_of(fresh, part)(pid)
    if part != "request":
        with pytest.raises(CorruptPlanError, match=pid):
            fresh.open_artefact(pid, LOG) if part == LOG else fresh.open_response(pid)
    for other in {"request", "response", LOG} - {part}:
        assert read_of(fresh, other)(pid) is not None  # the intact ones still verify


@pytest.mark.parametrize(
    "manifest",
    [
        b"",
        b"not json",
        b"[]",
        b'{"format": 2}',
        b'{"format": 99, "log": null}',
        b"format 1",
    ],
)
def test_invalid_manifest_means_uncommitted(
    store: RedisPlanStore, r: redis.Redis, manifest: bytes
) -> None:
    pid = plan_id("bad-manifest")
    put_plan(store, pid)
    if manifest == b"format 1":  # the manifest of the layout before the plan's request
        manifest = json.dumps(
            {
                "format": 1,
                "plan_id": pid,
                "response": {"sha256": hashlib.sha256(response_of(pid)).hexdigest(), "size": 9},
                "log": None,
            }
        ).encode()
    r.set(key(pid, "manifest"), manifest)
    assert store.get_request(pid) is None
    assert store.get_response(pid) is None
    assert store.open_response(pid) is None
    assert store.get_artefact(pid, LOG) is None
    assert store.open_artefact(pid, LOG) is None
    assert store.put_artefact(pid, "figure.svg", b"<svg/>") is False


def test_invalid_artefacts_manifest_means_no_artefacts_and_is_rewritten(
    store: RedisPlanStore, r: redis.Redis
) -> None:
    pid = plan_id("bad-artefacts")
    put_plan(store, pid)
    damaged = b"{not json"
    r.incrby("holoplan:bytes", len(damaged) - int(r.strlen(key(pid, "artefacts"))))
    r.set(key(pid, "artefacts"), damaged)  # damaged in place, still counted
    assert store.get_artefact(pid, LOG) is None
    assert store.get_response(pid) == response_of(pid)
    assert store.put_artefact(pid, LOG, log_of(pid))
    assert store.get_artefact(pid, LOG) == log_of(pid)
    assert store.stats()["bytes"] == sum(plan_keys(r).values())


def test_manifest_of_another_id_is_not_a_commit(store: RedisPlanStore, r: redis.Redis) -> None:
    a, b = plan_id("a"), plan_id("b")
    store.put(a, b"{}", b"{}")
    r.set(key(b, "manifest"), r.get(key(a, "manifest")) or b"")
    r.set(key(b, "response"), b"{}")
    r.set(key(b, "request"), b"{}")
    assert store.get_response(b) is None
    assert store.get_request(b) is None


@pytest.mark.parametrize("part", ["response", LOG])
def test_range_reads_fetch_and_verify_only_the_blocks_they_cover(
    store: RedisPlanStore, monkeypatch: pytest.MonkeyPatch, server: RedisServer, part: str
) -> None:
    pid = plan_id(f"ranges-{part}")
    value = log_of(pid, size=3 * BLOCK_BYTES + 12345)
    if part == LOG:
        store.put(pid, b"{}", b"{}")
        assert store.put_artefact(pid, LOG, value)
    else:
        store.put(pid, b"{}", value)
    reader = RedisPlanStore(server.url, max_bytes=BIG)
    fetched: list[int] = []
    real = RedisPlanStore._getrange

    def getrange(self: RedisPlanStore, plan: str, name: str, start: int, end: int) -> bytes:
        assert name == part
        fetched.append(end - start + 1)
        return real(self, plan, name, start, end)

    def open_() -> Any:
        return reader.open_artefact(pid, LOG) if part == LOG else reader.open_response(pid)

    monkeypatch.setattr(RedisPlanStore, "_getrange", getrange)
    # The first open hashes the whole value; later opens read only the blocks they need.
    with open_() as first:
        assert first.size == len(value) and first.read(10, 5) == value[10:15]
    assert fetched == []
    for offset, length in [(0, 1), (BLOCK_BYTES - 1, 2), (len(value) - 7, 100), (5, None)]:
        opened = open_()
        assert opened is not None
        with opened:
            end = len(value) if length is None else min(len(value), offset + length)
            assert opened.read(offset, length) == value[offset:end]
    assert fetched == [BLOCK_BYTES, 2 * BLOCK_BYTES, len(value) - 3 * BLOCK_BYTES, len(value)]
    opened = open_()
    assert opened is not None
    assert opened.read(len(value), 10) == b"" and opened.read(0, 0) == b""
    with pytest.raises(ValueError):
        opened.read(-1, 2)
    opened.close()
    with pytest.raises(ValueError, match="closed"):
        opened.read(0, 1)


@pytest.mark.parametrize("part", ["response", LOG])
def test_damage_after_verification_is_found_by_the_read_of_its_block(
    store: RedisPlanStore, r: redis.Redis, part: str
) -> None:
    pid = plan_id(f"late-damage-{part}")
    value = log_of(pid, size=2 * BLOCK_BYTES + 10)
    store.put(pid, b"{}", value if part == "response" else b"{}")
    if part == LOG:
        assert store.put_artefact(pid, LOG, value)

    def open_() -> Any:
        return store.open_artefact(pid, LOG) if part == LOG else store.open_response(pid)

    open_().close()  # verified, remembered
    flip(r, key(pid, part), BLOCK_BYTES + 3)
    opened = open_()  # trusted: no full hash
    assert opened is not None
    assert opened.read(0, 100) == value[:100]  # block 0 is intact
    with pytest.raises(CorruptPlanError, match="block 1"):
        opened.read(BLOCK_BYTES, 10)
    with pytest.raises(CorruptPlanError):  # forgotten: the next open hashes it all
        open_()


@pytest.mark.parametrize("part", ["response", LOG])
def test_truncated_value_after_verification_is_not_served(
    store: RedisPlanStore, r: redis.Redis, part: str
) -> None:
    pid = plan_id(f"late-truncate-{part}")
    value = log_of(pid, size=BLOCK_BYTES + 10)
    store.put(pid, b"{}", value if part == "response" else b"{}")
    if part == LOG:
        assert store.put_artefact(pid, LOG, value)

    def open_() -> Any:
        return store.open_artefact(pid, LOG) if part == LOG else store.open_response(pid)

    open_().close()  # verified, remembered
    r.set(key(pid, part), value[:100])
    opened = open_()
    assert opened is not None
    with pytest.raises(CorruptPlanError):
        opened.read(BLOCK_BYTES, 5)


# -- bound and eviction ----------------------------------------------------------------


def plan_bytes(server: RedisServer, pid: str) -> int:
    """What one plan made by put_plan counts against the bound."""
    probe = RedisPlanStore(server.url, max_bytes=BIG, prefix="probe:")
    put_plan(probe, pid)
    size = probe.stats()["bytes"]
    probe.delete(pid)
    return size


@pytest.mark.parametrize("touched", [0, 1])
def test_eviction_is_least_recently_used(server: RedisServer, r: redis.Redis, touched: int) -> None:
    a, b, c = plan_id("a"), plan_id("b"), plan_id("c")
    s = RedisPlanStore(server.url, max_bytes=2 * plan_bytes(server, a) + 10)
    put_plan(s, a)
    time.sleep(0.01)
    put_plan(s, b)
    read = [a, b][touched]
    assert s.get_response(read) is not None  # now the most recently used
    put_plan(s, c)
    evicted = [b, a][touched]
    assert s.get_response(evicted) is None
    assert not any(evicted in k for k in plan_keys(r))  # every key of it, whole
    assert s.get_response(read) == response_of(read)
    assert s.get_artefact(c, LOG) == log_of(c)
    assert s.stats()["bytes"] == sum(plan_keys(r).values()) <= s.max_bytes


def test_total_stays_under_the_bound_and_agrees_with_the_keys(
    server: RedisServer, r: redis.Redis
) -> None:
    limit = 5 * plan_bytes(server, plan_id(0))
    s = RedisPlanStore(server.url, max_bytes=limit)
    for n in range(40):
        pid = plan_id(n)
        put_plan(s, pid, size=n * 7 % 200, log=n * 31 % 500)
        if n % 3 == 0:
            s.put_artefact(pid, "figure.svg", b"<svg>" * (n % 5))
        if n % 5 == 0:
            s.put(pid, request_of(pid), response_of(pid, size=n * 7 % 200))  # a re-put
        if n % 7 == 0:
            s.delete(plan_id(n - 1))
        stats = s.stats()
        assert stats["bytes"] == sum(plan_keys(r).values()) <= limit
        assert s.get_response(pid) == response_of(pid, size=n * 7 % 200)
    assert 2 <= stats["plans"] <= 40
    assert stats["plans"] == len({k.split("{")[1].split("}")[0] for k in plan_keys(r)})


def test_plan_larger_than_the_bound_is_kept_and_evicts_the_rest(
    server: RedisServer, r: redis.Redis
) -> None:
    s = RedisPlanStore(server.url, max_bytes=2000)
    small, big = plan_id("small"), plan_id("big")
    s.put(small, b"{}", b"x" * 100)
    s.put(big, b"{}", b"y" * 5000)
    assert s.get_response(small) is None
    assert s.get_response(big) == b"y" * 5000
    assert s.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}


def test_a_plan_of_the_old_layout_reads_as_absent_and_is_evicted_whole(
    server: RedisServer, r: redis.Redis
) -> None:
    old = plan_id("old-layout")
    values = {
        "response": response_of(old),
        "log": log_of(old),
        "figure.png": b"png",
        "manifest": json.dumps({"format": 1, "plan_id": old, "log": None}).encode(),
    }
    for part, value in values.items():
        r.set(key(old, part), value)
    r.zadd("holoplan:recency", {old: 1.0})  # the least recent
    r.set("holoplan:bytes", sum(len(v) for v in values.values()))
    s = RedisPlanStore(server.url, max_bytes=plan_bytes(server, plan_id("new")) + 10)
    assert s.get_response(old) is None and s.get_request(old) is None
    put_plan(s, plan_id("new"))
    assert not any(old in k for k in plan_keys(r))
    assert s.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}


def test_delete_removes_every_key(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("del")
    put_plan(store, pid)
    store.put_artefact(pid, "figure.png", b"png")
    assert store.delete(pid) is True
    assert not plan_keys(r)
    assert store.stats() == {"plans": 0, "bytes": 0}
    assert store.delete(pid) is False


def test_concurrent_puts_from_threads_keep_the_total_exact(
    server: RedisServer, r: redis.Redis
) -> None:
    limit = 12 * plan_bytes(server, plan_id(0))
    stores = [RedisPlanStore(server.url, max_bytes=limit) for _ in range(4)]
    errors: list[BaseException] = []

    def work(w: int) -> None:
        try:
            for n in range(40):
                pid = plan_id(n % 25)  # repeats overwrite with identical bytes
                stores[w].put(pid, request_of(pid), response_of(pid))
                stores[w].put_artefact(pid, LOG, log_of(pid, size=100 + n % 25))
                stores[w].get_response(plan_id((n + w) % 25))
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert stores[0].stats()["bytes"] == sum(plan_keys(r).values()) <= limit
    for n in range(25):
        pid = plan_id(n)
        got = stores[0].get_response(pid)
        assert got is None or got == response_of(pid)
        log = stores[0].get_artefact(pid, LOG)
        assert log is None or log == log_of(pid, size=len(log))


# -- a damaged running total -------------------------------------------------------------

TOTAL = "holoplan:bytes"


def corrupt_total(r: redis.Redis, damage: str) -> None:
    """Damage the running total as ``damage`` says."""
    if damage == "missing":
        r.delete(TOTAL)
    elif damage == "a list":
        r.delete(TOTAL)
        r.rpush(TOTAL, b"1")
    else:
        r.set(TOTAL, damage.encode())


DAMAGES = [
    "garbage",
    "",
    "-5",
    "1.5e3",
    " 12",
    "100000000000000",  # 10^14 B: more than the store and all Redis hold
    "99999999999999999999999",
    "missing",
    "a list",
]


def bounded_store(server: RedisServer, plans: int) -> RedisPlanStore:
    """A store bounded to about ``plans`` plans made by put_plan (with their logs)."""
    return RedisPlanStore(server.url, max_bytes=plans * plan_bytes(server, plan_id(0)) + 10)


@pytest.mark.parametrize("damage", DAMAGES)
@pytest.mark.parametrize("write", ["put", "put_artefact", "delete", "stats"])
def test_a_damaged_total_is_recounted_by_the_next_write_and_nothing_is_lost(
    server: RedisServer,
    r: redis.Redis,
    caplog: pytest.LogCaptureFixture,
    damage: str,
    write: str,
) -> None:
    s = bounded_store(server, 6)
    kept = [plan_id(f"kept-{n}") for n in range(4)]
    for pid in kept:
        put_plan(s, pid)
    before = {k: r.get(k) for k in plan_keys(r)}
    corrupt_total(r, damage)
    new = plan_id("new")
    with caplog.at_level("WARNING", logger="holoplan.store"):
        if write == "put":
            s.put(new, request_of(new), response_of(new))
        elif write == "put_artefact":
            assert s.put_artefact(kept[0], "figure.svg", b"<svg/>")
        elif write == "delete":
            assert s.delete(kept[-1])
            kept.pop()
        else:
            assert s.stats()["plans"] == len(kept)
    assert "recounted" in caplog.text and "running total" in caplog.text
    assert r.get(TOTAL) == str(sum(plan_keys(r).values())).encode()  # right again
    assert s.stats() == {"plans": r.zcard("holoplan:recency"), "bytes": sum(plan_keys(r).values())}
    for pid in kept:  # nothing stored was lost (the bound has room for them all)
        assert s.get_response(pid) == response_of(pid)
        assert s.get_artefact(pid, LOG) == log_of(pid)
    changed = key(kept[0], "artefacts") if write == "put_artefact" else None
    for k, value in before.items():  # byte for byte
        if any(pid in k for pid in kept) and k != changed:
            assert r.get(k) == value, k
    if write == "put":
        assert s.get_response(new) == response_of(new)
    caplog.clear()
    put_plan(s, plan_id("later"))  # and the next writes keep it exact, without a warning
    assert "recounted" not in caplog.text
    assert s.stats()["bytes"] == sum(plan_keys(r).values()) <= s.max_bytes


def test_a_total_gone_negative_is_recounted(server: RedisServer, r: redis.Redis) -> None:
    s = bounded_store(server, 6)
    a, b = plan_id("neg-a"), plan_id("neg-b")
    put_plan(s, a)
    put_plan(s, b)
    r.set(TOTAL, b"0")  # too low, yet valid: not found until it goes below zero
    assert s.delete(a)
    assert s.stats()["bytes"] == sum(plan_keys(r).values()) > 0
    assert s.get_response(b) == response_of(b)


def test_a_total_too_high_is_recounted_when_eviction_runs_out_of_plans(
    server: RedisServer, r: redis.Redis
) -> None:
    """Over the bound yet below what Redis holds: not found at once (it could be a bound
    just lowered), so it evicts too much; but found and fixed once no plan is left."""
    s = RedisPlanStore(server.url, max_bytes=3 * plan_bytes(server, plan_id(0)))
    for n in range(2):
        put_plan(s, plan_id(f"high-{n}"))
    used = int(r.info("memory")["used_memory"])
    r.set(TOTAL, str(used // 4).encode())
    last = plan_id("high-last")
    s.put(last, request_of(last), response_of(last))
    assert s.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}
    assert s.get_response(last) == response_of(last)


def test_a_lowered_bound_evicts_down_to_it_without_a_recount(
    server: RedisServer, r: redis.Redis, caplog: pytest.LogCaptureFixture
) -> None:
    one = plan_bytes(server, plan_id(0))
    s = RedisPlanStore(server.url, max_bytes=10 * one)
    for n in range(8):
        put_plan(s, plan_id(f"lowered-{n}"))
    lowered = RedisPlanStore(server.url, max_bytes=3 * one)
    with caplog.at_level("WARNING", logger="holoplan.store"):
        put_plan(lowered, plan_id("lowered-new"))
    assert "recounted" not in caplog.text
    assert lowered.stats()["bytes"] == sum(plan_keys(r).values()) <= 3 * one


def test_a_damaged_total_that_cannot_be_recounted_refuses_writes_loudly(
    server: RedisServer,
    r: redis.Redis,
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    monkeypatch.setattr(redis_store, "RECOUNT_MAX_PLANS", 2)  # as if the store were huge
    store = open_store(server.url, store_path=tmp_path, max_bytes=BIG)
    assert isinstance(store, Breaker)
    s = store.inner
    assert isinstance(s, RedisPlanStore)
    kept = [plan_id(f"over-{n}") for n in range(3)]
    for pid in kept:
        put_plan(s, pid)
    r.set(TOTAL, b"garbage")
    before = plan_keys(r)
    refused = plan_id("refused")
    with caplog.at_level("ERROR", logger="holoplan.store"):
        with pytest.raises(StoreAccountingError, match="garbage") as exc:
            store.put(refused, request_of(refused), response_of(refused))
        with pytest.raises(StoreAccountingError):
            store.put_artefact(kept[0], "figure.png", FIGURE)
    assert isinstance(exc.value, StoreUnavailableError) and not exc.value.unreachable
    assert "garbage" in caplog.text
    assert plan_keys(r) == before and r.get(TOTAL) == b"garbage"  # nothing written
    assert store.state == "closed"  # Redis answered: not a stall
    assert store.health()[1] == "store_unavailable"
    for pid in kept:  # reads go on
        assert store.get_response(pid) == response_of(pid)
    assert store.delete(kept[-1])  # and deletes, leaving the total to the recount
    assert r.get(TOTAL) == b"garbage"
    assert s.recount() == {"plans": 2, "bytes": sum(plan_keys(r).values())}
    store.put(refused, request_of(refused), response_of(refused))
    assert store.stats()["bytes"] == sum(plan_keys(r).values())
    assert s.recount()["bytes"] == sum(plan_keys(r).values())  # a valid one is unchanged
    assert store.health()[0]


# -- named artefacts -------------------------------------------------------------------

FIGURE = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4


def test_artefact_round_trip(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("fig")
    assert store.put_artefact(pid, "figure.png", FIGURE) is False  # no such plan
    assert not plan_keys(r)
    put_plan(store, pid)
    assert store.get_artefact(pid, "figure.png") is None
    assert store.put_artefact(pid, "figure.png", FIGURE)
    assert store.put_artefact(pid, "figure.svg", b"<svg/>")
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    assert store.get_artefact(pid, LOG) == log_of(pid)
    artefacts = json.loads(r.get(key(pid, "artefacts")) or b"")
    assert set(artefacts["artefacts"]) == {LOG, "figure.png", "figure.svg"}
    assert store.stats()["bytes"] == sum(plan_keys(r).values())
    store.put(pid, request_of(pid), response_of(pid))  # a re-put keeps them
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.put_artefact(pid, "figure.png", FIGURE[::-1])  # replaced, the rest kept
    assert store.get_artefact(pid, "figure.png") == FIGURE[::-1]
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    assert store.stats()["bytes"] == sum(plan_keys(r).values())


@pytest.mark.parametrize(
    "name", ["figure.jpg", "request", "response", "manifest", "artefacts", "log", ""]
)
def test_unknown_artefact_names_are_refused(store: RedisPlanStore, name: str) -> None:
    pid = plan_id("names")
    store.put(pid, b"{}", b"{}")
    with pytest.raises(ValueError, match="artefact name"):
        store.put_artefact(pid, name, b"x")
    with pytest.raises(ValueError, match="artefact name"):
        store.get_artefact(pid, name)
    with pytest.raises(ValueError, match="artefact name"):
        store.open_artefact(pid, name)


def test_damaged_artefact_is_never_served(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("bad-fig")
    put_plan(store, pid)
    store.put_artefact(pid, "figure.png", FIGURE)
    flip(r, key(pid, "figure.png"), 100)
    with pytest.raises(CorruptPlanError, match=pid):
        store.get_artefact(pid, "figure.png")
    assert store.get_response(pid) == response_of(pid)
    assert store.put_artefact(pid, "figure.png", FIGURE)  # rendering again repairs it
    assert store.get_artefact(pid, "figure.png") == FIGURE


def test_artefacts_count_and_are_evicted_with_their_plan(
    server: RedisServer, r: redis.Redis
) -> None:
    a, b = plan_id("ea"), plan_id("eb")
    s = RedisPlanStore(server.url, max_bytes=2 * plan_bytes(server, a) + len(FIGURE) // 2)
    put_plan(s, a)
    time.sleep(0.01)
    put_plan(s, b)
    assert s.put_artefact(b, "figure.png", FIGURE)  # over the bound: a goes, whole
    assert s.get_response(a) is None
    assert not any(a in k for k in plan_keys(r))
    assert s.get_artefact(b, "figure.png") == FIGURE
    assert s.stats()["bytes"] == sum(plan_keys(r).values()) <= s.max_bytes


def test_put_artefact_retries_when_the_artefacts_manifest_changes_under_it(
    store: RedisPlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("race")
    put_plan(store, pid)
    real = ArtefactManifest.decode
    raced = [False]

    def decode(plan: str, content: bytes) -> ArtefactManifest | None:
        if not raced[0]:  # another replica adds the svg between our read and our write
            raced[0] = True
            other = RedisPlanStore(store.url, max_bytes=BIG)
            assert other.put_artefact(pid, "figure.svg", b"<svg/>")
        return real(plan, content)

    monkeypatch.setattr(redis_records.ArtefactManifest, "decode", staticmethod(decode))
    assert store.put_artefact(pid, "figure.png", FIGURE)
    monkeypatch.undo()
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"  # none is lost
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.get_artefact(pid, LOG) == log_of(pid)


# -- full and unavailable --------------------------------------------------------------


def test_out_of_memory_is_store_full_and_writes_nothing(
    store: RedisPlanStore, r: redis.Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    kept = plan_id("kept")
    put_plan(store, kept)
    before = plan_keys(r)
    r.config_set("maxmemory", 1)  # over it at once: Redis refuses every write
    refused = plan_id("refused")
    with pytest.raises(StoreFullError) as exc:
        store.put(refused, request_of(refused), response_of(refused))
    assert not isinstance(exc.value, StoreUnavailableError)
    with pytest.raises(StoreFullError):
        store.put_artefact(kept, "figure.png", FIGURE)
    assert plan_keys(r) == before  # nothing of the refused writes
    assert store.get_response(kept) == response_of(kept)  # reads still work
    assert store.get_request(kept) == request_of(kept)
    assert store.get_artefact(kept, LOG) == log_of(kept)
    assert store.health()[:2] == (False, "store_full")
    monkeypatch.setattr(redis_store, "HEALTH_TTL_S", 0.0)
    assert store.health()[:2] == (False, "store_full")  # INFO memory agrees
    r.config_set("maxmemory", 0)
    store.put(refused, request_of(refused), response_of(refused))
    assert store.health() == (True, None, None)


def test_unreachable_redis_is_unavailable_quickly() -> None:
    nowhere = RedisPlanStore(f"redis://127.0.0.1:{free_port()}/0", max_bytes=BIG)
    pid = plan_id("nowhere")
    t0 = time.monotonic()
    for call in (
        lambda: nowhere.put(pid, b"{}", b"{}"),
        lambda: nowhere.get_request(pid),
        lambda: nowhere.get_response(pid),
        lambda: nowhere.open_response(pid),
        lambda: nowhere.delete(pid),
        lambda: nowhere.put_artefact(pid, "figure.png", b"x"),
        lambda: nowhere.get_artefact(pid, "figure.png"),
        lambda: nowhere.open_artefact(pid, LOG),
        nowhere.stats,
    ):
        with pytest.raises(StoreUnavailableError):
            call()
    assert time.monotonic() - t0 < 5
    t0 = time.monotonic()
    ok, code, detail = nowhere.health()
    assert (ok, code) == (False, "store_unavailable") and detail
    assert time.monotonic() - t0 < 0.2


def test_health_is_cached_and_probes_at_most_once_per_ttl(
    store: RedisPlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = [0]
    real = store._probe.info

    def info(*args: object, **kwargs: object) -> object:
        calls[0] += 1
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(store._probe, "info", info)
    for _ in range(100):
        assert store.health() == (True, None, None)
    assert calls[0] == 1
    time.sleep(HEALTH_TTL_S + 0.05)
    store.health()
    assert calls[0] == 2


def test_recovers_when_redis_is_back_without_a_new_store(tmp_path: Path) -> None:
    with redis_server(tmp_path / "redis", persistent=True) as server:
        s = RedisPlanStore(server.url, max_bytes=BIG)
        pid, later = plan_id("before"), plan_id("after")
        put_plan(s, pid)
        s.get_response(pid)  # a pooled connection, stale after the restart
        server.kill()
        with pytest.raises(StoreUnavailableError):
            s.get_response(pid)
        with pytest.raises(StoreUnavailableError):
            s.put(later, b"{}", b"{}")
        time.sleep(HEALTH_TTL_S + 0.05)
        assert s.health()[1] == "store_unavailable"
        server.start()
        assert s.get_response(pid) == response_of(pid)  # acknowledged: in the AOF
        assert s.get_request(pid) == request_of(pid)
        assert s.get_artefact(pid, LOG) == log_of(pid)
        s.put(later, b"{}", b"{}")
        time.sleep(HEALTH_TTL_S + 0.05)
        assert s.health() == (True, None, None)


# -- open_store ------------------------------------------------------------------------


def test_open_store_chooses_by_url(tmp_path: Path, server: RedisServer) -> None:
    default = open_store(None, store_path=tmp_path / "a", max_bytes=BIG)
    assert isinstance(default, PlanStore) and default.root == tmp_path / "a"
    assert isinstance(open_store("file:", store_path=tmp_path / "a", max_bytes=BIG), PlanStore)
    explicit = open_store(f"file:{tmp_path}/b", store_path=tmp_path / "a", max_bytes=BIG)
    assert isinstance(explicit, PlanStore) and explicit.root == tmp_path / "b"
    triple = open_store(f"file://{tmp_path}/c", store_path=tmp_path / "a", max_bytes=BIG)
    assert isinstance(triple, PlanStore) and triple.root == tmp_path / "c"
    shared = open_store(server.url, store_path=tmp_path / "a", max_bytes=123)
    assert isinstance(shared, Breaker)  # behind a circuit breaker (test_store_breaker.py)
    assert isinstance(shared.inner, RedisPlanStore) and shared.inner.max_bytes == 123
    for bad in ("s3://bucket", "/plain/path", "file://host/path", "memcached://x"):
        with pytest.raises(ValueError):
            open_store(bad, store_path=tmp_path, max_bytes=BIG)
