"""The Redis store: :class:`RedisPlanStore`, plans in one Redis shared by every replica.

The same contract as the file store, with each write one Lua script that Redis runs
atomically, and the bound kept by our own eviction (Redis runs with ``noeviction``).
Key layout, scripts, the bound, availability and durability: docs/store.md.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from types import TracebackType
from typing import NoReturn

import redis
import redis.exceptions
from redis.backoff import NoBackoff
from redis.retry import Retry

from .errors import (
    ARTEFACT_NAMES,
    CorruptPlanError,
    StoreFullError,
    StoreUnavailableError,
    check_artefact_name,
    check_plan_id,
)
from .records import Record
from .redis_records import BLOCK_BYTES, ArtefactManifest, Blocks, PlanManifest

KEY_PREFIX = "holoplan:"
"""Prefix of every key the store uses (one Redis database may hold other data)."""

CONNECT_TIMEOUT_S = 0.5
"""Seconds to open a connection to Redis."""

SOCKET_TIMEOUT_S = 2.0
"""Seconds one command may take (a put of the largest plan moves ~70 MB)."""

HEALTH_TTL_S = 1.0
"""Seconds :meth:`RedisPlanStore.health` reuses its last answer."""

HEALTH_TIMEOUT_S = 0.05
"""Seconds the health probe waits for Redis (it runs on the event loop)."""

VERIFIED_ENTRIES = 4096
"""Responses and artefacts a store object remembers having hashed in full (LRU)."""

VERIFIED_TTL_S = 60.0
"""Seconds a full verification is trusted by :meth:`RedisPlanStore.open_response` and
:meth:`RedisPlanStore.open_artefact`."""

RECENCY_RESOLUTION_S = 30.0
"""A read refreshes its plan's recency at most this often per process: recency is a
write (fsynced with ``appendfsync always``), and LRU needs no finer clock."""

_PLAN_PARTS = ("request", "response", "manifest")
"""A plan's keys written by its put, ``P plan:{id}:<part>``, its manifest (the commit
marker) last."""
_PARTS = (*_PLAN_PARTS, *sorted(ARTEFACT_NAMES), "artefacts", "log")
"""Every key a plan can have: its put's, its artefacts and their manifest, and ``log``,
the log of the layout before the log was an artefact (dropped with the plan)."""

_Health = tuple[bool, str | None, str | None]

_LUA_COMMON = """#!lua
local prefix = ARGV[1]
local id = ARGV[2]
local now = ARGV[3]
local max = tonumber(ARGV[4])
local total_key = prefix .. 'bytes'
local recency_key = prefix .. 'recency'
local parts = {PARTS}
local function key(pid, part) return prefix .. 'plan:{' .. pid .. '}:' .. part end
local function drop(pid)
  local freed = 0
  for _, part in ipairs(parts) do
    freed = freed + redis.call('STRLEN', key(pid, part))
    redis.call('DEL', key(pid, part))
  end
  redis.call('ZREM', recency_key, pid)
  return freed
end
local function evict(total, keep)
  local evicted = 0
  while total > max do
    local ids = redis.call('ZRANGE', recency_key, 0, 1)
    local victim = ids[1]
    if victim == keep then victim = ids[2] end
    if not victim then break end
    total = total - drop(victim)
    evicted = evicted + 1
  end
  return total, evicted
end
local total = tonumber(redis.call('GET', total_key) or '0')
""".replace("PARTS", ", ".join(f"'{p}'" for p in _PARTS))
"""Shared head of the scripts: ARGV[1..4] = prefix, plan id, now, max_bytes."""

_PUT = (
    _LUA_COMMON
    + """
-- ARGV[5] request, ARGV[6] response, ARGV[7] manifest; the plan's artefacts are kept
local old = redis.call('STRLEN', key(id, 'log'))
for _, part in ipairs({PLAN_PARTS}) do old = old + redis.call('STRLEN', key(id, part)) end
redis.call('DEL', key(id, 'log'))
local evicted
total, evicted = evict(total - old + #ARGV[5] + #ARGV[6] + #ARGV[7], id)
redis.call('SET', key(id, 'request'), ARGV[5])
redis.call('SET', key(id, 'response'), ARGV[6])
redis.call('SET', key(id, 'manifest'), ARGV[7])
redis.call('ZADD', recency_key, now, id)
redis.call('SET', total_key, string.format('%d', math.max(total, 0)))
return evicted
""".replace("PLAN_PARTS", ", ".join(f"'{p}'" for p in _PLAN_PARTS))
)
"""Store a plan: replace its request, response and manifest (and drop a log of the layout
before), evict, then write them, the manifest last."""

_PUT_ARTEFACT = (
    _LUA_COMMON
    + """
-- ARGV[5] name, ARGV[6] data, ARGV[7] the artefacts' manifest it extends ('' for none),
-- ARGV[8] the new one
if redis.call('EXISTS', key(id, 'manifest')) == 0 then return -1 end
local current = redis.call('GET', key(id, 'artefacts')) or ''
if current ~= ARGV[7] then return -2 end
local old = redis.call('STRLEN', key(id, ARGV[5])) + #current
local evicted
total, evicted = evict(total - old + #ARGV[6] + #ARGV[8], id)
redis.call('SET', key(id, ARGV[5]), ARGV[6])
redis.call('SET', key(id, 'artefacts'), ARGV[8])
redis.call('ZADD', recency_key, now, id)
redis.call('SET', total_key, string.format('%d', math.max(total, 0)))
return evicted
"""
)
"""Add an artefact to a stored plan, if its artefacts' manifest is still the one read
(-1: no such plan; -2: the artefacts' manifest changed since, read it again)."""

_DELETE = (
    _LUA_COMMON
    + """
local existed = redis.call('EXISTS', key(id, 'manifest'))
total = total - drop(id)
redis.call('SET', total_key, string.format('%d', math.max(total, 0)))
return existed
"""
)
"""Remove a plan's keys; 1 if it had a manifest."""

_ARTEFACT_ATTEMPTS = 5
"""Tries of put_artefact when concurrent writers change the manifest under it."""


def _bytes(value: object) -> bytes | None:
    """A reply of Redis as bytes (the client never decodes: ``decode_responses`` is off)."""
    if value is None or isinstance(value, bytes):
        return value
    raise TypeError(f"unexpected reply from Redis: {type(value).__name__}")


class _Lru:
    """A bounded LRU of keys and the monotonic time they were added."""

    def __init__(self, entries: int) -> None:
        self._entries = entries
        self._lock = threading.Lock()
        self._seen: OrderedDict[tuple[str, ...], float] = OrderedDict()

    def age(self, key: tuple[str, ...]) -> float | None:
        """Seconds since ``key`` was added; None if it is not remembered."""
        with self._lock:
            at = self._seen.get(key)
            if at is None:
                return None
            self._seen.move_to_end(key)
            return time.monotonic() - at

    def add(self, key: tuple[str, ...]) -> None:
        """Remember ``key`` as of now."""
        with self._lock:
            self._seen[key] = time.monotonic()
            self._seen.move_to_end(key)
            while len(self._seen) > self._entries:
                self._seen.popitem(last=False)

    def discard(self, key: tuple[str, ...]) -> None:
        """Forget ``key``."""
        with self._lock:
            self._seen.pop(key, None)


class RedisArtefact:
    """An open response or artefact in Redis: its size, and verified reads of any range.

    Each read fetches the ``BLOCK_BYTES`` blocks covering the range with ``GETRANGE`` and
    checks every one against its sha256 in the manifest (CorruptPlanError otherwise).
    """

    def __init__(
        self, store: RedisPlanStore, plan_id: str, part: str, blocks: Blocks, data: bytes | None
    ) -> None:
        self._store = store
        self._plan_id = plan_id
        self._part = part
        self._blocks = blocks
        self._data = data
        self._closed = False

    @property
    def size(self) -> int:
        """Bytes of the response or artefact."""
        return self._blocks.record.size

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        """``length`` bytes from ``offset`` (None: to the end), clipped to the size."""
        if offset < 0 or (length is not None and length < 0):
            raise ValueError(f"offset and length must be >= 0; got {offset}, {length}")
        if self._closed:
            raise ValueError(f"read of a closed {self._part}")
        end = self.size if length is None else min(self.size, offset + length)
        if offset >= end:
            return b""
        if self._data is not None:
            return self._data[offset:end]
        first, last = offset // BLOCK_BYTES, (end - 1) // BLOCK_BYTES
        start = first * BLOCK_BYTES
        stop = min(self.size, (last + 1) * BLOCK_BYTES)
        data = self._store._getrange(self._plan_id, self._part, start, stop - 1)
        if len(data) != stop - start:
            self._store._forget(self._plan_id, self._part, self._blocks)
            raise CorruptPlanError(
                self._plan_id, f"its {self._part} is shorter than {self.size} bytes"
            )
        view = memoryview(data)
        for block in range(first, last + 1):
            at = (block - first) * BLOCK_BYTES
            digest = hashlib.sha256(view[at : at + BLOCK_BYTES]).hexdigest()
            if digest != self._blocks.blocks[block]:
                self._store._forget(self._plan_id, self._part, self._blocks)
                raise CorruptPlanError(
                    self._plan_id, f"block {block} of its {self._part} does not match"
                )
        return bytes(view[offset - start : end - start])

    def close(self) -> None:
        """Drop the reader (idempotent)."""
        self._closed = True
        self._data = None

    def __enter__(self) -> RedisArtefact:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class RedisPlanStore:
    """Plans in one Redis shared by every replica (docs/store.md).

    Parameters
    ----------
    url : str
        ``redis://[user:password@]host:port/db`` (or ``rediss://``).
    max_bytes : int
        Bound on the bytes of all plan keys (artefacts and manifests), B.
    prefix : str
        Prefix of every key.
    """

    def __init__(self, url: str, *, max_bytes: int, prefix: str = KEY_PREFIX) -> None:
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes <= 0:
            raise ValueError(f"max_bytes must be a positive int; got {max_bytes!r}")
        self._url = url
        self._max_bytes = max_bytes
        self._prefix = prefix
        self._redis = redis.Redis.from_url(
            url,
            socket_connect_timeout=CONNECT_TIMEOUT_S,
            socket_timeout=SOCKET_TIMEOUT_S,
            retry=Retry(NoBackoff(), 1),
        )
        self._probe = redis.Redis.from_url(
            url,
            socket_connect_timeout=HEALTH_TIMEOUT_S,
            socket_timeout=HEALTH_TIMEOUT_S,
            retry=Retry(NoBackoff(), 0),
        )
        self._put_script = self._redis.register_script(_PUT)
        self._artefact_script = self._redis.register_script(_PUT_ARTEFACT)
        self._delete_script = self._redis.register_script(_DELETE)
        self._verified = _Lru(VERIFIED_ENTRIES)
        self._touched = _Lru(VERIFIED_ENTRIES)
        self._health_lock = threading.Lock()
        self._health: tuple[_Health, float] = ((True, None, None), float("-inf"))
        """The last health and the monotonic time it was found."""

    @property
    def max_bytes(self) -> int:
        """Bound on the store's size, B."""
        return self._max_bytes

    @property
    def url(self) -> str:
        """The Redis URL."""
        return self._url

    # -- public API --------------------------------------------------------------------

    def put(self, plan_id: str, request_json: bytes, response_json: bytes) -> None:
        """Store a plan's canonical request and response atomically (its artefacts are
        kept), then evict to the bound.

        Raises InvalidPlanIdError, StoreFullError when Redis is out of memory (nothing
        written), StoreUnavailableError when Redis cannot be reached.
        """
        check_plan_id(plan_id)
        manifest = PlanManifest.of(request_json, response_json).encode(plan_id)
        args = [*self._head(plan_id), request_json, response_json, manifest]
        with self._errors():
            self._put_script(keys=[], args=args)
        self._note((True, None, None))

    def get_request(self, plan_id: str) -> bytes | None:
        """The plan's canonical request, verified (the response is not fetched); None if
        no such plan is stored. Raises CorruptPlanError if it does not match."""
        return self._get_part(plan_id, "request")

    def get_response(self, plan_id: str) -> bytes | None:
        """The plan's response JSON, verified; None if no such plan is stored.

        Raises CorruptPlanError if it does not match the manifest.
        """
        return self._get_part(plan_id, "response")

    def open_response(self, plan_id: str) -> RedisArtefact | None:
        """The plan's response, verified, for range reads; None if no such plan is stored.

        Hashes the whole response if this object has not within ``VERIFIED_TTL_S`` (the
        reader then holds its bytes); reads of the reader verify their blocks anyway.
        """
        check_plan_id(plan_id)
        manifest = self._plan_manifest(plan_id)
        if manifest is None:
            return None
        return self._open(plan_id, "response", manifest.response)

    def delete(self, plan_id: str) -> bool:
        """Remove the plan and its artefacts atomically; whether it was stored."""
        check_plan_id(plan_id)
        with self._errors():
            existed = self._delete_script(keys=[], args=self._head(plan_id))
        return bool(existed)

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """Store a named artefact with a stored plan, atomically, its manifest last.

        Whether it was stored (False: no such plan). Evicts other plans when over the
        bound. Raises ValueError for an unknown name, StoreFullError or
        StoreUnavailableError as :meth:`put` does.
        """
        check_plan_id(plan_id)
        check_artefact_name(name)
        blocks = Blocks.of(data)
        for _ in range(_ARTEFACT_ATTEMPTS):
            with self._errors():
                replies = self._redis.mget(
                    [self._key(plan_id, "manifest"), self._key(plan_id, "artefacts")]
                )
            plan, current = _bytes(replies[0]), _bytes(replies[1])
            if plan is None or PlanManifest.decode(plan_id, plan) is None:
                return False
            manifest = None if current is None else ArtefactManifest.decode(plan_id, current)
            artefacts = {} if manifest is None else manifest.artefacts  # damaged: rewritten
            extended = ArtefactManifest(artefacts | {name: blocks}).encode(plan_id)
            args = [*self._head(plan_id), name, data, current or b"", extended]
            with self._errors():
                outcome = self._artefact_script(keys=[], args=args)
            if outcome == -1:
                return False
            if outcome != -2:
                self._note((True, None, None))
                return True
        raise StoreUnavailableError(f"the artefacts of plan {plan_id} kept changing")

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        """A named artefact, verified; None if the plan or the artefact is not stored.

        Raises CorruptPlanError if it does not match its manifest.
        """
        check_plan_id(plan_id)
        check_artefact_name(name)
        with self._errors():
            replies = self._redis.mget(
                [
                    self._key(plan_id, "manifest"),
                    self._key(plan_id, "artefacts"),
                    self._key(plan_id, name),
                ]
            )
        plan, content, data = (_bytes(r) for r in replies)
        blocks = self._artefact_blocks(plan_id, name, plan, content)
        if blocks is None:
            return None
        self._check(plan_id, name, blocks.record, data)
        self._touch(plan_id)
        assert data is not None
        return data

    def open_artefact(self, plan_id: str, name: str) -> RedisArtefact | None:
        """A named artefact, verified, for range reads; None if the plan or it is not
        stored. Hashed in full as :meth:`open_response` is."""
        check_plan_id(plan_id)
        check_artefact_name(name)
        with self._errors():
            replies = self._redis.mget(
                [self._key(plan_id, "manifest"), self._key(plan_id, "artefacts")]
            )
        plan, content = _bytes(replies[0]), _bytes(replies[1])
        blocks = self._artefact_blocks(plan_id, name, plan, content)
        return None if blocks is None else self._open(plan_id, name, blocks)

    def stats(self) -> dict[str, int]:
        """``plans``: stored plans; ``bytes``: the running total against the bound."""
        with self._errors():
            pipe = self._redis.pipeline(transaction=True)
            pipe.zcard(self._prefix + "recency")
            pipe.get(self._prefix + "bytes")
            plans, total = pipe.execute()
        return {"plans": int(plans), "bytes": int(total or 0)}

    def health(self) -> _Health:
        """(ok, code, detail), cached ``HEALTH_TTL_S``; refreshed by one ``INFO memory``
        that waits at most ``HEALTH_TIMEOUT_S``. ``store_full``: Redis is over its
        ``maxmemory`` (writes refused); ``store_unavailable``: it cannot be reached."""
        now = time.monotonic()
        health, at = self._health
        if now - at < HEALTH_TTL_S or not self._health_lock.acquire(blocking=False):
            return health
        try:
            try:
                info = self._probe.info("memory")
            except redis.exceptions.RedisError as exc:
                health = (False, "store_unavailable", f"Redis cannot be reached: {exc}")
            else:
                used, limit = int(info.get("used_memory", 0)), int(info.get("maxmemory", 0))
                if limit and used > limit:
                    health = (False, "store_full", f"Redis uses {used} of maxmemory {limit} B")
                elif health[1] == "store_full" and now - at < HEALTH_TTL_S * 5:
                    pass  # a put was refused OOM just now: keep saying so a while
                else:
                    health = (True, None, None)
            self._health = (health, now)
            return health
        finally:
            self._health_lock.release()

    def close(self) -> None:
        """Close the connection pools."""
        self._redis.close()
        self._probe.close()

    # -- internals ---------------------------------------------------------------------

    def _key(self, plan_id: str, part: str) -> str:
        return f"{self._prefix}plan:{{{plan_id}}}:{part}"

    def _head(self, plan_id: str) -> list[str | int | bytes]:
        """ARGV[1..4] of every script."""
        return [self._prefix, plan_id, repr(time.time()), self._max_bytes]

    def _note(self, health: _Health) -> None:
        """Record the outcome of an operation as the store's health, as of now."""
        self._health = (health, time.monotonic())

    @contextlib.contextmanager
    def _errors(self) -> Iterator[None]:
        """Turn Redis's failures into StoreFullError (OOM) or StoreUnavailableError."""
        try:
            yield
        except redis.exceptions.RedisError as exc:
            self._fail(exc)

    def _fail(self, exc: redis.exceptions.RedisError) -> NoReturn:
        if isinstance(exc, redis.exceptions.OutOfMemoryError) or str(exc).startswith("OOM"):
            self._note((False, "store_full", f"Redis is out of memory: {exc}"))
            raise StoreFullError(f"Redis refused the write: {exc}") from exc
        self._note((False, "store_unavailable", f"Redis cannot be used: {exc}"))
        raise StoreUnavailableError(f"Redis cannot be used: {exc}") from exc

    def _plan_manifest(self, plan_id: str) -> PlanManifest | None:
        with self._errors():
            content = _bytes(self._redis.get(self._key(plan_id, "manifest")))
        return None if content is None else PlanManifest.decode(plan_id, content)

    @staticmethod
    def _artefact_blocks(
        plan_id: str, name: str, plan: bytes | None, content: bytes | None
    ) -> Blocks | None:
        """The blocks of artefact ``name`` in the manifests read; None if the plan or the
        artefact is not stored."""
        if plan is None or content is None or PlanManifest.decode(plan_id, plan) is None:
            return None
        manifest = ArtefactManifest.decode(plan_id, content)
        return None if manifest is None else manifest.artefacts.get(name)

    def _get_part(self, plan_id: str, part: str) -> bytes | None:
        """A verified part (manifest and value read in one MGET); refreshes recency."""
        check_plan_id(plan_id)
        with self._errors():
            replies = self._redis.mget([self._key(plan_id, "manifest"), self._key(plan_id, part)])
        content, data = _bytes(replies[0]), _bytes(replies[1])
        manifest = None if content is None else PlanManifest.decode(plan_id, content)
        if manifest is None:
            return None
        self._check(plan_id, part, manifest.expected(part), data)
        self._touch(plan_id)
        assert data is not None
        return data

    def _open(self, plan_id: str, part: str, blocks: Blocks) -> RedisArtefact:
        """A reader of ``part``, hashed in full unless this object did within
        ``VERIFIED_TTL_S``; refreshes recency."""
        self._touch(plan_id)
        age = self._verified.age((plan_id, part, blocks.record.sha256))
        if age is not None and age < VERIFIED_TTL_S:
            return RedisArtefact(self, plan_id, part, blocks, None)
        with self._errors():
            data = _bytes(self._redis.get(self._key(plan_id, part)))
        self._check(plan_id, part, blocks.record, data)
        assert data is not None
        self._verified.add((plan_id, part, blocks.record.sha256))
        return RedisArtefact(self, plan_id, part, blocks, data)

    @staticmethod
    def _check(plan_id: str, part: str, expected: Record, data: bytes | None) -> None:
        if data is None:
            raise CorruptPlanError(plan_id, f"its {part} is missing")
        if len(data) != expected.size or hashlib.sha256(data).hexdigest() != expected.sha256:
            raise CorruptPlanError(
                plan_id, f"its {part} does not match its manifest ({len(data)} bytes)"
            )

    def _getrange(self, plan_id: str, part: str, start: int, end: int) -> bytes:
        with self._errors():
            data = _bytes(self._redis.getrange(self._key(plan_id, part), start, end))
        return data or b""

    def _forget(self, plan_id: str, part: str, blocks: Blocks) -> None:
        self._verified.discard((plan_id, part, blocks.record.sha256))

    def _touch(self, plan_id: str) -> None:
        """Refresh the plan's recency (best effort: a full Redis refuses even this)."""
        age = self._touched.age((plan_id,))
        if age is not None and age < RECENCY_RESOLUTION_S:
            return
        with contextlib.suppress(redis.exceptions.RedisError):
            self._redis.zadd(self._prefix + "recency", {plan_id: time.time()}, xx=True)
            self._touched.add((plan_id,))
