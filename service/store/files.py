"""The file store: :class:`PlanStore`, plans on a local disk, bounded in size.

Each plan's files sit in a shard directory named by the first two hex characters of its
id, committed by renames with the manifest last; the size bound is kept by evicting
least-recently-used plans. Layout, crash safety and eviction: docs/store.md.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import (
    ARTEFACT_NAMES,
    CorruptPlanError,
    StoreFullError,
    check_artefact_name,
    check_plan_id,
)
from .records import Kind, Manifest, Record
from .sync import fsync_dir, make_dir, sync_all, sync_data
from .usage import Locked, Usage, exclusive
from .verify import FileKey, Verified, VerifiedArtefact, matches

STALE_TEMP_AGE_S = 3600.0
"""A temp file older than this (s) was left by a killed writer, not a slow one."""

RECONCILE_PUTS = 4096
"""Puts after which the running total is rebuilt by a full scan, bounding any drift."""

VERIFIED_ENTRIES = 4096
"""Verified artefacts a PlanStore object remembers (LRU), so reads need not rehash them."""

_READ_ATTEMPTS = 3
"""Reads retried when a concurrent put or eviction replaces the manifest under them."""

_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""errno values meaning the disk or the quota is full."""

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
        self._verified = Verified(VERIFIED_ENTRIES)
        """Artefacts found to match their manifest (docs/store.md)."""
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
        check_plan_id(plan_id)
        shard = self._shard(plan_id)
        manifest = Manifest(
            response=Record.of(response_json),
            log=None if log_mcap is None else Record.of(log_mcap),
        )
        contents = {"json": response_json}
        if log_mcap is not None:
            contents["mcap"] = log_mcap
        contents["manifest.json"] = manifest.encode(plan_id)
        temps: dict[str, Path] = {}
        try:
            make_dir(shard)
            fds = {}
            try:
                for suffix, data in contents.items():
                    fds[suffix] = self._write_temp(shard, plan_id, suffix, data, temps)
                # All the data is written before the first sync, and the syncs run at
                # once (all but the last on the sync pool), so the file system can flush
                # the three files together.
                sync_all(list(fds.values()))
            finally:
                for fd in fds.values():
                    os.close(fd)
            with exclusive(self._root) as locked:
                self._commit(locked, plan_id, contents, temps)
            # One directory fsync makes the three renames (and an old log's unlink)
            # durable; the put is acknowledged only after it.
            fsync_dir(shard)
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
        check_plan_id(plan_id)
        manifest = self._load_manifest(plan_id)
        if manifest is None or manifest.log is None:
            return None
        return manifest.log.size

    def delete(self, plan_id: str) -> bool:
        """Remove the plan (manifest first, then artefacts); whether it was committed."""
        check_plan_id(plan_id)
        if not self._root.is_dir():
            return False
        with exclusive(self._root) as locked:
            usage = locked.read_usage()
            manifest_path = self._path(plan_id, "manifest.json")
            freed = sum(_size(self._path(plan_id, s)) for s in _ALL_SUFFIXES)
            try:
                manifest_path.unlink()
            except FileNotFoundError:
                existed = False
            else:
                existed = True
                fsync_dir(manifest_path.parent)
            for suffix in _ALL_SUFFIXES[:-1]:
                _unlink(self._path(plan_id, suffix))
            if usage is not None:
                locked.write_usage(Usage(total=max(0, usage.total - freed), puts=usage.puts))
        return existed

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """Store a named artefact (``ARTEFACT_NAMES``) with a committed plan.

        Whether it was stored: False if the plan is not committed (unknown or evicted).
        Within the bound like every file (evicts other plans when over it); durable when
        it returns (docs/store.md). Raises ValueError for an unknown name,
        InvalidPlanIdError, StoreFullError when the disk is full.
        """
        check_plan_id(plan_id)
        check_artefact_name(name)
        shard = self._shard(plan_id)
        if self._load_manifest(plan_id) is None:
            return False
        temps: dict[str, Path] = {}
        try:
            fd = self._write_temp(shard, plan_id, name, data, temps)
            try:
                sync_data(fd)
            finally:
                os.close(fd)
            with exclusive(self._root) as locked:
                manifest = self._load_manifest(plan_id)
                if manifest is None:
                    return False
                artefacts = manifest.artefacts | {name: Record.of(data)}
                content = Manifest(manifest.response, manifest.log, artefacts=artefacts).encode(
                    plan_id
                )
                fd = self._write_temp(shard, plan_id, "manifest.json", content, temps)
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
        self, locked: Locked, plan_id: str, contents: dict[str, bytes], temps: dict[str, Path]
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
            usage = Usage(total=max(0, usage.total + new - old), puts=usage.puts + 1)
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
        locked: Locked,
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
            usage = Usage(total=max(0, usage.total + size + len(manifest) - old), puts=usage.puts)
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

    # -- reading -----------------------------------------------------------------------

    def _load_manifest(self, plan_id: str) -> Manifest | None:
        """The plan's manifest, or None if it is absent or invalid (not committed)."""
        try:
            with open(self._path(plan_id, "manifest.json"), "rb") as f:
                inode = os.fstat(f.fileno()).st_ino
                content = f.read()
        except (FileNotFoundError, NotADirectoryError):
            return None
        return Manifest.decode(plan_id, content, inode)

    def _manifest_replaced(self, plan_id: str, manifest: Manifest) -> bool:
        """Whether the manifest on disk is no longer the one read as ``manifest``."""
        try:
            return os.stat(self._path(plan_id, "manifest.json")).st_ino != manifest.inode
        except FileNotFoundError:
            return True

    def _read(self, plan_id: str, kind: Kind) -> bytes | None:
        """An artefact verified against the manifest, refreshing the plan's recency."""
        artefact = self._open(plan_id, kind, keep=True)
        if artefact is None:
            return None
        with artefact:
            return artefact.read()

    def _open(self, plan_id: str, kind: Kind, *, keep: bool) -> VerifiedArtefact | None:
        """An artefact open and verified (its bytes kept if ``keep`` and it was hashed).

        Refreshes the plan's recency. A file verified before under the same key is not
        hashed again (docs/store.md).
        """
        check_plan_id(plan_id)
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
                key = FileKey.of(plan_id, kind, expected, st)
                ok, data = st.st_size == expected.size and self._verified.fresh(key), None
                if not ok and st.st_size == expected.size:
                    ok, data = matches(fd, expected, keep=keep)
                    # Remember only if the file is still the one hashed.
                    if ok and FileKey.of(plan_id, kind, expected, os.fstat(fd)) == key:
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

    def _reconcile(self, locked: Locked) -> Usage:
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
        usage = Usage(total=sum(f.size for f in committed.values()), puts=0)
        locked.write_usage(usage)
        self._reconciled = True
        return usage

    def _evict(self, locked: Locked, usage: Usage, *, keep: str) -> None:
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
        locked.write_usage(Usage(total=max(0, total), puts=puts))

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
            fsync_dir(shard)
        for plan in [*victims, *orphans]:
            for name in plan.sizes:
                _unlink(plan.shard / name)
