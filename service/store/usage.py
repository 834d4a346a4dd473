"""The file store's lock and its running total of bytes (``root/.lock``, ``root/.usage``).

Every change to the store's files happens while :func:`exclusive` holds the lock, and
updates the total there (a cache, rebuilt by a full scan: docs/store.md).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

LOCK_NAME = ".lock"
"""Name of the lock file in the store root."""

USAGE_NAME = ".usage"
"""Name of the file in the store root that holds the running total of its bytes."""

_USAGE_FORMAT = b"holoplan-store-usage 1 bytes=%020d puts=%010d "
"""The usage file up to its CRC: fixed width, so it is rewritten in place."""
_USAGE_CRC_FORMAT = b"crc=%08x\n"
"""The end of the usage file: the CRC-32 of what precedes it."""
_USAGE_PATTERN = re.compile(
    rb"^holoplan-store-usage 1 bytes=(\d{20}) puts=(\d{10}) crc=([0-9a-f]{8})\n$"
)


@dataclass
class Usage:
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
    def decode(cls, content: bytes) -> Usage | None:
        """The usage in ``content``, or None if it is not a valid usage file."""
        match = _USAGE_PATTERN.fullmatch(content)
        if match is None or zlib.crc32(content[: match.start(3) - 4]) != int(match[3], 16):
            return None
        return cls(total=int(match[1]), puts=int(match[2]))


class Locked:
    """What a holder of the exclusive lock may do: read and write the running total."""

    def __init__(self, usage_fd: int) -> None:
        self._fd = usage_fd

    def read_usage(self) -> Usage | None:
        """The running total, or None if the file is missing, empty or damaged."""
        return Usage.decode(os.pread(self._fd, 2 * _USAGE_SIZE, 0))

    def write_usage(self, usage: Usage) -> None:
        """Rewrite the running total in place (not fsynced: it is a cache, docs/store.md)."""
        data = usage.encode()
        if os.pwrite(self._fd, data, 0) != len(data):
            raise OSError(errno.EIO, "short write of the store's usage file")
        os.ftruncate(self._fd, len(data))

    def invalidate(self) -> None:
        """Make the next holder rebuild the total by a full scan."""
        os.ftruncate(self._fd, 0)


_USAGE_SIZE = len(Usage(0, 0).encode())
"""Bytes of the usage file."""


@contextlib.contextmanager
def exclusive(root: Path) -> Iterator[Locked]:
    """Hold ``root/.lock`` exclusively, with the usage file open."""
    fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        usage_fd = os.open(root / USAGE_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            yield Locked(usage_fd)
        finally:
            os.close(usage_fd)
    finally:
        os.close(fd)
