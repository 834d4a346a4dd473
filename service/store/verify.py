"""Verifying the file store's artefacts against their manifest, once per file, not per read.

:func:`matches` hashes a file in full; :class:`Verified` remembers the files that
matched, under their identity and metadata; :class:`VerifiedArtefact` is an open file
that matched, whose range reads read only the bytes asked for. The rules (racy window,
time to live): docs/store.md.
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
"""Bytes read at a time while hashing an artefact."""


@dataclass(frozen=True)
class FileKey:
    """What a verification is remembered under: the artefact expected, the file seen."""

    plan_id: str
    kind: Kind
    sha256: str
    size: int
    dev: int
    ino: int
    mtime_ns: int
    ctime_ns: int

    @classmethod
    def of(cls, plan_id: str, kind: Kind, expected: Record, st: os.stat_result) -> FileKey:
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


def matches(fd: int, expected: Record, *, keep: bool) -> tuple[bool, bytes | None]:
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
        key = FileKey.of(self._key.plan_id, self._key.kind, self._expected(), st)
        if key != self._key or len(data) != end - offset:
            self._verified.discard(self._key)
            raise CorruptPlanError(self._key.plan_id, "an artefact changed after it was verified")
        return data

    def _expected(self) -> Record:
        return Record(sha256=self._key.sha256, size=self._key.size)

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
