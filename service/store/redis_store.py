"""The Redis store: :class:`RedisPlanStore`, plans in one Redis shared by every replica.

The same contract as the file store, with each write one Lua script that Redis runs
atomically, and the bound kept by our own eviction (Redis runs with ``noeviction``).
Key layout, scripts, the bound, availability and durability: docs/store.md.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from types import TracebackType
from typing import NoReturn

import redis
import redis.exceptions
from redis.backoff import NoBackoff
from redis.commands.core import Script
from redis.retry import Retry

from .errors import (
    ARTEFACT_NAMES,
    CorruptPlanError,
    StoreAccountingError,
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
"""Seconds to open a connection to Redis (a stalled Redis still accepts connections:
the kernel completes them, so a stall is found by the read timeout)."""

SOCKET_TIMEOUT_S = 2.0
"""Seconds each send or receive on a connection may take (a put of the largest plan
moves ~70 MB, sent in chunks, each bounded by it): a stalled Redis fails a command after
about this long. Retried once on a fresh connection only after a connection error (a
pooled connection is stale after Redis restarts), never after a timeout, which would
only double the wait."""

HEALTH_TTL_S = 1.0
"""Seconds :meth:`RedisPlanStore.health` reuses its last answer."""

HEALTH_TIMEOUT_S = 0.05
"""Seconds the health probe waits for Redis (it runs on the event loop)."""

VERIFIED_ENTRIES = 4096
"""Responses and artefacts a store object remembers having hashed in full (LRU)."""

VERIFIED_TTL_S = 60.0
"""Seconds a full verification is trusted by :meth:`RedisPlanStore.open_response` and
:meth:`RedisPlanStore.open_artefact`."""

RECOUNT_MAX_PLANS = 100_000
"""Most plans a write recounts the running total over, in its script, when it finds the
total invalid (~17 us per plan: Redis runs nothing else meanwhile, and answers others
BUSY after 5 s); beyond, the write raises StoreAccountingError and
:meth:`RedisPlanStore.recount` must be run (docs/store.md)."""

_FORCE_RECOUNT = 10**15
"""A recount budget no store reaches (:meth:`RedisPlanStore.recount`)."""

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

logger = logging.getLogger("holoplan.store")

_LUA_COMMON = """#!lua
local prefix = ARGV[1]
local id = ARGV[2]
local now = ARGV[3]
local max = tonumber(ARGV[4])
local budget = tonumber(ARGV[5])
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
    if not victim then return total, evicted, true end
    total = total - drop(victim)
    evicted = evicted + 1
  end
  return total, evicted, false
end
local function recount()
  local sum = 0
  for _, pid in ipairs(redis.call('ZRANGE', recency_key, 0, -1)) do
    for _, part in ipairs(parts) do sum = sum + redis.call('STRLEN', key(pid, part)) end
  end
  return sum
end
local function recountable() return redis.call('ZCARD', recency_key) <= budget end
-- The running total as read, if valid: a decimal integer, at most the bound or else at
-- most what Redis holds (over the bound is right after the bound was lowered, or with
-- one plan larger than it); missing is valid (0) only for a store without plans.
local raw = redis.pcall('GET', total_key)
local read = nil
if type(raw) == 'string' and #raw <= 15 and string.match(raw, '^%d+$') then
  read = tonumber(raw)
  if read > max then
    local used = tonumber(string.match(redis.call('INFO', 'memory'), 'used_memory:(%d+)'))
    if used ~= nil and read > used then read = nil end
  end
elseif raw == false and redis.call('ZCARD', recency_key) == 0 then
  read = 0
end
local replaced = nil
local total = read
if read == nil then
  if type(raw) == 'string' then replaced = '"' .. string.sub(raw, 1, 40) .. '"'
  elseif raw == false then replaced = '(missing)'
  else replaced = '(not a string)' end
  if recountable() then total = recount() end
end
local function finish(outcome, t, exhausted)
  if t < 0 or exhausted then
    if recountable() then
      local exact = recount()
      if exact ~= t and replaced == nil then replaced = string.format('%d', t) end
      t = exact
    elseif t < 0 then
      redis.call('DEL', total_key)
      return {outcome, replaced or string.format('%d', t), -1}
    end
  end
  if t ~= read then redis.call('SET', total_key, string.format('%d', t)) end
  return {outcome, replaced or '', t}
end
local function refuse()
  return redis.error_reply('HOLOPLAN_ACCOUNTING the running total of bytes is ' ..
    replaced .. ', and recounting it over more than ' .. budget .. ' plans is refused')
end
""".replace("PARTS", ", ".join(f"'{p}'" for p in _PARTS))
"""Shared head of the scripts: ARGV[1..5] = prefix, plan id, now, max_bytes, the recount
budget (plans). It reads the running total and validates it (``read``, nil if invalid),
recounting it from the plans in ``recency`` when invalid and the plans are within the
budget (``total``, nil if not; ``replaced``, the invalid value, for the warning).
``finish`` writes the total (recounted when it went negative or eviction ran out of
plans) and returns {outcome, replaced or '', total} (total -1: unknown, deleted)."""

_PUT = (
    _LUA_COMMON
    + """
-- ARGV[6] request, ARGV[7] response, ARGV[8] manifest; the plan's artefacts are kept
if total == nil then return refuse() end
local old = redis.call('STRLEN', key(id, 'log'))
for _, part in ipairs({PLAN_PARTS}) do old = old + redis.call('STRLEN', key(id, part)) end
redis.call('DEL', key(id, 'log'))
local evicted, exhausted
total, evicted, exhausted = evict(total - old + #ARGV[6] + #ARGV[7] + #ARGV[8], id)
redis.call('SET', key(id, 'request'), ARGV[6])
redis.call('SET', key(id, 'response'), ARGV[7])
redis.call('SET', key(id, 'manifest'), ARGV[8])
redis.call('ZADD', recency_key, now, id)
return finish(evicted, total, exhausted)
""".replace("PLAN_PARTS", ", ".join(f"'{p}'" for p in _PLAN_PARTS))
)
"""Store a plan: replace its request, response and manifest (and drop a log of the layout
before), evict, then write them, the manifest last."""

_PUT_ARTEFACT = (
    _LUA_COMMON
    + """
-- ARGV[6] name, ARGV[7] data, ARGV[8] the artefacts' manifest it extends ('' for none),
-- ARGV[9] the new one
if total == nil then return refuse() end
if redis.call('EXISTS', key(id, 'manifest')) == 0 then return finish(-1, total, false) end
local current = redis.call('GET', key(id, 'artefacts')) or ''
if current ~= ARGV[8] then return finish(-2, total, false) end
local old = redis.call('STRLEN', key(id, ARGV[6])) + #current
local evicted, exhausted
total, evicted, exhausted = evict(total - old + #ARGV[7] + #ARGV[9], id)
redis.call('SET', key(id, ARGV[6]), ARGV[7])
redis.call('SET', key(id, 'artefacts'), ARGV[9])
redis.call('ZADD', recency_key, now, id)
return finish(evicted, total, exhausted)
"""
)
"""Add an artefact to a stored plan, if its artefacts' manifest is still the one read
(-1: no such plan; -2: the artefacts' manifest changed since, read it again)."""

_DELETE = (
    _LUA_COMMON
    + """
local existed = redis.call('EXISTS', key(id, 'manifest'))
local freed = drop(id)
if total == nil then return {existed, replaced, -1} end  -- left invalid: the next put reports it
return finish(existed, total - freed, false)
"""
)
"""Remove a plan's keys; 1 if it had a manifest. Deletes even when the total is invalid
and cannot be recounted (the total is then left as it is)."""

_RECOUNT = (
    _LUA_COMMON
    + """
-- ARGV[6] '1': recount even if the total is valid
if total == nil then return refuse() end
if ARGV[6] == '1' and read ~= nil then
  local exact = recount()
  if exact ~= total and replaced == nil then replaced = string.format('%d', total) end
  total = exact
end
return finish(redis.call('ZCARD', recency_key), total, false)
"""
)
"""The number of plans, and the running total (validated as every script does, or
recounted with ARGV[6] = '1')."""

_ARTEFACT_ATTEMPTS = 5
"""Tries of put_artefact when concurrent writers change the manifest under it."""


def _text(value: object) -> str:
    """A reply of Redis that is a string, decoded ('' for none)."""
    data = _bytes(value)
    return "" if data is None else data.decode("utf-8", "replace")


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
            retry=Retry(NoBackoff(), 1, supported_errors=(redis.exceptions.ConnectionError,)),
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
        self._recount_script = self._redis.register_script(_RECOUNT)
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
        written), StoreUnavailableError when Redis cannot be reached, StoreAccountingError
        when the running total is invalid and cannot be recounted (nothing written).
        """
        check_plan_id(plan_id)
        manifest = PlanManifest.of(request_json, response_json).encode(plan_id)
        self._run(self._put_script, plan_id, request_json, response_json, manifest)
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
        return bool(self._run(self._delete_script, plan_id))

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
            outcome = self._run(
                self._artefact_script, plan_id, name, data, current or b"", extended
            )
            if outcome == -1:
                return False
            if outcome != -2:
                self._note((True, None, None))
                return True
        raise StoreUnavailableError(
            f"the artefacts of plan {plan_id} kept changing", unreachable=False
        )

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
        """``plans``: stored plans; ``bytes``: the running total against the bound
        (validated, and recounted if invalid, as every write does)."""
        with self._errors():
            pipe = self._redis.pipeline(transaction=True)
            pipe.zcard(self._prefix + "recency")
            pipe.get(self._prefix + "bytes")
            plans, total = pipe.execute(raise_on_error=False)  # a total of another type too
        if isinstance(plans, int) and isinstance(total, bytes | None):
            if total is None and not plans:
                return {"plans": 0, "bytes": 0}
            if total and total.isdigit() and len(total) <= 15 and int(total) <= self._max_bytes:
                return {"plans": plans, "bytes": int(total)}
        plans, _, counted = self._script(self._recount_script, "0", "0")
        return {"plans": plans, "bytes": counted}

    def recount(self) -> dict[str, int]:
        """Recount the running total from the stored plans, whatever it holds, in one
        script without a budget (~17 us per plan, Redis serving nothing else meanwhile;
        waited for without a timeout): what an operator runs after StoreAccountingError.
        Returns :meth:`stats`."""
        patient = redis.Redis.from_url(
            self._url, socket_connect_timeout=CONNECT_TIMEOUT_S, socket_timeout=None
        )
        try:
            plans, _, counted = self._script(
                self._recount_script, "0", "1", budget=_FORCE_RECOUNT, client=patient
            )
        finally:
            patient.close()
        return {"plans": plans, "bytes": counted}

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

    def _head(self, plan_id: str, budget: int) -> list[str | int | bytes]:
        """ARGV[1..5] of every script."""
        return [self._prefix, plan_id, repr(time.time()), self._max_bytes, budget]

    def _run(self, script: Script, plan_id: str, *args: str | bytes) -> int:
        """Run a write script on ``plan_id``; its outcome (see _LUA_COMMON's ``finish``)."""
        outcome, _, _ = self._script(script, plan_id, *args)
        return outcome

    def _script(
        self,
        script: Script,
        plan_id: str,
        *args: str | bytes,
        budget: int | None = None,
        client: redis.Redis | None = None,
    ) -> tuple[int, str, int]:
        """Run a script (on ``client``, default the store's); (outcome, the invalid total
        it found or '', the total it wrote, -1 if none).

        Logs a warning when the script found the running total invalid and recounted it,
        an error when it could not.
        """
        if budget is None:
            budget = RECOUNT_MAX_PLANS
        with self._errors():
            reply = script(keys=[], args=[*self._head(plan_id, budget), *args], client=client)
        outcome, replaced, total = int(reply[0]), _text(reply[1]), int(reply[2])
        if replaced and total >= 0:
            logger.warning(
                "the Redis store's running total of bytes was %s, not what it holds:"
                " recounted from the stored plans, %d B",
                replaced,
                total,
            )
        elif replaced:
            logger.error(
                "the Redis store's running total of bytes is %s and was not recounted (more"
                " than %d plans): writes are refused until RedisPlanStore.recount() is run",
                replaced,
                budget,
            )
        return outcome, replaced, total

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
        message = str(exc)
        if isinstance(exc, redis.exceptions.OutOfMemoryError) or message.startswith("OOM"):
            self._note((False, "store_full", f"Redis is out of memory: {exc}"))
            raise StoreFullError(f"Redis refused the write: {exc}") from exc
        if message.startswith("HOLOPLAN_ACCOUNTING "):
            detail = message.removeprefix("HOLOPLAN_ACCOUNTING ")
            logger.error(
                "the Redis store refuses writes: %s; run RedisPlanStore.recount() (docs/store.md)",
                detail,
            )
            self._note((False, "store_unavailable", f"the Redis store refuses writes: {detail}"))
            raise StoreAccountingError(f"the Redis store refuses writes: {detail}") from exc
        self._note((False, "store_unavailable", f"Redis cannot be used: {exc}"))
        unreachable = isinstance(
            exc, (redis.exceptions.ConnectionError, redis.exceptions.TimeoutError)
        ) or message.startswith("BUSY")
        raise StoreUnavailableError(
            f"Redis cannot be used: {exc}", unreachable=unreachable
        ) from exc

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
