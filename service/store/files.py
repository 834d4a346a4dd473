"""The file store: :class:`PlanStore`, plans on a local disk, bounded in size.

Each plan is one plan file (a header, the canonical request, the response) in a shard
directory named by the first two hex characters of its id, committed by one rename; its
artefacts (log, figures) are added later beside it, each committed with its manifest
last. The size bound is kept by evicting least-recently-used plans (:mod:`.bound`).
Layout, crash safety and eviction: docs/store.md.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from .bound import SizeBound
from .errors import CorruptPlanError, StoreFullError, check_artefact_name, check_plan_id
from .layout import ALL, ARTEFACTS, LEGACY, MANIFEST, PLAN, TEMP_KINDS, USED, path_of, size_of
from .records import HEADER_BYTES, Kind, Manifest, PlanHeader, Record
from .sync import fsync_dir, make_dir, sync_data
from .usage import Locked, Usage, exclusive
from .verify import FileKey, Verified, VerifiedArtefact, open_verified

RECONCILE_PUTS = 4096
"""Puts after which the running total is rebuilt by a full scan, bounding any drift."""

VERIFIED_ENTRIES = 4096
"""Verified parts and artefacts a PlanStore object remembers (LRU), so reads need not
rehash them."""

_READ_ATTEMPTS = 3
"""Reads of an artefact retried when a concurrent write or eviction replaces the manifest
under them."""

_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""errno values meaning the disk or the quota is full."""


def _write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd``, looping over short writes."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _unlink(path: Path) -> None:
    """Remove ``path`` if it exists."""
    path.unlink(missing_ok=True)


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
        Bound on the bytes of all plans (plan files, artefacts and manifests), B.
    """

    def __init__(self, root: Path, *, max_bytes: int) -> None:
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes <= 0:
            raise ValueError(f"max_bytes must be a positive int; got {max_bytes!r}")
        self._root = Path(root)
        self._max_bytes = max_bytes
        self._bound = SizeBound(self._root, max_bytes)
        self._verified = Verified(VERIFIED_ENTRIES)
        """Parts and artefacts found to match their records (docs/store.md)."""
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

    def put(self, plan_id: str, request_json: bytes, response_json: bytes) -> None:
        """Store a plan's canonical request and response as one plan file, durably, then
        evict down to the bound. The plan's artefacts, if any, are kept.

        One data sync (the plan file's) and one directory fsync (its name's) before it
        returns. Raises InvalidPlanIdError for a malformed id, StoreFullError when the disk
        or quota is full (nothing of this put is left behind; earlier plans are intact).
        """
        check_plan_id(plan_id)
        shard = self._path(plan_id, PLAN).parent
        header = PlanHeader(Record.of(request_json), Record.of(response_json))
        content = (header.encode(plan_id), request_json, response_json)
        temps: dict[str, Path] = {}
        try:
            make_dir(shard)
            fd = self._write_temp(shard, plan_id, PLAN, content, temps)
            try:
                sync_data(fd)
            finally:
                os.close(fd)
            with exclusive(self._root) as locked:
                self._commit(locked, plan_id, header.file_size, temps)
            fsync_dir(shard)  # the rename is durable: only now is the put acknowledged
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

    def get_request(self, plan_id: str) -> bytes | None:
        """The plan's canonical request, verified; None if no such plan is stored.

        Reads the plan file's header and the request, nothing of the response. Raises
        CorruptPlanError if the plan file's bytes do not match its header.
        """
        return self._read_part(plan_id, "request")

    def get_response(self, plan_id: str) -> bytes | None:
        """The plan's response JSON, verified; None if no such plan is stored.

        Raises CorruptPlanError if the plan file's bytes do not match its header.
        """
        return self._read_part(plan_id, "response")

    def open_response(self, plan_id: str) -> VerifiedArtefact | None:
        """The plan's response, open and verified; None if no such plan is stored.

        Hashes the response only if this store has not verified this very file (same
        inode, size, mtime and ctime) within ``VERIFIED_TTL_S``; reads of the returned
        object read only the bytes asked for. Raises CorruptPlanError as get_response
        does. The caller closes it.
        """
        return self._open_part(plan_id, "response", keep=False)

    def delete(self, plan_id: str) -> bool:
        """Remove the plan (plan file and manifest first, durably, then its artefacts);
        whether it was stored."""
        check_plan_id(plan_id)
        if not self._root.is_dir():
            return False
        with exclusive(self._root) as locked:
            usage = locked.read_usage()
            freed = sum(size_of(self._path(plan_id, s)) for s in ALL)
            try:
                self._path(plan_id, PLAN).unlink()
            except FileNotFoundError:
                existed = False
            else:
                existed = True
            _unlink(self._path(plan_id, MANIFEST))
            if existed:
                fsync_dir(self._path(plan_id, PLAN).parent)
            for suffix in (*ARTEFACTS, USED, *LEGACY):
                _unlink(self._path(plan_id, suffix))
            if usage is not None:
                locked.write_usage(Usage(total=max(0, usage.total - freed), puts=usage.puts))
        return existed

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """Store a named artefact (``ARTEFACT_NAMES``) with a stored plan.

        Whether it was stored: False if the plan is not stored (unknown or evicted).
        Within the bound like every file (evicts other plans when over it); durable when
        it returns (docs/store.md). Raises ValueError for an unknown name,
        InvalidPlanIdError, StoreFullError when the disk is full.
        """
        check_plan_id(plan_id)
        check_artefact_name(name)
        shard = self._path(plan_id, PLAN).parent
        if not self._stored(plan_id):
            return False
        temps: dict[str, Path] = {}
        try:
            fd = self._write_temp(shard, plan_id, name, (data,), temps)
            try:
                sync_data(fd)
            finally:
                os.close(fd)
            record = Record.of(data)
            with exclusive(self._root) as locked:
                if not self._stored(plan_id):
                    return False
                manifest = self._load_manifest(plan_id) or Manifest(artefacts={})
                if manifest.artefacts.get(name) == record and self._holds(plan_id, name, record):
                    # Already stored with these bytes (a concurrent writer of the same
                    # artefact): left in place, so a reader streaming it is not disturbed.
                    return True
                artefacts = manifest.artefacts | {name: record}
                content = Manifest(artefacts=artefacts).encode(plan_id)
                fd = self._write_temp(shard, plan_id, MANIFEST, (content,), temps)
                try:
                    sync_data(fd)
                finally:
                    os.close(fd)
                self._commit_artefact(locked, plan_id, name, len(data), content, temps)
            fsync_dir(shard)
        except OSError as exc:
            if exc.errno in _FULL_ERRNOS:
                self._full = True
                raise StoreFullError(f"no space to store {name} of plan {plan_id}: {exc}") from exc
            raise
        finally:
            for temp in temps.values():
                with contextlib.suppress(OSError):
                    _unlink(temp)
        self._touch(plan_id)
        return True

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        """A named artefact of the plan; None if the plan or the artefact is not stored.

        Raises CorruptPlanError if its bytes do not match the manifest (the plan's
        request, response and other artefacts are unaffected), ValueError for an unknown
        name.
        """
        artefact = self._open_artefact(plan_id, name, keep=True)
        if artefact is None:
            return None
        with artefact:
            return artefact.read()

    def open_artefact(self, plan_id: str, name: str) -> VerifiedArtefact | None:
        """A named artefact, open and verified; None if the plan or it is not stored.

        Hashed as :meth:`open_response` is (once per file); reads of the returned object
        read only the bytes asked for. Raises CorruptPlanError as get_artefact does. The
        caller closes it.
        """
        return self._open_artefact(plan_id, name, keep=False)

    def health(self) -> tuple[bool, str | None, str | None]:
        """(ok, code, detail): ``store_full`` while the last put of this object failed
        with a full disk (cleared by the next put that succeeds); no file access."""
        if self._full:
            return False, "store_full", "the disk or quota of the plan store is full"
        return True, None, None

    def stats(self) -> dict[str, int]:
        """``plans``: stored plans; ``bytes``: bytes the store counts against the bound.

        From a full scan (the ground truth, not the running total).
        """
        files = self._bound.scan(remove_stale_temps=False)
        plans = sum(1 for f in files.values() if f.committed)
        return {"plans": plans, "bytes": sum(f.size for f in files.values())}

    # -- writing -----------------------------------------------------------------------

    def _path(self, plan_id: str, suffix: str) -> Path:
        """The final path of one of a (validated) plan's files."""
        return path_of(self._root, plan_id, suffix)

    @staticmethod
    def _write_temp(
        shard: Path, plan_id: str, suffix: str, chunks: Iterable[bytes], temps: dict[str, Path]
    ) -> int:
        """Write ``chunks`` to a new temp file in ``shard``, recorded in ``temps``; its fd.

        The data is not synced yet; the caller syncs and closes the returned fd.
        """
        kind = TEMP_KINDS[suffix]
        fd, name = tempfile.mkstemp(prefix=f".{plan_id}.{kind}.", suffix=".tmp", dir=shard)
        temps[suffix] = Path(name)
        try:
            for chunk in chunks:
                _write_all(fd, chunk)
        except BaseException:
            os.close(fd)
            raise
        return fd

    def _commit(self, locked: Locked, plan_id: str, size: int, temps: dict[str, Path]) -> None:
        """Replace the plan file by its temp; account; evict if over the bound.

        The running total is updated before the rename, so a writer killed at it leaves
        the total counting a file that is there rather than missing it.
        """
        path = self._path(plan_id, PLAN)
        old = size_of(path)
        usage = locked.read_usage()
        due = usage is None or not self._bound.reconciled or usage.puts + 1 >= RECONCILE_PUTS
        if usage is not None and not due:
            usage = Usage(total=max(0, usage.total + size - old), puts=usage.puts + 1)
            locked.write_usage(usage)
        try:
            os.replace(temps[PLAN], path)
            del temps[PLAN]  # only once renamed: a failed rename leaves it to be removed
        except BaseException:
            with contextlib.suppress(OSError):
                locked.invalidate()
            raise
        if usage is None or due:
            usage = self._bound.reconcile(locked)
        if usage.total > self._max_bytes:
            self._bound.evict(locked, usage, keep=plan_id)

    def _commit_artefact(
        self,
        locked: Locked,
        plan_id: str,
        name: str,
        size: int,
        manifest: bytes,
        temps: dict[str, Path],
    ) -> None:
        """Replace the artefact, then the manifest; account; evict if over the bound."""
        old = size_of(self._path(plan_id, name)) + size_of(self._path(plan_id, MANIFEST))
        usage = locked.read_usage()
        if usage is not None and self._bound.reconciled:
            usage = Usage(total=max(0, usage.total + size + len(manifest) - old), puts=usage.puts)
            locked.write_usage(usage)
        try:
            for suffix in (name, MANIFEST):  # the manifest last
                os.replace(temps[suffix], self._path(plan_id, suffix))
                del temps[suffix]
        except BaseException:
            with contextlib.suppress(OSError):
                locked.invalidate()
            raise
        if usage is None or not self._bound.reconciled:
            usage = self._bound.reconcile(locked)
        if usage.total > self._max_bytes:
            self._bound.evict(locked, usage, keep=plan_id)

    def _holds(self, plan_id: str, name: str, record: Record) -> bool:
        """Whether the artefact file on disk has exactly ``record``'s bytes (hashed)."""
        try:
            with open(self._path(plan_id, name), "rb") as f:
                return Record.of(f.read()) == record
        except FileNotFoundError:
            return False

    # -- reading -----------------------------------------------------------------------

    def _header(self, plan_id: str, fd: int) -> PlanHeader | None:
        """The header of the open plan file ``fd``; None if it is not a valid one."""
        return PlanHeader.decode(plan_id, os.pread(fd, HEADER_BYTES, 0))

    def _stored(self, plan_id: str) -> bool:
        """Whether the plan is stored: its plan file exists with a valid header."""
        try:
            fd = os.open(self._path(plan_id, PLAN), os.O_RDONLY | os.O_CLOEXEC)
        except (FileNotFoundError, NotADirectoryError):
            return False
        try:
            return self._header(plan_id, fd) is not None
        finally:
            os.close(fd)

    def _read_part(self, plan_id: str, kind: Kind) -> bytes | None:
        """A part of the plan file, verified, refreshing the plan's recency."""
        part = self._open_part(plan_id, kind, keep=True)
        if part is None:
            return None
        with part:
            return part.read()

    def _open_part(self, plan_id: str, kind: Kind, *, keep: bool) -> VerifiedArtefact | None:
        """A part of the plan file open and verified (its bytes kept if ``keep`` and it
        was hashed); None if the plan is not stored. Refreshes the plan's recency.

        Reads the header and that part only; a part verified before under the same key
        is not hashed again (docs/store.md). The file is renamed into place whole and
        never changed in place, so one open file holds a consistent header and parts.
        """
        check_plan_id(plan_id)
        path = self._path(plan_id, PLAN)
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except (FileNotFoundError, NotADirectoryError):
            return None
        try:
            header = self._header(plan_id, fd)
            if header is None:
                os.close(fd)
                return None
            st = os.fstat(fd)
            if st.st_size != header.file_size:
                raise CorruptPlanError(
                    plan_id, f"{path.name} has {st.st_size} bytes, not {header.file_size}"
                )
            offset, expected = header.part(kind)
            part = open_verified(
                fd, FileKey.of(plan_id, kind, expected, offset, st), self._verified, keep=keep
            )
            if part is None:
                raise CorruptPlanError(plan_id, f"the {kind} in {path.name} does not match")
        except BaseException:
            with contextlib.suppress(OSError):
                os.close(fd)
            raise
        self._touch(plan_id)
        return part

    def _load_manifest(self, plan_id: str) -> Manifest | None:
        """The manifest of the plan's artefacts, or None if it is absent or invalid."""
        try:
            with open(self._path(plan_id, MANIFEST), "rb") as f:
                inode = os.fstat(f.fileno()).st_ino
                content = f.read()
        except (FileNotFoundError, NotADirectoryError):
            return None
        return Manifest.decode(plan_id, content, inode)

    def _manifest_replaced(self, plan_id: str, manifest: Manifest) -> bool:
        """Whether the manifest on disk is no longer the one read as ``manifest``."""
        try:
            return os.stat(self._path(plan_id, MANIFEST)).st_ino != manifest.inode
        except FileNotFoundError:
            return True

    def _open_artefact(self, plan_id: str, name: str, *, keep: bool) -> VerifiedArtefact | None:
        """An artefact open and verified against the manifest (its bytes kept if ``keep``
        and it was hashed); None if the plan or the artefact is not stored. Refreshes
        the plan's recency."""
        check_plan_id(plan_id)
        check_artefact_name(name)
        if not self._stored(plan_id):
            return None
        path = self._path(plan_id, name)
        for _ in range(_READ_ATTEMPTS):
            manifest = self._load_manifest(plan_id)
            expected = None if manifest is None else manifest.artefacts.get(name)
            if manifest is None or expected is None:
                return None
            try:
                fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
            except FileNotFoundError:
                if self._manifest_replaced(plan_id, manifest):
                    continue
                raise CorruptPlanError(plan_id, f"{path.name} is missing") from None
            try:
                st = os.fstat(fd)
                artefact = None
                if st.st_size == expected.size:
                    key = FileKey.of(plan_id, name, expected, 0, st)
                    artefact = open_verified(fd, key, self._verified, keep=keep)
            except BaseException:
                os.close(fd)
                raise
            if artefact is None:
                os.close(fd)
                if self._manifest_replaced(plan_id, manifest):
                    continue
                raise CorruptPlanError(
                    plan_id, f"{path.name} does not match its manifest ({st.st_size} bytes)"
                )
            self._touch(plan_id)
            return artefact
        return None

    def _touch(self, plan_id: str) -> None:
        """Refresh the plan's recency: the mtime of its ``used`` file, created if missing.

        Not the plan file's own: its mtime and ctime are part of what a verification is
        remembered under, and a reader streaming it must not see it change. Best effort
        (a read-only or full store reads on).
        """
        path = self._path(plan_id, USED)
        try:
            os.utime(path)
        except FileNotFoundError:
            with contextlib.suppress(OSError):
                os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o644))
        except OSError:
            pass
