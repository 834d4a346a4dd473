"""Making the file store's writes durable: data syncs and directory fsyncs.

A plan file's data is synced before it is renamed into place, and the shard directory
once after, before the put returns; why: docs/store.md.
"""

from __future__ import annotations

import os
from pathlib import Path


def sync_data(fd: int) -> None:
    """Flush a file's data and the metadata needed to read it back (its size) to disk."""
    if hasattr(os, "fdatasync"):
        os.fdatasync(fd)
    else:  # pragma: no cover - macOS has no fdatasync
        os.fsync(fd)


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
