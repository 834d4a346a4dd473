"""Making the file store's writes durable: data syncs run at once, directory fsyncs.

A put's files are synced together (all but one on a small pool of threads, the last in
the caller), before any of them is renamed into place; why: docs/store.md.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

SYNC_THREADS = 16
"""Threads that run a put's data syncs beside its own (a sync waits on the disk, not
the CPU, and releases the GIL)."""
_SYNC_POOL = ThreadPoolExecutor(max_workers=SYNC_THREADS, thread_name_prefix="holoplan-sync")


def sync_data(fd: int) -> None:
    """Flush a file's data and the metadata needed to read it back (its size) to disk."""
    if hasattr(os, "fdatasync"):
        os.fdatasync(fd)
    else:  # pragma: no cover - macOS has no fdatasync
        os.fsync(fd)


def sync_all(fds: list[int]) -> None:
    """``fdatasync`` every fd, concurrently; returns when all are durable, raising the
    first failure (after every sync has finished)."""
    pending = [_SYNC_POOL.submit(sync_data, fd) for fd in fds[:-1]]
    error: BaseException | None = None
    try:
        if fds:
            sync_data(fds[-1])
    except BaseException as exc:
        error = exc
    for future in pending:
        try:
            future.result()
        except BaseException as exc:
            error = error or exc
    if error is not None:
        raise error


def fsync_dir(path: Path) -> None:
    """fsync a directory, making the renames and unlinks in it durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def make_dir(path: Path) -> None:
    """Create ``path`` and missing parents, fsyncing each new directory's parent."""
    try:
        path.mkdir()
    except FileExistsError:
        return
    except FileNotFoundError:
        make_dir(path.parent)
        try:
            path.mkdir()
        except FileExistsError:
            return
    fsync_dir(path.parent)
