"""Verifying the file store's parts and artefacts against their records, once per file.

:func:`matches` hashes a byte range of a file (a part of a plan file, or a whole artefact);
:class:`Verified` remembers the ranges that matched, under the file's identity and
metadata; :func:`open_verified` checks an open file against its record, hashing it only if
it is not remembered; :class:`VerifiedArtefact` is a range that matched, whose reads read
only the bytes asked for. The rules (racy window, time to live): docs/store.md.
"""

from __future__ import annotations

import hashlib
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from types import TracebackType

from .errors import CorruptPlanError
from .records import Kind, Record

VERIFIED_TTL_S = 60.0
"""Seconds a verification is trusted before the next read hashes the file again (bounds
how long damage that changes no file metadata, e.g. bit rot, can go unnoticed)."""

RACY_WINDOW_S = 1.0
"""A file changed less than this (s) before its verification is not remembered: a change
within the timestamp granularity could leave its mtime and ctime as they were."""

_HASH_CHUNK = 1 << 20
"""Bytes read at a time while hashing."""


@dataclass(frozen=True)
class FileKey:
    """What a verification is remembered under: the bytes expected (their record and
    where they start in the file), the file seen."""

    plan_id: str
    kind: Kind
    sha256: str
    size: int
    """Bytes of the part or artefact."""
    offset: int
    """Where it starts in the file (0 for an artefact, after the header for a part)."""
    file_size: int
    dev: int
    ino: int
    mtime_ns: int
    ctime_ns: int

    @classmethod
    def of(
        cls, plan_id: str, kind: Kind, expected: Record, offset: int, st: os.stat_result
    ) -> FileKey:
        """The key of ``expected``'s bytes at ``offset`` of the open file ``st`` (an
        ``fstat``)."""
        return cls(
            plan_id=plan_id,
            kind=kind,
            sha256=expected.sha256,
            size=expected.size,
            offset=offset,
            file_size=st.st_size,
            dev=st.st_dev,
            ino=st.st_ino,
            mtime_ns=st.st_mtime_ns,
            ctime_ns=st.st_ctime_ns,
        )

    @property
    def expected(self) -> Record:
        """The record the bytes must match."""
        return Record(sha256=self.sha256, size=self.size)

    def still(self, st: os.stat_result) -> bool:
        """Whether ``st`` (an ``fstat`` of the same open file) shows it unchanged."""
        return FileKey.of(self.plan_id, self.kind, self.expected, self.offset, st) == self


class Verified:
    """A bounded LRU of the files found to match their manifest, and when (monotonic s)."""

    def __init__(self, entries: int) -> None:
        self._entries = entries
        self._lock = threading.Lock()
        self._seen: OrderedDict[FileKey, float] = OrderedDict()

    def fresh(self, key: FileKey) -> bool:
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

    def add(self, key: FileKey) -> None:
        """Remember ``key`` as verified now, unless the file changed too recently."""
        changed_ns = max(key.mtime_ns, key.ctime_ns)
        if time.time_ns() - changed_ns < RACY_WINDOW_S * 1e9:
            return
        with self._lock:
            self._seen[key] = time.monotonic()
            self._seen.move_to_end(key)
            while len(self._seen) > self._entries:
                self._seen.popitem(last=False)

    def discard(self, key: FileKey) -> None:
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


def matches(fd: int, expected: Record, *, keep: bool, offset: int = 0) -> tuple[bool, bytes | None]:
    """Whether the ``expected.size`` bytes of ``fd`` from ``offset`` are ``expected``'s, and
    (``keep``) those bytes. Reads only that range; the caller checks the file's size."""
    digest = hashlib.sha256()
    parts: list[bytes] = []
    at, end = offset, offset + expected.size
    while at < end:
        chunk = os.pread(fd, min(_HASH_CHUNK, end - at), at)
        if not chunk:
            return False, None
        digest.update(chunk)
        if keep:
            parts.append(chunk)
        at += len(chunk)
    ok = digest.hexdigest() == expected.sha256
    return ok, (b"".join(parts) if ok and keep else None)


def open_verified(
    fd: int, key: FileKey, verified: Verified, *, keep: bool
) -> VerifiedArtefact | None:
    """The bytes ``key`` names in the open file ``fd`` (whose ``fstat`` made ``key``), if
    they match their record; None if not (``fd`` is then the caller's to close).

    Hashed unless ``verified`` remembers ``key`` (docs/store.md); the bytes hashed are kept
    in the result if ``keep``. The result owns ``fd``.
    """
    if verified.fresh(key):
        return VerifiedArtefact(fd, key, verified, None)
    ok, data = matches(fd, key.expected, keep=keep, offset=key.offset)
    if not ok:
        return None
    if key.still(os.fstat(fd)):  # remembered only if the file is still the one hashed
        verified.add(key)
    return VerifiedArtefact(fd, key, verified, data)


class VerifiedArtefact:
    """An open part or artefact that matched its record: read any of its bytes without
    rehashing.

    Close it (or use it as a context manager). :meth:`read` raises CorruptPlanError if the
    file changed since it was verified (a stored file is never modified in place).
    """

    def __init__(
        self,
        fd: int,
        key: FileKey,
        verified: Verified,
        data: bytes | None,
    ) -> None:
        self._fd: int | None = fd
        self._key = key
        self._verified = verified
        self._data = data

    @property
    def size(self) -> int:
        """Bytes of the part or artefact."""
        return self._key.size

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        """``length`` bytes from ``offset`` (None: to the end), clipped to the part or
        artefact."""
        if offset < 0 or (length is not None and length < 0):
            raise ValueError(f"offset and length must be >= 0; got {offset}, {length}")
        end = self.size if length is None else min(self.size, offset + length)
        if offset >= end:
            return b""
        if self._data is not None:
            return self._data[offset:end]
        if self._fd is None:
            raise ValueError("read of a closed artefact")
        data = _pread_all(self._fd, self._key.offset + offset, end - offset)
        if not self._key.still(os.fstat(self._fd)) or len(data) != end - offset:
            self._verified.discard(self._key)
            raise CorruptPlanError(
                self._key.plan_id, f"its {self._key.kind} changed after it was verified"
            )
        return data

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
