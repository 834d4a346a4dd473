"""The on-disk plan store: each plan's response JSON and MCAP log, bounded in size.

Layout, sharded by the first two hex characters of the plan id::

    root/.lock                      flock: held exclusively to commit, delete or evict
    root/.usage                     running total of the store's bytes (a cache, see below)
    root/ab/<id>.json               the response
    root/ab/<id>.mcap               the log (absent for a plan stored without one)
    root/ab/<id>.figure.png         named artefacts (``ARTEFACT_NAMES``), added later by
    root/ab/<id>.figure.svg           :meth:`PlanStore.put_artefact` (absent until then)
    root/ab/<id>.manifest.json      sha256 and size of each artefact: the commit marker

A put writes every file of the plan to a temp file in its shard
(``.<id>.<kind>.<random>.tmp``), then flushes their data (``fdatasync``, the three at
once: two on a small pool of sync threads, one in the caller), then, holding
the lock, ``os.replace``s them into place, manifest last, and then fsyncs the shard
directory once. A plan without a valid manifest does not exist for readers, and a reader
never sees a partial file. Readers take no lock; they verify every artefact against the
manifest and retry when a concurrent put or eviction replaced the manifest under them.

Durability: a put returns only after (1) the data of all three files reached the disk
and (2) the directory holding their names did: once it returns, the plan survives a
crash. Four syncs per put (three data, one directory; there used to be five: each temp
fsynced as it was written, and the directory fsynced after the artefacts and again after
the manifest). Giving up the directory fsync between the artefacts' renames and the
manifest's loses nothing that was promised: before the single directory fsync returns
the put is not acknowledged, and a crash in that window can at worst leave the manifest
durable without the new artefacts' names, which readers detect (size and sha256 differ
or the file is missing): the plan is reported corrupt, never served, and a re-POST
replaces it. Puts of the same id carry identical bytes, so an old artefact left in place
verifies anyway. The data syncs still precede every rename, so no durable name ever
points to unsynced data. Deletion and eviction unlink a plan's manifest and fsync the
directory before unlinking its artefacts, so a durable manifest never outlives them.

Size bound, in O(1) per put: ``root/.usage`` holds the bytes of every plan file
(artefacts and manifests of committed plans and leftovers of killed puts; not temp
files). Every change to the store's files happens under the exclusive lock and updates
the total there, from the sizes of the few files it touches. The total is a cache,
rebuilt by a full scan of the store ("reconciling": the scan also removes stale temp
files and the artefacts of killed puts, and orders the plans by recency) when the file
is missing or unreadable, every ``RECONCILE_PUTS`` puts, on the first put of each
PlanStore object (so a restarted service starts from the truth), and when eviction has
run out of candidates from the last scan. It is rewritten in place and never fsynced: a
crash of the machine restarts the service, and its first put rescans; a writer killed in
a put leaves at most that one put miscounted, until the next scan. Commits hold the lock
exclusively, but only for the renames and the total's update (microseconds); the data
syncs before and the directory fsync after run outside it, concurrently with other puts.
When a put takes the total over ``max_bytes``
it evicts least-recently-used plans (recency: the manifest's mtime, which reads
refresh) from the candidates of the last scan, each one checked with a stat to be
unchanged since (a plan read since is newer than every unchanged one, and one gone is
skipped), so eviction too costs O(1) per victim in the steady state of a full store.

Verification once per file, not per read: an artefact is hashed in full the first time
a PlanStore object reads it, and the result is remembered (a bounded LRU of
``VERIFIED_ENTRIES`` entries) under the file's identity and metadata: plan id, kind, the
manifest's sha256 and size, and the open file's device, inode, size, mtime_ns and
ctime_ns. A later read whose ``fstat`` matches reads only the bytes it asks for (a
``pread`` of the same open file) and checks the ``fstat`` again after reading; any
difference (the file was replaced, rewritten in place, or its times were set back:
``utime`` itself changes ctime) means a full verification again, so a file damaged
through the file system is never served. Two limits, accepted for keeping range reads
O(bytes read): a file modified within the file system's timestamp granularity of its
verification could keep the same metadata, so a file changed less than
``RACY_WINDOW_S`` before it is verified is never remembered (the "racy git" rule);
and damage that bypasses the file system (bit rot on the medium, writes to the raw
device) changes no metadata, so it is found only when the remembered result expires,
``VERIFIED_TTL_S`` after the verification, or the process restarts.

Named artefacts (the figures of a plan, rendered on first request): ``put_artefact``
writes the artefact to a temp file and syncs it outside the lock; then, holding the
lock, it reads the plan's current manifest, writes and syncs a new one that adds the
artefact's sha256 and size, replaces the artefact and then the manifest (manifest last,
as a put does) and updates the running total by the few files it replaced; the shard is
fsynced before it returns. The manifest is synced under the lock (one small file, for
a rare operation) so that no concurrent put or second artefact can be lost between
reading the manifest and replacing it. A crash before it returns leaves either the old
manifest (the new artefact unreferenced: counted, harmless, replaced by the next
``put_artefact``) or the new one without the artefact's name (reported corrupt, as
above). A damaged artefact raises CorruptPlanError; the plan's response and log are not
affected. A put of the plan (re-POST) drops its named artefacts (they are rendered
again); eviction and deletion remove them with the plan.

Puts of the same id must carry identical bytes (plans are deterministic): the last
replace wins. The store holds at most ``max_bytes`` (artefacts plus manifests) after
each put, evicting least-recently-used plans; reads refresh recency.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import tempfile
import threading
import time
import zlib
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

PLAN_ID_PATTERN = re.compile(r"^[0-9a-f]{64}$")
"""A plan id: the lowercase sha256 hex digest of the plan's canonical request."""

STALE_TEMP_AGE_S = 3600.0
"""A temp file older than this (s) was left by a killed writer, not a slow one."""

MANIFEST_FORMAT = 1
"""Version of the manifest layout, stored in every manifest."""

LOCK_NAME = ".lock"
"""Name of the lock file in the store root."""

USAGE_NAME = ".usage"
"""Name of the file in the store root that holds the running total of its bytes."""

RECONCILE_PUTS = 4096
"""Puts after which the running total is rebuilt by a full scan, bounding any drift."""

_USAGE_FORMAT = b"holoplan-store-usage 1 bytes=%020d puts=%010d "
"""The usage file up to its CRC: fixed width, so it is rewritten in place."""
_USAGE_CRC_FORMAT = b"crc=%08x\n"
"""The end of the usage file: the CRC-32 of what precedes it."""
_USAGE_PATTERN = re.compile(
    rb"^holoplan-store-usage 1 bytes=(\d{20}) puts=(\d{10}) crc=([0-9a-f]{8})\n$"
)

VERIFIED_ENTRIES = 4096
"""Verified artefacts a PlanStore object remembers (LRU), so reads need not rehash them."""

VERIFIED_TTL_S = 60.0
"""Seconds a verification is trusted before the next read hashes the file again (bounds
how long damage that changes no file metadata, e.g. bit rot, can go unnoticed)."""

RACY_WINDOW_S = 1.0
"""A file changed less than this (s) before its verification is not remembered: a change
within the timestamp granularity could leave its mtime and ctime as they were."""

_HASH_CHUNK = 1 << 20
"""Bytes read at a time while hashing an artefact."""

_READ_ATTEMPTS = 3
"""Reads retried when a concurrent put or eviction replaces the manifest under them."""

_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""errno values meaning the disk or the quota is full."""

ARTEFACT_NAMES = frozenset({"figure.png", "figure.svg"})
"""Names of the artefacts :meth:`PlanStore.put_artefact` accepts (files ``<id>.<name>``)."""

_SUFFIXES = ("json", "mcap", "manifest.json")
"""A plan's files written by a put, ``<id>.<suffix>``, in the order they are replaced:
manifest last."""
_ARTEFACT_SUFFIXES = tuple(sorted(ARTEFACT_NAMES))
"""The suffixes of the named artefacts' files."""
_ALL_SUFFIXES = ("json", "mcap", *_ARTEFACT_SUFFIXES, "manifest.json")
"""Every file a plan can have, manifest last."""
_TEMP_KINDS = {
    "json": "json",
    "mcap": "mcap",
    "manifest.json": "manifest",
    **{name: name.replace(".", "-") for name in _ARTEFACT_SUFFIXES},
}
"""The kind in a temp file's name (``.<id>.<kind>.<random>.tmp``) for each suffix."""
_SHARD_PATTERN = re.compile(r"^[0-9a-f]{2}$")
_FILE_PATTERN = re.compile(
    r"^(?P<id>[0-9a-f]{64})\.(?P<kind>json|mcap|figure\.png|figure\.svg|manifest\.json)$"
)
_TEMP_PATTERN = re.compile(
    r"^\.[0-9a-f]{64}\.(?:json|mcap|figure-png|figure-svg|manifest)\.\w+\.tmp$"
)
_SHA256_PATTERN = re.compile(r"^[0-9a-f]{64}$")

_Kind = str
"""What is read: ``"response"``, ``"log"`` or a name of ``ARTEFACT_NAMES``."""


class StoreError(Exception):
    """Base class of every error the plan store raises on purpose."""


class InvalidPlanIdError(StoreError):
    """A plan id is not 64 lowercase hex characters (checked before any file access)."""

    def __init__(self, plan_id: object) -> None:
        shown = repr(plan_id)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        super().__init__(f"plan id must be 64 lowercase hex characters; got {shown}")
        self.plan_id = plan_id


class CorruptPlanError(StoreError):
    """A stored artefact is missing or does not match the sha256 and size in its manifest."""

    def __init__(self, plan_id: str, detail: str = "") -> None:
        message = f"plan {plan_id} is corrupt"
        super().__init__(f"{message}: {detail}" if detail else message)
        self.plan_id = plan_id


class StoreFullError(StoreError):
    """The store cannot take the plan now: the disk or the quota ran out (ENOSPC/EDQUOT),
    or a shared store is out of memory; nothing of the put is left behind."""


class StoreUnavailableError(StoreFullError):
    """A shared store (Redis) cannot be reached, or did not answer in time.

    A subclass of StoreFullError so that a caller that degrades on a full store (returns
    the plan without storing it) degrades the same way when the store is down; readers
    answer it with 503 ``store_unavailable``.
    """


def check_artefact_name(name: str) -> None:
    """Raise ValueError unless ``name`` is one of ``ARTEFACT_NAMES``."""
    if name not in ARTEFACT_NAMES:
        raise ValueError(f"artefact name must be one of {sorted(ARTEFACT_NAMES)}; got {name!r}")


def is_plan_id(value: str) -> bool:
    """Whether ``value`` is a well-formed plan id (64 lowercase hex characters)."""
    return isinstance(value, str) and PLAN_ID_PATTERN.fullmatch(value) is not None


def _check_plan_id(plan_id: str) -> None:
    """Raise InvalidPlanIdError unless ``plan_id`` is well formed."""
    if not is_plan_id(plan_id):
        raise InvalidPlanIdError(plan_id)


@dataclass(frozen=True)
class _Artefact:
    """What the manifest records about one artefact."""

    sha256: str
    size: int

    @classmethod
    def of(cls, data: bytes) -> _Artefact:
        """The record of ``data``."""
        return cls(sha256=hashlib.sha256(data).hexdigest(), size=len(data))

    @classmethod
    def parse(cls, value: Any) -> _Artefact | None:
        """The record in a decoded manifest entry, or None if it is malformed."""
        if not isinstance(value, dict):
            return None
        sha, size = value.get("sha256"), value.get("size")
        if not (isinstance(sha, str) and _SHA256_PATTERN.fullmatch(sha)):
            return None
        if not isinstance(size, int) or isinstance(size, bool) or size < 0:
            return None
        return cls(sha256=sha, size=size)

    def to_json(self) -> dict[str, Any]:
        """The manifest entry."""
        return {"sha256": self.sha256, "size": self.size}


@dataclass(frozen=True)
class _Manifest:
    """A plan's commit marker: its artefacts' records, and the inode it was read from."""

    response: _Artefact
    log: _Artefact | None
    inode: int = 0
    artefacts: dict[str, _Artefact] = field(default_factory=dict)
    """The named artefacts (``ARTEFACT_NAMES``) stored with the plan so far."""

    def encode(self, plan_id: str) -> bytes:
        """The manifest file's content (``artefacts`` only when there are some, so a
        plan's manifest without them is what it was before they existed)."""
        body: dict[str, Any] = {
            "format": MANIFEST_FORMAT,
            "plan_id": plan_id,
            "response": self.response.to_json(),
            "log": None if self.log is None else self.log.to_json(),
        }
        if self.artefacts:
            body["artefacts"] = {n: a.to_json() for n, a in sorted(self.artefacts.items())}
        return json.dumps(body, sort_keys=True, separators=(",", ":")).encode("ascii")

    def expected(self, kind: _Kind) -> _Artefact | None:
        """The record of ``kind`` (response, log or an artefact's name); None if absent."""
        if kind == "response":
            return self.response
        if kind == "log":
            return self.log
        return self.artefacts.get(kind)

    @classmethod
    def decode(cls, plan_id: str, content: bytes, inode: int) -> _Manifest | None:
        """The manifest in ``content``, or None if it is not a valid manifest of ``plan_id``."""
        try:
            body = json.loads(content)
        except (UnicodeDecodeError, ValueError):
            return None
        if not isinstance(body, dict):
            return None
        if body.get("format") != MANIFEST_FORMAT or body.get("plan_id") != plan_id:
            return None
        response = _Artefact.parse(body.get("response"))
        if response is None or "log" not in body:
            return None
        log = None if body["log"] is None else _Artefact.parse(body["log"])
        if body["log"] is not None and log is None:
            return None
        raw = body.get("artefacts", {})
        if not isinstance(raw, dict) or not set(raw) <= ARTEFACT_NAMES:
            return None
        artefacts = {name: _Artefact.parse(value) for name, value in raw.items()}
        if any(a is None for a in artefacts.values()):
            return None
        return cls(
            response=response,
            log=log,
            inode=inode,
            artefacts={n: a for n, a in artefacts.items() if a is not None},
        )


@dataclass
class _PlanFiles:
    """The files of one plan id found by a scan of its shard."""

    shard: Path
    manifest_mtime_ns: int | None = None
    sizes: dict[str, int] = field(default_factory=dict)
    """File name -> size in bytes."""

    @property
    def size(self) -> int:
        """Bytes on disk of all the plan's files."""
        return sum(self.sizes.values())


def _write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd``, looping over short writes."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _sync_data(fd: int) -> None:
    """Flush a file's data and the metadata needed to read it back (its size) to disk."""
    if hasattr(os, "fdatasync"):
        os.fdatasync(fd)
    else:  # pragma: no cover - macOS has no fdatasync
        os.fsync(fd)


SYNC_THREADS = 16
"""Threads that run a put's data syncs beside its own (a sync waits on the disk, not
the CPU, and releases the GIL)."""
_SYNC_POOL = ThreadPoolExecutor(max_workers=SYNC_THREADS, thread_name_prefix="holoplan-sync")


def _sync_all(fds: list[int]) -> None:
    """``fdatasync`` every fd, concurrently; returns when all are durable, raising the
    first failure (after every sync has finished)."""
    pending = [_SYNC_POOL.submit(_sync_data, fd) for fd in fds[:-1]]
    error: BaseException | None = None
    try:
        if fds:
            _sync_data(fds[-1])
    except BaseException as exc:
        error = exc
    for future in pending:
        try:
            future.result()
        except BaseException as exc:
            error = error or exc
    if error is not None:
        raise error


def _fsync_dir(path: Path) -> None:
    """fsync a directory, making the renames and unlinks in it durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _make_dir(path: Path) -> None:
    """Create ``path`` and missing parents, fsyncing each new directory's parent."""
    try:
        path.mkdir()
    except FileExistsError:
        return
    except FileNotFoundError:
        _make_dir(path.parent)
        try:
            path.mkdir()
        except FileExistsError:
            return
    _fsync_dir(path.parent)


def _unlink(path: Path) -> None:
    """Remove ``path`` if it exists."""
    path.unlink(missing_ok=True)


def _size(path: Path) -> int:
    """Bytes of the file at ``path``; 0 if there is none."""
    try:
        return os.stat(path).st_size
    except FileNotFoundError:
        return 0


@dataclass(frozen=True)
class _Candidate:
    """A committed plan seen by the last full scan, as eviction considers it."""

    mtime_ns: int
    """Its manifest's mtime at the scan, ns: its recency then."""
    plan_id: str


@dataclass
class _Usage:
    """The running total kept in ``root/.usage``."""

    total: int
    """Bytes of every plan file (artefacts, manifests, leftovers of killed puts), B."""
    puts: int
    """Puts since the total was last rebuilt by a full scan."""

    def encode(self) -> bytes:
        """The usage file's content (fixed width)."""
        body = _USAGE_FORMAT % (self.total, self.puts)
        return body + _USAGE_CRC_FORMAT % zlib.crc32(body)

    @classmethod
    def decode(cls, content: bytes) -> _Usage | None:
        """The usage in ``content``, or None if it is not a valid usage file."""
        match = _USAGE_PATTERN.fullmatch(content)
        if match is None or zlib.crc32(content[: match.start(3) - 4]) != int(match[3], 16):
            return None
        return cls(total=int(match[1]), puts=int(match[2]))


class _Locked:
    """What a holder of the exclusive lock may do: read and write the running total."""

    def __init__(self, usage_fd: int) -> None:
        self._fd = usage_fd

    def read_usage(self) -> _Usage | None:
        """The running total, or None if the file is missing, empty or damaged."""
        return _Usage.decode(os.pread(self._fd, 2 * _USAGE_SIZE, 0))

    def write_usage(self, usage: _Usage) -> None:
        """Rewrite the running total in place (not fsynced: it is a cache, see module)."""
        data = usage.encode()
        if os.pwrite(self._fd, data, 0) != len(data):
            raise OSError(errno.EIO, "short write of the store's usage file")
        os.ftruncate(self._fd, len(data))

    def invalidate(self) -> None:
        """Make the next holder rebuild the total by a full scan."""
        os.ftruncate(self._fd, 0)


_USAGE_SIZE = len(_Usage(0, 0).encode())
"""Bytes of the usage file."""


@dataclass(frozen=True)
class _FileKey:
    """What a verification is remembered under: the artefact expected, the file seen."""

    plan_id: str
    kind: _Kind
    sha256: str
    size: int
    dev: int
    ino: int
    mtime_ns: int
    ctime_ns: int

    @classmethod
    def of(cls, plan_id: str, kind: _Kind, expected: _Artefact, st: os.stat_result) -> _FileKey:
        """The key of the open file ``st`` (an ``fstat``) read as ``expected``."""
        return cls(
            plan_id=plan_id,
            kind=kind,
            sha256=expected.sha256,
            size=st.st_size,
            dev=st.st_dev,
            ino=st.st_ino,
            mtime_ns=st.st_mtime_ns,
            ctime_ns=st.st_ctime_ns,
        )


class _Verified:
    """A bounded LRU of the files found to match their manifest, and when (monotonic s)."""

    def __init__(self, entries: int) -> None:
        self._entries = entries
        self._lock = threading.Lock()
        self._seen: OrderedDict[_FileKey, float] = OrderedDict()

    def fresh(self, key: _FileKey) -> bool:
        """Whether ``key`` was verified less than ``VERIFIED_TTL_S`` ago."""
        now = time.monotonic()
        with self._lock:
            at = self._seen.get(key)
            if at is None:
                return False
            if now - at > VERIFIED_TTL_S:
                del self._seen[key]
                return False
            self._seen.move_to_end(key)
            return True

    def add(self, key: _FileKey) -> None:
        """Remember ``key`` as verified now, unless the file changed too recently."""
        changed_ns = max(key.mtime_ns, key.ctime_ns)
        if time.time_ns() - changed_ns < RACY_WINDOW_S * 1e9:
            return
        with self._lock:
            self._seen[key] = time.monotonic()
            self._seen.move_to_end(key)
            while len(self._seen) > self._entries:
                self._seen.popitem(last=False)

    def discard(self, key: _FileKey) -> None:
        """Forget ``key``."""
        with self._lock:
            self._seen.pop(key, None)


def _pread_all(fd: int, offset: int, length: int) -> bytes:
    """``length`` bytes of ``fd`` from ``offset`` (fewer only at the end of the file)."""
    parts: list[bytes] = []
    while length > 0:
        chunk = os.pread(fd, min(length, _HASH_CHUNK * 16), offset)
        if not chunk:
            break
        parts.append(chunk)
        offset += len(chunk)
        length -= len(chunk)
    return b"".join(parts)


def _matches(fd: int, expected: _Artefact, *, keep: bool) -> tuple[bool, bytes | None]:
    """Whether the file ``fd`` holds ``expected``'s bytes, and (``keep``) those bytes."""
    digest = hashlib.sha256()
    parts: list[bytes] = []
    offset = 0
    while True:
        chunk = os.pread(fd, _HASH_CHUNK, offset)
        if not chunk:
            break
        digest.update(chunk)
        if keep:
            parts.append(chunk)
        offset += len(chunk)
        if offset > expected.size:
            return False, None
    ok = offset == expected.size and digest.hexdigest() == expected.sha256
    return ok, (b"".join(parts) if ok and keep else None)


class VerifiedArtefact:
    """An open artefact that matched its manifest: read any of its bytes without rehashing.

    Close it (or use it as a context manager). :meth:`read` raises CorruptPlanError if the
    file changed since it was verified (a stored file is never modified in place).
    """

    def __init__(
        self,
        fd: int,
        key: _FileKey,
        verified: _Verified,
        data: bytes | None,
    ) -> None:
        self._fd: int | None = fd
        self._key = key
        self._verified = verified
        self._data = data

    @property
    def size(self) -> int:
        """Bytes of the artefact."""
        return self._key.size

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        """``length`` bytes from ``offset`` (None: to the end), clipped to the artefact."""
        if offset < 0 or (length is not None and length < 0):
            raise ValueError(f"offset and length must be >= 0; got {offset}, {length}")
        end = self.size if length is None else min(self.size, offset + length)
        if offset >= end:
            return b""
        if self._data is not None:
            return self._data[offset:end]
        if self._fd is None:
            raise ValueError("read of a closed artefact")
        data = _pread_all(self._fd, offset, end - offset)
        st = os.fstat(self._fd)
        key = _FileKey.of(self._key.plan_id, self._key.kind, self._expected(), st)
        if key != self._key or len(data) != end - offset:
            self._verified.discard(self._key)
            raise CorruptPlanError(self._key.plan_id, "an artefact changed after it was verified")
        return data

    def _expected(self) -> _Artefact:
        return _Artefact(sha256=self._key.sha256, size=self._key.size)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> VerifiedArtefact:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()


class PlanStore:
    """Plans on disk, committed atomically and durably, bounded by LRU eviction.

    Safe to share between threads and processes on one host (``fcntl.flock``).
    A single plan larger than ``max_bytes`` is still stored; it then evicts every
    other plan and the store stays over the bound until it is itself evicted.

    Parameters
    ----------
    root : Path
        Directory of the store; created on the first put.
    max_bytes : int
        Bound on the bytes of all plans (artefacts and manifests), B.
    """

    def __init__(self, root: Path, *, max_bytes: int) -> None:
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes <= 0:
            raise ValueError(f"max_bytes must be a positive int; got {max_bytes!r}")
        self._root = Path(root)
        self._max_bytes = max_bytes
        self._reconciled = False
        """Whether this object has rebuilt the total by a full scan yet."""
        self._candidates: list[_Candidate] = []
        """Eviction candidates from the last full scan, most recently used first."""
        self._verified = _Verified(VERIFIED_ENTRIES)
        """Artefacts found to match their manifest (see the module docstring)."""
        self._full = False
        """Whether the last put failed with a full disk (reported by :meth:`health`)."""

    @property
    def root(self) -> Path:
        """Directory of the store."""
        return self._root

    @property
    def max_bytes(self) -> int:
        """Bound on the store's size, B."""
        return self._max_bytes

    # -- public API --------------------------------------------------------------------

    def put(self, plan_id: str, response_json: bytes, log_mcap: bytes | None) -> None:
        """Store a plan's response and log (None: no log), then evict down to the bound.

        Raises InvalidPlanIdError for a malformed id, StoreFullError when the disk or
        quota is full (nothing of this put is left behind; earlier plans are intact).
        """
        _check_plan_id(plan_id)
        shard = self._shard(plan_id)
        manifest = _Manifest(
            response=_Artefact.of(response_json),
            log=None if log_mcap is None else _Artefact.of(log_mcap),
        )
        contents = {"json": response_json}
        if log_mcap is not None:
            contents["mcap"] = log_mcap
        contents["manifest.json"] = manifest.encode(plan_id)
        temps: dict[str, Path] = {}
        try:
            _make_dir(shard)
            fds = {}
            try:
                for suffix, data in contents.items():
                    fds[suffix] = self._write_temp(shard, plan_id, suffix, data, temps)
                # All the data is written before the first sync, and the syncs run at
                # once (all but the last on the sync pool), so the file system can flush
                # the three files together.
                _sync_all(list(fds.values()))
            finally:
                for fd in fds.values():
                    os.close(fd)
            with self._locked() as locked:
                self._commit(locked, plan_id, contents, temps)
            # One directory fsync makes the three renames (and an old log's unlink)
            # durable; the put is acknowledged only after it.
            _fsync_dir(shard)
            self._full = False
        except OSError as exc:
            if exc.errno in _FULL_ERRNOS:
                self._full = True
                raise StoreFullError(f"no space to store plan {plan_id}: {exc}") from exc
            raise
        finally:
            for temp in temps.values():
                with contextlib.suppress(OSError):
                    _unlink(temp)

    def get_response(self, plan_id: str) -> bytes | None:
        """The plan's response JSON, or None if no such plan is committed.

        Raises CorruptPlanError if the bytes on disk do not match the manifest.
        """
        return self._read(plan_id, "response")

    def get_log(self, plan_id: str) -> bytes | None:
        """The plan's MCAP log, or None if the plan is unknown or stored without a log.

        Raises CorruptPlanError if the bytes on disk do not match the manifest.
        """
        return self._read(plan_id, "log")

    def open_log(self, plan_id: str) -> VerifiedArtefact | None:
        """The plan's log, open and verified; None if the plan is unknown or has no log.

        Hashes the whole log only if this store has not verified this very file (same
        inode, size, mtime and ctime) within ``VERIFIED_TTL_S``; reads of the returned
        object read only the bytes asked for. Raises CorruptPlanError as get_log does.
        The caller closes it.
        """
        return self._open(plan_id, "log", keep=False)

    def has_log(self, plan_id: str) -> bool:
        """Whether the plan is committed with a log (from the manifest alone)."""
        return self.log_size(plan_id) is not None

    def log_size(self, plan_id: str) -> int | None:
        """The log's size in bytes from the manifest; None if unknown or without a log."""
        _check_plan_id(plan_id)
        manifest = self._load_manifest(plan_id)
        if manifest is None or manifest.log is None:
            return None
        return manifest.log.size

    def delete(self, plan_id: str) -> bool:
        """Remove the plan (manifest first, then artefacts); whether it was committed."""
        _check_plan_id(plan_id)
        if not self._root.is_dir():
            return False
        with self._locked() as locked:
            usage = locked.read_usage()
            manifest_path = self._path(plan_id, "manifest.json")
            freed = sum(_size(self._path(plan_id, s)) for s in _ALL_SUFFIXES)
            try:
                manifest_path.unlink()
            except FileNotFoundError:
                existed = False
            else:
                existed = True
                _fsync_dir(manifest_path.parent)
            for suffix in _ALL_SUFFIXES[:-1]:
                _unlink(self._path(plan_id, suffix))
            if usage is not None:
                locked.write_usage(_Usage(total=max(0, usage.total - freed), puts=usage.puts))
        return existed

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """Store a named artefact (``ARTEFACT_NAMES``) with a committed plan.

        Whether it was stored: False if the plan is not committed (unknown or evicted).
        Within the bound like every file (evicts other plans when over it); durable when
        it returns (module docstring). Raises ValueError for an unknown name,
        InvalidPlanIdError, StoreFullError when the disk is full.
        """
        _check_plan_id(plan_id)
        check_artefact_name(name)
        shard = self._shard(plan_id)
        if self._load_manifest(plan_id) is None:
            return False
        temps: dict[str, Path] = {}
        try:
            fd = self._write_temp(shard, plan_id, name, data, temps)
            try:
                _sync_data(fd)
            finally:
                os.close(fd)
            with self._locked() as locked:
                manifest = self._load_manifest(plan_id)
                if manifest is None:
                    return False
                artefacts = manifest.artefacts | {name: _Artefact.of(data)}
                content = _Manifest(manifest.response, manifest.log, artefacts=artefacts).encode(
                    plan_id
                )
                fd = self._write_temp(shard, plan_id, "manifest.json", content, temps)
                try:
                    _sync_data(fd)
                finally:
                    os.close(fd)
                self._commit_artefact(locked, plan_id, name, len(data), content, temps)
            _fsync_dir(shard)
        except OSError as exc:
            if exc.errno in _FULL_ERRNOS:
                self._full = True
                raise StoreFullError(f"no space to store {name} of plan {plan_id}: {exc}") from exc
            raise
        finally:
            for temp in temps.values():
                with contextlib.suppress(OSError):
                    _unlink(temp)
        return True

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        """A named artefact of the plan; None if the plan or the artefact is not stored.

        Raises CorruptPlanError if its bytes do not match the manifest (the plan's
        response and log are unaffected), ValueError for an unknown name.
        """
        check_artefact_name(name)
        return self._read(plan_id, name)

    def health(self) -> tuple[bool, str | None, str | None]:
        """(ok, code, detail): ``store_full`` while the last put of this object failed
        with a full disk (cleared by the next put that succeeds); no file access."""
        if self._full:
            return False, "store_full", "the disk or quota of the plan store is full"
        return True, None, None

    def stats(self) -> dict[str, int]:
        """``plans``: committed plans; ``bytes``: bytes the store counts against the bound.

        From a full scan (the ground truth, not the running total).
        """
        files = self._scan(remove_stale_temps=False)
        plans = sum(1 for f in files.values() if f.manifest_mtime_ns is not None)
        return {"plans": plans, "bytes": sum(f.size for f in files.values())}

    # -- paths -------------------------------------------------------------------------

    def _shard(self, plan_id: str) -> Path:
        """The shard directory of a (validated) plan id."""
        return self._root / plan_id[:2]

    def _path(self, plan_id: str, suffix: str) -> Path:
        """The final path of one of a (validated) plan's files."""
        return self._shard(plan_id) / f"{plan_id}.{suffix}"

    # -- writing -----------------------------------------------------------------------

    @staticmethod
    def _write_temp(
        shard: Path, plan_id: str, suffix: str, data: bytes, temps: dict[str, Path]
    ) -> int:
        """Write ``data`` to a new temp file in ``shard``, recorded in ``temps``; its fd.

        The data is not synced yet; the caller syncs and closes the returned fd.
        """
        kind = _TEMP_KINDS[suffix]
        fd, name = tempfile.mkstemp(prefix=f".{plan_id}.{kind}.", suffix=".tmp", dir=shard)
        temps[suffix] = Path(name)
        try:
            _write_all(fd, data)
        except BaseException:
            os.close(fd)
            raise
        return fd

    def _commit(
        self, locked: _Locked, plan_id: str, contents: dict[str, bytes], temps: dict[str, Path]
    ) -> None:
        """Replace the plan's files by the temps, manifest last; account; evict if over.

        The running total is updated before the renames, so a writer killed among them
        leaves it counting files that are there (its leftovers are removed by the next
        full scan) rather than missing them.
        """
        old = sum(_size(self._path(plan_id, s)) for s in _ALL_SUFFIXES)
        new = sum(len(data) for data in contents.values())
        usage = locked.read_usage()
        due = usage is None or not self._reconciled or usage.puts + 1 >= RECONCILE_PUTS
        if usage is not None and not due:
            usage = _Usage(total=max(0, usage.total + new - old), puts=usage.puts + 1)
            locked.write_usage(usage)
        try:
            for suffix in _SUFFIXES:
                if suffix in temps:
                    os.replace(temps.pop(suffix), self._path(plan_id, suffix))
            if "mcap" not in contents:
                _unlink(self._path(plan_id, "mcap"))
            for suffix in _ARTEFACT_SUFFIXES:  # the new manifest lists none
                _unlink(self._path(plan_id, suffix))
        except BaseException:
            with contextlib.suppress(OSError):
                locked.invalidate()
            raise
        if usage is None or due:
            usage = self._reconcile(locked)
        if usage.total > self._max_bytes:
            self._evict(locked, usage, keep=plan_id)

    def _commit_artefact(
        self,
        locked: _Locked,
        plan_id: str,
        name: str,
        size: int,
        manifest: bytes,
        temps: dict[str, Path],
    ) -> None:
        """Replace the artefact, then the manifest; account; evict if over the bound."""
        old = _size(self._path(plan_id, name)) + _size(self._path(plan_id, "manifest.json"))
        usage = locked.read_usage()
        if usage is not None and self._reconciled:
            usage = _Usage(total=max(0, usage.total + size + len(manifest) - old), puts=usage.puts)
            locked.write_usage(usage)
        try:
            os.replace(temps.pop(name), self._path(plan_id, name))
            os.replace(temps.pop("manifest.json"), self._path(plan_id, "manifest.json"))
        except BaseException:
            with contextlib.suppress(OSError):
                locked.invalidate()
            raise
        if usage is None or not self._reconciled:
            usage = self._reconcile(locked)
        if usage.total > self._max_bytes:
            self._evict(locked, usage, keep=plan_id)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[_Locked]:
        """Hold ``root/.lock`` exclusively, with the usage file open."""
        fd = os.open(self._root / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            usage_fd = os.open(
                self._root / USAGE_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644
            )
            try:
                yield _Locked(usage_fd)
            finally:
                os.close(usage_fd)
        finally:
            os.close(fd)

    # -- reading -----------------------------------------------------------------------

    def _load_manifest(self, plan_id: str) -> _Manifest | None:
        """The plan's manifest, or None if it is absent or invalid (not committed)."""
        try:
            with open(self._path(plan_id, "manifest.json"), "rb") as f:
                inode = os.fstat(f.fileno()).st_ino
                content = f.read()
        except (FileNotFoundError, NotADirectoryError):
            return None
        return _Manifest.decode(plan_id, content, inode)

    def _manifest_replaced(self, plan_id: str, manifest: _Manifest) -> bool:
        """Whether the manifest on disk is no longer the one read as ``manifest``."""
        try:
            return os.stat(self._path(plan_id, "manifest.json")).st_ino != manifest.inode
        except FileNotFoundError:
            return True

    def _read(self, plan_id: str, kind: _Kind) -> bytes | None:
        """An artefact verified against the manifest, refreshing the plan's recency."""
        artefact = self._open(plan_id, kind, keep=True)
        if artefact is None:
            return None
        with artefact:
            return artefact.read()

    def _open(self, plan_id: str, kind: _Kind, *, keep: bool) -> VerifiedArtefact | None:
        """An artefact open and verified (its bytes kept if ``keep`` and it was hashed).

        Refreshes the plan's recency. A file verified before under the same key is not
        hashed again (module docstring).
        """
        _check_plan_id(plan_id)
        suffix = {"response": "json", "log": "mcap"}.get(kind, kind)
        path = self._path(plan_id, suffix)
        for _ in range(_READ_ATTEMPTS):
            manifest = self._load_manifest(plan_id)
            if manifest is None:
                return None
            expected = manifest.expected(kind)
            if expected is None:
                return None
            try:
                fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
            except FileNotFoundError:
                if self._manifest_replaced(plan_id, manifest):
                    continue
                raise CorruptPlanError(plan_id, f"{path.name} is missing") from None
            try:
                st = os.fstat(fd)
                key = _FileKey.of(plan_id, kind, expected, st)
                ok, data = st.st_size == expected.size and self._verified.fresh(key), None
                if not ok and st.st_size == expected.size:
                    ok, data = _matches(fd, expected, keep=keep)
                    # Remember only if the file is still the one hashed.
                    if ok and _FileKey.of(plan_id, kind, expected, os.fstat(fd)) == key:
                        self._verified.add(key)
            except BaseException:
                os.close(fd)
                raise
            if not ok:
                os.close(fd)
                if self._manifest_replaced(plan_id, manifest):
                    continue
                raise CorruptPlanError(
                    plan_id, f"{path.name} does not match its manifest ({st.st_size} bytes)"
                )
            with contextlib.suppress(FileNotFoundError, PermissionError):
                os.utime(self._path(plan_id, "manifest.json"))
            return VerifiedArtefact(fd, key, self._verified, data)
        return None

    # -- size bound --------------------------------------------------------------------

    def _scan(self, *, remove_stale_temps: bool) -> dict[str, _PlanFiles]:
        """Every plan id's files (committed or orphaned); temp files are not counted."""
        found: dict[str, _PlanFiles] = {}
        now = time.time()
        try:
            shards = [e for e in os.scandir(self._root) if _SHARD_PATTERN.fullmatch(e.name)]
        except FileNotFoundError:
            return found
        for shard in shards:
            try:
                entries = list(os.scandir(shard.path))
            except (FileNotFoundError, NotADirectoryError):
                continue
            for entry in entries:
                try:
                    st = entry.stat(follow_symlinks=False)
                except FileNotFoundError:
                    continue
                if _TEMP_PATTERN.fullmatch(entry.name):
                    if remove_stale_temps and now - st.st_mtime > STALE_TEMP_AGE_S:
                        with contextlib.suppress(FileNotFoundError):
                            os.unlink(entry.path)
                    continue
                match = _FILE_PATTERN.fullmatch(entry.name)
                if match is None or match["id"][:2] != shard.name:
                    continue
                plan = found.setdefault(match["id"], _PlanFiles(shard=Path(shard.path)))
                plan.sizes[entry.name] = st.st_size
                if match["kind"] == "manifest.json":
                    plan.manifest_mtime_ns = st.st_mtime_ns
        return found

    def _reconcile(self, locked: _Locked) -> _Usage:
        """Rebuild the total by a full scan (under the lock); refresh eviction candidates.

        Stale temp files and artefacts without a manifest are removed: with the lock
        held no put is between its first replace and its manifest's, so the latter are a
        killed put's leftovers.
        """
        files = self._scan(remove_stale_temps=True)
        orphans = [f for f in files.values() if f.manifest_mtime_ns is None]
        self._remove([], orphans)
        committed = {i: f for i, f in files.items() if f.manifest_mtime_ns is not None}
        self._candidates = sorted(
            (
                _Candidate(mtime_ns=f.manifest_mtime_ns or 0, plan_id=i)
                for i, f in committed.items()
            ),
            key=lambda c: (c.mtime_ns, c.plan_id),
            reverse=True,
        )
        usage = _Usage(total=sum(f.size for f in committed.values()), puts=0)
        locked.write_usage(usage)
        self._reconciled = True
        return usage

    def _evict(self, locked: _Locked, usage: _Usage, *, keep: str) -> None:
        """Evict least-recently-used plans other than ``keep`` until under the bound.

        Candidates come from the last full scan; when they run out while the store is
        still over the bound, one more scan finds the plans committed since.
        """
        total, puts = usage.total, usage.puts
        victims: list[_PlanFiles] = []
        rescanned = False
        while total > self._max_bytes:
            victim = self._next_victim(keep)
            if victim is not None:
                victims.append(victim)
                total -= victim.size
                continue
            if rescanned:
                break  # only ``keep`` is left, and it is larger than the bound
            self._remove(victims, [])
            victims = []
            total, puts = self._reconcile(locked).total, 0
            rescanned = True
        self._remove(victims, [])
        locked.write_usage(_Usage(total=max(0, total), puts=puts))

    def _next_victim(self, keep: str) -> _PlanFiles | None:
        """The least recently used plan other than ``keep``, still as the scan saw it.

        A candidate whose manifest is gone was deleted or evicted since; one whose
        mtime changed was read (or re-put) since, so it is newer than every unchanged
        candidate and is left for the next scan to place.
        """
        while self._candidates:
            candidate = self._candidates.pop()
            if candidate.plan_id == keep:
                continue
            try:
                st = os.stat(self._path(candidate.plan_id, "manifest.json"))
            except FileNotFoundError:
                continue
            if st.st_mtime_ns != candidate.mtime_ns:
                continue
            plan = _PlanFiles(
                shard=self._shard(candidate.plan_id), manifest_mtime_ns=st.st_mtime_ns
            )
            for suffix in _ALL_SUFFIXES[:-1]:
                path = self._path(candidate.plan_id, suffix)
                with contextlib.suppress(FileNotFoundError):
                    plan.sizes[path.name] = os.stat(path).st_size
            plan.sizes[f"{candidate.plan_id}.manifest.json"] = st.st_size
            return plan
        return None

    @staticmethod
    def _remove(victims: list[_PlanFiles], orphans: list[_PlanFiles]) -> None:
        """Delete the victims' manifests (durably) before any artefact, then the rest."""
        for plan in victims:
            for name in plan.sizes:
                if name.endswith(".manifest.json"):
                    _unlink(plan.shard / name)
        for shard in {plan.shard for plan in victims}:
            _fsync_dir(shard)
        for plan in [*victims, *orphans]:
            for name in plan.sizes:
                _unlink(plan.shard / name)
