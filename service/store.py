"""The on-disk plan store: each plan's response JSON and MCAP log, bounded in size.

Layout, sharded by the first two hex characters of the plan id::

    root/.lock                      flock: shared while committing, exclusive while deleting
    root/ab/<id>.json               the response
    root/ab/<id>.mcap               the log (absent for a plan stored without one)
    root/ab/<id>.manifest.json      sha256 and size of each artefact: the commit marker

Every file is written to a temp file in its shard (``.<id>.<kind>.<random>.tmp``),
fsynced and ``os.replace``d into place; the manifest goes last, so a plan without a
valid manifest does not exist for readers, and a reader never sees a partial file.
Readers take no lock; they verify every artefact against the manifest and retry when
a concurrent put or eviction replaced the manifest under them.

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
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

PLAN_ID_PATTERN = re.compile(r"^[0-9a-f]{64}$")
"""A plan id: the lowercase sha256 hex digest of the plan's canonical request."""

STALE_TEMP_AGE_S = 3600.0
"""A temp file older than this (s) was left by a killed writer, not a slow one."""

MANIFEST_FORMAT = 1
"""Version of the manifest layout, stored in every manifest."""

LOCK_NAME = ".lock"
"""Name of the lock file in the store root."""

_READ_ATTEMPTS = 3
"""Reads retried when a concurrent put or eviction replaces the manifest under them."""

_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""errno values meaning the disk or the quota is full."""

_SHARD_PATTERN = re.compile(r"^[0-9a-f]{2}$")
_FILE_PATTERN = re.compile(r"^(?P<id>[0-9a-f]{64})\.(?P<kind>json|mcap|manifest\.json)$")
_TEMP_PATTERN = re.compile(r"^\.[0-9a-f]{64}\.(?:json|mcap|manifest)\.\w+\.tmp$")
_SHA256_PATTERN = re.compile(r"^[0-9a-f]{64}$")

_Kind = Literal["response", "log"]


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
    """The disk or the quota ran out (ENOSPC/EDQUOT) while storing a plan."""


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

    def encode(self, plan_id: str) -> bytes:
        """The manifest file's content."""
        body = {
            "format": MANIFEST_FORMAT,
            "plan_id": plan_id,
            "response": self.response.to_json(),
            "log": None if self.log is None else self.log.to_json(),
        }
        return json.dumps(body, sort_keys=True, separators=(",", ":")).encode("ascii")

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
        return cls(response=response, log=log, inode=inode)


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
        temps: list[Path] = []
        try:
            _make_dir(shard)
            staged = [(self._write_temp(shard, plan_id, "json", response_json, temps), "json")]
            if log_mcap is not None:
                staged.append((self._write_temp(shard, plan_id, "mcap", log_mcap, temps), "mcap"))
            manifest_temp = self._write_temp(
                shard, plan_id, "manifest", manifest.encode(plan_id), temps
            )
            # Shared: other puts may commit alongside, but no eviction or delete runs
            # between an artefact's replace and its manifest's.
            with self._locked(exclusive=False):
                for temp, suffix in staged:
                    os.replace(temp, self._path(plan_id, suffix))
                    temps.remove(temp)
                _fsync_dir(shard)
                os.replace(manifest_temp, self._path(plan_id, "manifest.json"))
                temps.remove(manifest_temp)
                _fsync_dir(shard)
                if log_mcap is None:
                    _unlink(self._path(plan_id, "mcap"))
        except OSError as exc:
            if exc.errno in _FULL_ERRNOS:
                raise StoreFullError(f"no space to store plan {plan_id}: {exc}") from exc
            raise
        finally:
            for temp in temps:
                with contextlib.suppress(OSError):
                    _unlink(temp)
        self._enforce_bound(keep=plan_id)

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
        with self._locked(exclusive=True):
            manifest_path = self._path(plan_id, "manifest.json")
            try:
                manifest_path.unlink()
            except FileNotFoundError:
                existed = False
            else:
                existed = True
                _fsync_dir(manifest_path.parent)
            _unlink(self._path(plan_id, "json"))
            _unlink(self._path(plan_id, "mcap"))
        return existed

    def stats(self) -> dict[str, int]:
        """``plans``: committed plans; ``bytes``: bytes the store counts against the bound."""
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
    def _write_temp(shard: Path, plan_id: str, kind: str, data: bytes, temps: list[Path]) -> Path:
        """Write ``data`` to a new fsynced temp file in ``shard``, recorded in ``temps``."""
        fd, name = tempfile.mkstemp(prefix=f".{plan_id}.{kind}.", suffix=".tmp", dir=shard)
        path = Path(name)
        temps.append(path)
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        return path

    @contextlib.contextmanager
    def _locked(self, *, exclusive: bool) -> Iterator[None]:
        """Hold ``root/.lock``: shared while committing, exclusive while deleting."""
        fd = os.open(self._root / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield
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
        _check_plan_id(plan_id)
        path = self._path(plan_id, "json" if kind == "response" else "mcap")
        for _ in range(_READ_ATTEMPTS):
            manifest = self._load_manifest(plan_id)
            if manifest is None:
                return None
            expected = manifest.response if kind == "response" else manifest.log
            if expected is None:
                return None
            try:
                data = path.read_bytes()
            except FileNotFoundError:
                if self._manifest_replaced(plan_id, manifest):
                    continue
                raise CorruptPlanError(plan_id, f"{path.name} is missing") from None
            if len(data) != expected.size or hashlib.sha256(data).hexdigest() != expected.sha256:
                if self._manifest_replaced(plan_id, manifest):
                    continue
                raise CorruptPlanError(
                    plan_id, f"{path.name} does not match its manifest ({len(data)} bytes)"
                )
            with contextlib.suppress(FileNotFoundError, PermissionError):
                os.utime(self._path(plan_id, "manifest.json"))
            return data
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

    def _enforce_bound(self, *, keep: str) -> None:
        """Evict least-recently-used plans other than ``keep`` until under the bound."""
        if sum(f.size for f in self._scan(remove_stale_temps=True).values()) <= self._max_bytes:
            return
        with self._locked(exclusive=True):
            files = self._scan(remove_stale_temps=True)
            # No put is between its first replace and its manifest's while we hold the
            # lock exclusively, so artefacts without a manifest are a killed put's leftovers.
            orphans = [f for f in files.values() if f.manifest_mtime_ns is None]
            committed = {i: f for i, f in files.items() if f.manifest_mtime_ns is not None}
            total = sum(f.size for f in committed.values())
            candidates = sorted(
                (i for i in committed if i != keep),
                key=lambda i: (committed[i].manifest_mtime_ns, i),
            )
            victims: list[_PlanFiles] = []
            for plan_id in candidates:
                if total <= self._max_bytes:
                    break
                victims.append(committed[plan_id])
                total -= committed[plan_id].size
            self._remove(victims, orphans)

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
