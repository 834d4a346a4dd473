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

import pytest
import redis

from service.store import (
    CorruptPlanError,
    InvalidPlanIdError,
    PlanStore,
    StoreError,
    StoreFullError,
    StoreUnavailableError,
    open_store,
    redis_store,
)
from service.store.redis_store import BLOCK_BYTES, HEALTH_TTL_S, RedisPlanStore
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


def response_of(pid: str, size: int = 64) -> bytes:
    """Deterministic response bytes for ``pid``."""
    return json.dumps({"plan_id": pid, "pad": "x" * size}).encode()


def log_of(pid: str, size: int = 256) -> bytes:
    """Deterministic binary log bytes for ``pid``."""
    seed = hashlib.sha256(pid.encode()).digest()
    return (seed * (size // len(seed) + 1))[:size]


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


# -- round trip ------------------------------------------------------------------------


def test_round_trip_with_log(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id(1)
    store.put(pid, response_of(pid), log_of(pid))
    assert store.get_response(pid) == response_of(pid)
    assert store.get_log(pid) == log_of(pid)
    assert store.has_log(pid) and store.log_size(pid) == 256
    manifest = json.loads(r.get(key(pid, "manifest")) or b"")
    assert manifest["response"]["sha256"] == hashlib.sha256(response_of(pid)).hexdigest()
    assert manifest["log"]["blocks"] == [hashlib.sha256(log_of(pid)).hexdigest()]
    assert store.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}


def test_plan_without_log_and_empty_log(store: RedisPlanStore, r: redis.Redis) -> None:
    a, b = plan_id("nolog"), plan_id("empty")
    store.put(a, b"{}", None)
    store.put(b, b"{}", b"")
    assert store.get_response(a) == b"{}"
    assert store.open_log(a) is None and not store.has_log(a) and store.log_size(a) is None
    assert store.get_log(b) == b"" and store.log_size(b) == 0
    assert not r.exists(key(a, "log"))


def test_re_put_without_log_drops_the_old_log(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("relog")
    store.put(pid, b"{}", b"old log")
    store.put(pid, b"{}", None)
    assert store.open_log(pid) is None
    assert not r.exists(key(pid, "log"))
    assert store.stats()["bytes"] == sum(plan_keys(r).values())


def test_unknown_id_is_none_and_creates_nothing(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("unknown")
    assert store.get_response(pid) is None
    assert store.open_log(pid) is None
    assert store.get_artefact(pid, "figure.png") is None
    assert store.delete(pid) is False
    assert not plan_keys(r)


@pytest.mark.parametrize("bad_id", ["", "abc", "A" * 64, "../" + "0" * 61, "0" * 63 + "\n"])
def test_malformed_id_is_refused_before_talking_to_redis(bad_id: str) -> None:
    nowhere = RedisPlanStore(f"redis://127.0.0.1:{free_port()}/0", max_bytes=BIG)
    for call in (
        lambda: nowhere.put(bad_id, b"{}", None),
        lambda: nowhere.get_response(bad_id),
        lambda: nowhere.open_log(bad_id),
        lambda: nowhere.delete(bad_id),
        lambda: nowhere.put_artefact(bad_id, "figure.png", b"x"),
    ):
        with pytest.raises(InvalidPlanIdError):
            call()


def test_errors_share_a_base() -> None:
    assert issubclass(StoreUnavailableError, StoreFullError)
    assert issubclass(StoreFullError, StoreError)


def test_max_bytes_must_be_positive(server: RedisServer) -> None:
    for bad in (0, -1, True, 1.5):
        with pytest.raises(ValueError, match="max_bytes"):
            RedisPlanStore(server.url, max_bytes=bad)  # type: ignore[arg-type]


# -- verification ----------------------------------------------------------------------


@pytest.mark.parametrize("part", ["response", "log"])
@pytest.mark.parametrize("damage", ["flip", "truncate", "extend", "delete"])
def test_damaged_artefact_is_corrupt(
    server: RedisServer, store: RedisPlanStore, r: redis.Redis, part: str, damage: str
) -> None:
    pid = plan_id(9)
    store.put(pid, response_of(pid), log_of(pid))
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
    read = fresh.get_response if part == "response" else fresh.get_log
    other = fresh.get_log if part == "response" else fresh.get_response
    with pytest.raises(CorruptPlanError, match=pid):
        read(pid)
    assert other(pid) is not None  # the intact artefact still verifies


@pytest.mark.parametrize(
    "manifest", [b"", b"not json", b"[]", b'{"format": 1}', b'{"format": 99, "log": null}']
)
def test_invalid_manifest_means_uncommitted(
    store: RedisPlanStore, r: redis.Redis, manifest: bytes
) -> None:
    pid = plan_id("bad-manifest")
    store.put(pid, b"{}", b"log")
    r.set(key(pid, "manifest"), manifest)
    assert store.get_response(pid) is None
    assert store.open_log(pid) is None


def test_manifest_of_another_id_is_not_a_commit(store: RedisPlanStore, r: redis.Redis) -> None:
    a, b = plan_id("a"), plan_id("b")
    store.put(a, b"{}", None)
    r.set(key(b, "manifest"), r.get(key(a, "manifest")) or b"")
    r.set(key(b, "response"), b"{}")
    assert store.get_response(b) is None


def test_range_reads_fetch_and_verify_only_the_blocks_they_cover(
    store: RedisPlanStore, monkeypatch: pytest.MonkeyPatch, server: RedisServer
) -> None:
    pid = plan_id("ranges")
    log = log_of(pid, size=3 * BLOCK_BYTES + 12345)
    store.put(pid, b"{}", log)
    reader = RedisPlanStore(server.url, max_bytes=BIG)
    fetched: list[int] = []
    real = RedisPlanStore._getrange

    def getrange(self: RedisPlanStore, plan: str, start: int, end: int) -> bytes:
        fetched.append(end - start + 1)
        return real(self, plan, start, end)

    monkeypatch.setattr(RedisPlanStore, "_getrange", getrange)
    # The first open hashes the whole log; later opens read only the blocks they need.
    with reader.open_log(pid) as first:  # type: ignore[union-attr]
        assert first.size == len(log) and first.read(10, 5) == log[10:15]
    assert fetched == []
    for offset, length in [(0, 1), (BLOCK_BYTES - 1, 2), (len(log) - 7, 100), (5, None)]:
        opened = reader.open_log(pid)
        assert opened is not None
        with opened:
            end = len(log) if length is None else min(len(log), offset + length)
            assert opened.read(offset, length) == log[offset:end]
    assert fetched == [BLOCK_BYTES, 2 * BLOCK_BYTES, len(log) - 3 * BLOCK_BYTES, len(log)]
    opened = reader.open_log(pid)
    assert opened is not None
    assert opened.read(len(log), 10) == b"" and opened.read(0, 0) == b""
    with pytest.raises(ValueError):
        opened.read(-1, 2)
    opened.close()
    with pytest.raises(ValueError, match="closed"):
        opened.read(0, 1)


def test_damage_after_verification_is_found_by_the_read_of_its_block(
    store: RedisPlanStore, r: redis.Redis
) -> None:
    pid = plan_id("late-damage")
    log = log_of(pid, size=2 * BLOCK_BYTES + 10)
    store.put(pid, b"{}", log)
    assert store.get_log(pid) == log  # verified, remembered
    flip(r, key(pid, "log"), BLOCK_BYTES + 3)
    opened = store.open_log(pid)  # trusted: no full hash
    assert opened is not None
    assert opened.read(0, 100) == log[:100]  # block 0 is intact
    with pytest.raises(CorruptPlanError, match="block 1"):
        opened.read(BLOCK_BYTES, 10)
    with pytest.raises(CorruptPlanError):  # forgotten: the next open hashes it all
        store.open_log(pid)


def test_truncated_log_after_verification_is_not_served(
    store: RedisPlanStore, r: redis.Redis
) -> None:
    pid = plan_id("late-truncate")
    log = log_of(pid, size=BLOCK_BYTES + 10)
    store.put(pid, b"{}", log)
    store.get_log(pid)
    r.set(key(pid, "log"), log[:100])
    opened = store.open_log(pid)
    assert opened is not None
    with pytest.raises(CorruptPlanError):
        opened.read(BLOCK_BYTES, 5)


# -- bound and eviction ----------------------------------------------------------------


def plan_bytes(server: RedisServer, pid: str) -> int:
    """What one plan made by response_of/log_of counts against the bound."""
    probe = RedisPlanStore(server.url, max_bytes=BIG, prefix="probe:")
    probe.put(pid, response_of(pid), log_of(pid))
    size = probe.stats()["bytes"]
    probe.delete(pid)
    return size


@pytest.mark.parametrize("touched", [0, 1])
def test_eviction_is_least_recently_used(server: RedisServer, r: redis.Redis, touched: int) -> None:
    a, b, c = plan_id("a"), plan_id("b"), plan_id("c")
    s = RedisPlanStore(server.url, max_bytes=2 * plan_bytes(server, a) + 10)
    s.put(a, response_of(a), log_of(a))
    time.sleep(0.01)
    s.put(b, response_of(b), log_of(b))
    read = [a, b][touched]
    assert s.get_response(read) is not None  # now the most recently used
    s.put(c, response_of(c), log_of(c))
    evicted = [b, a][touched]
    assert s.get_response(evicted) is None
    assert not any(evicted in k for k in plan_keys(r))  # every key of it, whole
    assert s.get_response(read) == response_of(read)
    assert s.get_log(c) == log_of(c)
    assert s.stats()["bytes"] == sum(plan_keys(r).values()) <= s.max_bytes


def test_total_stays_under_the_bound_and_agrees_with_the_keys(
    server: RedisServer, r: redis.Redis
) -> None:
    limit = 5 * plan_bytes(server, plan_id(0))
    s = RedisPlanStore(server.url, max_bytes=limit)
    for n in range(40):
        pid = plan_id(n)
        s.put(pid, response_of(pid, size=n * 7 % 200), log_of(pid, size=n * 31 % 500))
        if n % 3 == 0:
            s.put_artefact(pid, "figure.svg", b"<svg>" * (n % 5))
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
    assert s.get_log(big) == b"y" * 5000
    assert s.stats() == {"plans": 1, "bytes": sum(plan_keys(r).values())}


def test_delete_removes_every_key(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("del")
    store.put(pid, response_of(pid), log_of(pid))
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
                stores[w].put(pid, response_of(pid), log_of(pid, size=100 + n % 25))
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


# -- named artefacts -------------------------------------------------------------------

FIGURE = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4


def test_artefact_round_trip(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("fig")
    assert store.put_artefact(pid, "figure.png", FIGURE) is False  # no such plan
    assert not plan_keys(r)
    store.put(pid, response_of(pid), log_of(pid))
    assert store.get_artefact(pid, "figure.png") is None
    assert store.put_artefact(pid, "figure.png", FIGURE)
    assert store.put_artefact(pid, "figure.svg", b"<svg/>")
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    assert store.get_log(pid) == log_of(pid)
    manifest = json.loads(r.get(key(pid, "manifest")) or b"")
    assert set(manifest["artefacts"]) == {"figure.png", "figure.svg"}
    assert store.stats()["bytes"] == sum(plan_keys(r).values())
    store.put(pid, response_of(pid), log_of(pid))  # a re-put drops them
    assert store.get_artefact(pid, "figure.png") is None
    assert not r.exists(key(pid, "figure.png"))


@pytest.mark.parametrize("name", ["figure.jpg", "response", "manifest", ""])
def test_unknown_artefact_names_are_refused(store: RedisPlanStore, name: str) -> None:
    pid = plan_id("names")
    store.put(pid, b"{}", None)
    with pytest.raises(ValueError, match="artefact name"):
        store.put_artefact(pid, name, b"x")
    with pytest.raises(ValueError, match="artefact name"):
        store.get_artefact(pid, name)


def test_damaged_artefact_is_never_served(store: RedisPlanStore, r: redis.Redis) -> None:
    pid = plan_id("bad-fig")
    store.put(pid, response_of(pid), log_of(pid))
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
    s.put(a, response_of(a), log_of(a))
    time.sleep(0.01)
    s.put(b, response_of(b), log_of(b))
    assert s.put_artefact(b, "figure.png", FIGURE)  # over the bound: a goes, whole
    assert s.get_response(a) is None
    assert not any(a in k for k in plan_keys(r))
    assert s.get_artefact(b, "figure.png") == FIGURE
    assert s.stats()["bytes"] == sum(plan_keys(r).values()) <= s.max_bytes


def test_put_artefact_retries_when_the_manifest_changes_under_it(
    store: RedisPlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("race")
    store.put(pid, b"{}", b"log")
    real = redis_store._Manifest.decode
    raced = [False]

    def decode(plan: str, content: bytes) -> redis_store._Manifest | None:
        if not raced[0]:  # another replica adds the svg between our read and our write
            raced[0] = True
            other = RedisPlanStore(store.url, max_bytes=BIG)
            assert other.put_artefact(pid, "figure.svg", b"<svg/>")
        return real(plan, content)

    monkeypatch.setattr(redis_store._Manifest, "decode", staticmethod(decode))
    assert store.put_artefact(pid, "figure.png", FIGURE)
    monkeypatch.undo()
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"  # neither is lost
    assert store.get_artefact(pid, "figure.png") == FIGURE


# -- full and unavailable --------------------------------------------------------------


def test_out_of_memory_is_store_full_and_writes_nothing(
    store: RedisPlanStore, r: redis.Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    kept = plan_id("kept")
    store.put(kept, response_of(kept), log_of(kept))
    before = plan_keys(r)
    r.config_set("maxmemory", 1)  # over it at once: Redis refuses every write
    refused = plan_id("refused")
    with pytest.raises(StoreFullError) as exc:
        store.put(refused, response_of(refused), log_of(refused))
    assert not isinstance(exc.value, StoreUnavailableError)
    with pytest.raises(StoreFullError):
        store.put_artefact(kept, "figure.png", FIGURE)
    assert plan_keys(r) == before  # nothing of the refused writes
    assert store.get_response(kept) == response_of(kept)  # reads still work
    assert store.get_log(kept) == log_of(kept)
    assert store.health()[:2] == (False, "store_full")
    monkeypatch.setattr(redis_store, "HEALTH_TTL_S", 0.0)
    assert store.health()[:2] == (False, "store_full")  # INFO memory agrees
    r.config_set("maxmemory", 0)
    store.put(refused, response_of(refused), log_of(refused))
    assert store.health() == (True, None, None)


def test_unreachable_redis_is_unavailable_quickly() -> None:
    nowhere = RedisPlanStore(f"redis://127.0.0.1:{free_port()}/0", max_bytes=BIG)
    pid = plan_id("nowhere")
    t0 = time.monotonic()
    for call in (
        lambda: nowhere.put(pid, b"{}", b"log"),
        lambda: nowhere.get_response(pid),
        lambda: nowhere.open_log(pid),
        lambda: nowhere.has_log(pid),
        lambda: nowhere.delete(pid),
        lambda: nowhere.put_artefact(pid, "figure.png", b"x"),
        lambda: nowhere.get_artefact(pid, "figure.png"),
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
        s.put(pid, response_of(pid), log_of(pid))
        s.get_response(pid)  # a pooled connection, stale after the restart
        server.kill()
        with pytest.raises(StoreUnavailableError):
            s.get_response(pid)
        with pytest.raises(StoreUnavailableError):
            s.put(later, b"{}", None)
        time.sleep(HEALTH_TTL_S + 0.05)
        assert s.health()[1] == "store_unavailable"
        server.start()
        assert s.get_response(pid) == response_of(pid)  # acknowledged: in the AOF
        assert s.get_log(pid) == log_of(pid)
        s.put(later, b"{}", None)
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
    assert isinstance(shared, RedisPlanStore) and shared.max_bytes == 123
    for bad in ("s3://bucket", "/plain/path", "file://host/path", "memcached://x"):
        with pytest.raises(ValueError):
            open_store(bad, store_path=tmp_path, max_bytes=BIG)
