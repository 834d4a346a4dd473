"""The file store: one plan file per plan, verification, id checks, LRU bound, concurrency,
ENOSPC, artefacts (the log and the figures) added after the plan."""

from __future__ import annotations

import errno
import hashlib
import json
import multiprocessing
import os
import re
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import service.store.files
import service.store.verify
from service.store import (
    ARTEFACT_NAMES,
    CorruptPlanError,
    InvalidPlanIdError,
    PlanStore,
    StoreError,
    StoreFullError,
    is_plan_id,
)
from service.store.bound import SizeBound
from service.store.files import RECONCILE_PUTS
from service.store.layout import STALE_TEMP_AGE_S
from service.store.records import HEADER_BYTES, PlanHeader, Record
from service.store.usage import USAGE_NAME
from service.store.verify import RACY_WINDOW_S

BIG = 10**9
"""A bound no test reaches."""
LOG = "log.mcap"


def plan_id(n: int | str) -> str:
    """A well-formed id derived from ``n``."""
    return hashlib.sha256(str(n).encode()).hexdigest()


def request_of(pid: str, size: int = 32) -> bytes:
    """Deterministic canonical request bytes for ``pid``."""
    return json.dumps({"request": pid, "pad": "r" * size}).encode()


def response_of(pid: str, size: int = 64) -> bytes:
    """Deterministic response bytes for ``pid``, as two workers computing it would produce."""
    return json.dumps({"plan_id": pid, "pad": "x" * size}).encode()


def log_of(pid: str, size: int = 256) -> bytes:
    """Deterministic binary log bytes for ``pid``."""
    seed = hashlib.sha256(pid.encode()).digest()
    return (seed * (size // len(seed) + 1))[:size]


def put_plan(s: PlanStore, pid: str, *, size: int = 64, log: int | None = 256) -> None:
    """Put ``pid``'s plan, then (``log`` not None) its log of ``log`` bytes as an artefact."""
    s.put(pid, request_of(pid), response_of(pid, size))
    if log is not None:
        assert s.put_artefact(pid, LOG, log_of(pid, log))


def paths(root: Path, pid: str) -> dict[str, Path]:
    """The documented layout of one plan's files."""
    shard = root / pid[:2]
    named = {name: shard / f"{pid}.{name}" for name in ARTEFACT_NAMES}
    return {
        "plan": shard / f"{pid}.plan",
        "manifest": shard / f"{pid}.artefacts.json",
        "used": shard / f"{pid}.used",
        **named,
    }


def all_files(top: Path) -> set[Path]:
    """Every regular file under ``top`` (hidden ones included)."""
    return {Path(d) / n for d, _, names in os.walk(top) for n in names}


def temp_files(root: Path) -> set[Path]:
    """Every temp file a writer leaves in the store."""
    return {p for p in all_files(root) if p.name.startswith(".") and p.name.endswith(".tmp")}


def usage_total(root: Path) -> int | None:
    """The running total in the store's usage file; None if it holds none."""
    match = re.search(rb"bytes=(\d+) ", (root / USAGE_NAME).read_bytes())
    return None if match is None else int(match[1])


def count_scans(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A one-item list counting full scans of any store from now on."""
    scans = [0]
    real = SizeBound.scan

    def scan(self: SizeBound, *, remove_stale_temps: bool) -> Any:
        scans[0] += 1
        return real(self, remove_stale_temps=remove_stale_temps)

    monkeypatch.setattr(SizeBound, "scan", scan)
    return scans


def set_age(path: Path, seconds_ago: float) -> None:
    """Backdate a file's mtime."""
    t = time.time() - seconds_ago
    os.utime(path, (t, t))


def age_plan(root: Path, pid: str, seconds_ago: float) -> None:
    """Make the plan's last use ``seconds_ago``: its plan file and ``used`` file."""
    for kind in ("plan", "used"):
        if paths(root, pid)[kind].exists():
            set_age(paths(root, pid)[kind], seconds_ago)


def last_use(root: Path, pid: str) -> float:
    """The plan's recency: the later mtime of its plan file and ``used`` file."""
    p = paths(root, pid)
    return max(p[k].stat().st_mtime for k in ("plan", "used") if p[k].exists())


def part_range(root: Path, pid: str, kind: str) -> tuple[int, int]:
    """(start, size) of a part in the plan's file, from its header."""
    header = PlanHeader.decode(pid, paths(root, pid)["plan"].read_bytes()[:HEADER_BYTES])
    assert header is not None
    start, record = header.part(kind)
    return start, record.size


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tmp_path / "store"


@pytest.fixture
def store(root: Path) -> PlanStore:
    return PlanStore(root, max_bytes=BIG)


# -- round trip ------------------------------------------------------------------------


def test_a_plan_is_one_file_header_request_response(store: PlanStore, root: Path) -> None:
    pid = plan_id(1)
    request, response = b'{"goal": [1, 1, 1]}', b'{"ok": true}'
    store.put(pid, request, response)
    assert {p.name for p in all_files(root / pid[:2])} == {f"{pid}.plan"}
    content = paths(root, pid)["plan"].read_bytes()
    header = PlanHeader(Record.of(request), Record.of(response))
    assert content == header.encode(pid) + request + response
    assert content[:HEADER_BYTES].startswith(b"holoplan-plan 1 id=" + pid.encode())
    assert hashlib.sha256(request).hexdigest().encode() in content[:HEADER_BYTES]
    assert store.get_request(pid) == request
    assert store.get_response(pid) == response
    reader = store.open_response(pid)
    assert reader is not None
    with reader:
        assert reader.size == len(response) and reader.read() == response
    # the first read created the plan's recency file; the plan file is unchanged
    assert {p.name for p in all_files(root / pid[:2])} == {f"{pid}.plan", f"{pid}.used"}
    assert paths(root, pid)["plan"].read_bytes() == content


def test_round_trip_with_log(store: PlanStore, root: Path) -> None:
    pid = plan_id(2)
    log = bytes(range(256)) * 10
    store.put(pid, request_of(pid), b'{"ok": true}')
    assert store.get_artefact(pid, LOG) is None and store.open_artefact(pid, LOG) is None
    assert store.put_artefact(pid, LOG, log)
    assert store.get_artefact(pid, LOG) == log
    reader = store.open_artefact(pid, LOG)
    assert reader is not None
    with reader:
        assert reader.size == len(log) and reader.read(10, 5) == log[10:15]
    assert paths(root, pid)["log.mcap"].read_bytes() == log
    manifest = json.loads(paths(root, pid)["manifest"].read_bytes())
    assert manifest["artefacts"] == {
        LOG: {"sha256": hashlib.sha256(log).hexdigest(), "size": len(log)}
    }
    assert store.get_response(pid) == b'{"ok": true}'
    assert store.get_request(pid) == request_of(pid)


def test_empty_parts_and_empty_artefacts(store: PlanStore) -> None:
    pid = plan_id(3)
    store.put(pid, b"", b"")
    assert store.get_request(pid) == b"" and store.get_response(pid) == b""
    assert store.put_artefact(pid, LOG, b"")
    assert store.get_artefact(pid, LOG) == b""


@settings(max_examples=40, deadline=None)
@given(
    request=st.binary(max_size=2048),
    response=st.binary(max_size=4096),
    log=st.none() | st.binary(max_size=4096),
)
def test_round_trip_any_bytes(request: bytes, response: bytes, log: bytes | None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        s = PlanStore(Path(tmp), max_bytes=BIG)
        pid = plan_id(request.hex() + response.hex())
        s.put(pid, request, response)
        if log is not None:
            assert s.put_artefact(pid, LOG, log)
        assert s.get_request(pid) == request
        assert s.get_response(pid) == response
        assert s.get_artefact(pid, LOG) == log


def test_unknown_id_is_none_and_reading_creates_nothing(store: PlanStore, root: Path) -> None:
    pid = plan_id("unknown")
    assert store.get_request(pid) is None
    assert store.get_response(pid) is None
    assert store.open_response(pid) is None
    assert store.get_artefact(pid, LOG) is None
    assert store.open_artefact(pid, LOG) is None
    assert store.put_artefact(pid, LOG, b"log") is False
    assert not store.delete(pid)
    assert store.stats() == {"plans": 0, "bytes": 0}
    assert not root.exists()
    store.put(plan_id("other"), b"{}", b"{}")
    assert store.get_response(pid) is None


def syscalls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, ...]]:
    """Every fdatasync, fsync (by the path of the fd) and replace from now on, in order."""
    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc/self/fd to name fsynced descriptors")
    events: list[tuple[str, ...]] = []
    real_fdatasync, real_fsync, real_replace = os.fdatasync, os.fsync, os.replace

    def named(fd: int) -> str:
        return os.path.realpath(os.readlink(f"/proc/self/fd/{fd}"))

    def fdatasync(fd: int) -> None:
        events.append(("fdatasync", named(fd)))
        real_fdatasync(fd)

    def fsync(fd: int) -> None:
        events.append(("fsync", named(fd)))
        real_fsync(fd)

    def replace(src: Any, dst: Any) -> None:
        events.append(("replace", os.path.realpath(src), os.path.realpath(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fdatasync", fdatasync)
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    return events


def test_a_put_is_one_data_sync_one_rename_then_one_directory_fsync(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id(5)
    (root / pid[:2]).mkdir(parents=True)
    events = syscalls(monkeypatch)
    store.put(pid, request_of(pid), response_of(pid, 30_000))
    monkeypatch.undo()

    final = os.path.realpath(paths(root, pid)["plan"])
    shard = os.path.realpath(root / pid[:2])
    assert len(events) == 3, events
    (sync, temp), replace, fsync = events[0], events[1], events[2]
    assert sync == "fdatasync" and Path(temp).name.startswith(f".{pid}.plan.")
    assert replace == ("replace", temp, final)  # the synced temp, renamed into place
    assert fsync == ("fsync", shard)  # then the name made durable, once
    assert store.get_response(pid) == response_of(pid, 30_000)


def test_every_put_costs_two_syncs_also_re_puts_and_puts_of_a_plan_with_artefacts(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ids = [plan_id(f"sync-{n}") for n in range(10)]
    for pid in ids[:3]:
        put_plan(store, pid)  # with their logs
    for pid in ids:
        (root / pid[:2]).mkdir(exist_ok=True)  # a new shard costs one more fsync, once
    events = syscalls(monkeypatch)
    for pid in ids:
        store.put(pid, request_of(pid), response_of(pid))
    monkeypatch.undo()
    assert sum(e[0] == "fdatasync" for e in events) == len(ids)
    assert sum(e[0] == "fsync" for e in events) == len(ids)
    assert sum(e[0] == "replace" for e in events) == len(ids)
    for pid in ids[:3]:
        assert store.get_artefact(pid, LOG) == log_of(pid)  # kept by the re-put


def test_put_artefact_syncs_the_artefact_and_the_manifest_renames_manifest_last(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("artefact-syncs")
    store.put(pid, b"{}", b"{}")
    events = syscalls(monkeypatch)
    assert store.put_artefact(pid, LOG, b"log")
    monkeypatch.undo()
    final = {k: os.path.realpath(p) for k, p in paths(root, pid).items()}
    replaces = [e for e in events if e[0] == "replace"]
    assert [e[2] for e in replaces] == [final[LOG], final["manifest"]]
    syncs = [e for e in events if e[0] == "fdatasync"]
    assert sorted(s[1] for s in syncs) == sorted(r[1] for r in replaces)
    # each temp is on disk before its rename; one directory fsync at the end
    assert events.index(("fdatasync", replaces[0][1])) < events.index(replaces[0])
    assert events.index(("fdatasync", replaces[1][1])) < events.index(replaces[1])
    assert events[-1] == ("fsync", os.path.realpath(root / pid[:2]))
    assert sum(e[0] == "fsync" for e in events) == 1


# -- ids -------------------------------------------------------------------------------

MALFORMED_IDS = [
    "",
    ".",
    "..",
    "../../etc/passwd",
    "../" + "a" * 61,
    "/" + "a" * 63,
    "aa/../../" + "a" * 55,
    "a" * 62 + "/.",
    "A" * 64,
    "a" * 63,
    "a" * 65,
    "a" * 63 + "\0",
    "\0" + "a" * 63,
    "a" * 64 + "\n",
    "a" * 63 + " ",
    "g" * 64,
    "０" * 64,
    "a" * 60 + ".tmp",
    "aa\\" + "a" * 61,
]


@pytest.mark.parametrize("bad_id", MALFORMED_IDS)
@pytest.mark.parametrize(
    "call",
    [
        lambda s, i: s.put(i, b"{}", b"{}"),
        lambda s, i: s.get_request(i),
        lambda s, i: s.get_response(i),
        lambda s, i: s.open_response(i),
        lambda s, i: s.delete(i),
        lambda s, i: s.put_artefact(i, LOG, b"log"),
        lambda s, i: s.get_artefact(i, LOG),
        lambda s, i: s.open_artefact(i, LOG),
    ],
    ids=[
        "put",
        "get_request",
        "get_response",
        "open_response",
        "delete",
        "put_artefact",
        "get_artefact",
        "open_artefact",
    ],
)
def test_malformed_id_is_refused_before_touching_disk(
    tmp_path: Path, bad_id: str, call: Callable[[PlanStore, str], object]
) -> None:
    s = PlanStore(tmp_path / "a" / "store", max_bytes=BIG)
    with pytest.raises(InvalidPlanIdError, match="64 lowercase hex"):
        call(s, bad_id)
    assert not is_plan_id(bad_id)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("bad_id", MALFORMED_IDS)
def test_malformed_id_leaves_existing_store_untouched(store: PlanStore, bad_id: str) -> None:
    store.put(plan_id(6), b"{}", b"{}")
    outside = store.root.parent
    before = all_files(outside)
    with pytest.raises(InvalidPlanIdError):
        store.put(bad_id, b"{}", b"{}")
    with pytest.raises(InvalidPlanIdError):
        store.put_artefact(bad_id, LOG, b"log")
    assert all_files(outside) == before


def test_is_plan_id() -> None:
    assert is_plan_id(plan_id(7))
    assert is_plan_id("0" * 64)
    assert not is_plan_id(b"0" * 64)  # type: ignore[arg-type]
    assert not is_plan_id(None)  # type: ignore[arg-type]


def test_errors_share_a_base() -> None:
    for exc in (CorruptPlanError, InvalidPlanIdError, StoreFullError):
        assert issubclass(exc, StoreError)
    assert CorruptPlanError(plan_id(8)).plan_id == plan_id(8)


def test_max_bytes_must_be_positive(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="max_bytes"):
        PlanStore(tmp_path, max_bytes=0)


# -- commit marker and corruption ------------------------------------------------------


@pytest.mark.parametrize("part", ["request", "response"])
def test_a_flipped_byte_in_a_part_makes_that_part_corrupt_only(
    store: PlanStore, root: Path, part: str
) -> None:
    pid = plan_id(9)
    store.put(pid, request_of(pid), response_of(pid))
    start, size = part_range(root, pid, part)
    path = paths(root, pid)["plan"]
    data = bytearray(path.read_bytes())
    data[start + size // 2] ^= 0x01
    path.write_bytes(bytes(data))
    read = store.get_request if part == "request" else store.get_response
    other = store.get_response if part == "request" else store.get_request
    with pytest.raises(CorruptPlanError, match=pid) as exc:
        read(pid)
    assert exc.value.plan_id == pid
    assert other(pid) is not None  # the intact part still verifies
    if part == "response":
        with pytest.raises(CorruptPlanError, match=pid):
            store.open_response(pid)


@pytest.mark.parametrize("damage", ["truncate", "extend", "truncate_into_header"])
def test_a_plan_file_of_the_wrong_size_is_corrupt(
    store: PlanStore, root: Path, damage: str
) -> None:
    pid = plan_id(10)
    put_plan(store, pid)
    path = paths(root, pid)["plan"]
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[:-1])
    elif damage == "extend":
        path.write_bytes(data + b"\0")
    else:
        path.write_bytes(data[: HEADER_BYTES - 1])
    if damage == "truncate_into_header":  # no header left: not a plan
        assert store.get_request(pid) is None and store.get_response(pid) is None
        assert store.get_artefact(pid, LOG) is None
        return
    for read in (store.get_request, store.get_response, store.open_response):
        with pytest.raises(CorruptPlanError, match=pid):
            read(pid)
    assert store.get_artefact(pid, LOG) == log_of(pid)  # its artefacts are unaffected


@pytest.mark.parametrize("damage", ["flip", "truncate", "extend", "delete"])
def test_a_damaged_log_is_corrupt_and_the_plan_is_not(
    store: PlanStore, root: Path, damage: str
) -> None:
    pid = plan_id(11)
    put_plan(store, pid)
    path = paths(root, pid)[LOG]
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0x01
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(bytes(data[:-1]))
    elif damage == "extend":
        path.write_bytes(bytes(data) + b"\0")
    else:
        path.unlink()
    for read in (store.get_artefact, store.open_artefact):
        with pytest.raises(CorruptPlanError, match=pid):
            read(pid, LOG)
    assert store.get_response(pid) == response_of(pid)
    assert store.get_request(pid) == request_of(pid)
    assert store.put_artefact(pid, LOG, log_of(pid))  # rendered again: repaired
    assert store.get_artefact(pid, LOG) == log_of(pid)


def test_missing_plan_file_means_not_stored(store: PlanStore, root: Path) -> None:
    pid = plan_id(12)
    put_plan(store, pid)
    paths(root, pid)["plan"].unlink()  # as a killed eviction leaves its other files
    assert store.get_request(pid) is None
    assert store.get_response(pid) is None
    assert store.get_artefact(pid, LOG) is None
    assert store.open_artefact(pid, LOG) is None
    assert store.put_artefact(pid, "figure.png", b"png") is False
    assert store.stats()["plans"] == 0


@pytest.mark.parametrize(
    "header",
    [
        b"",
        b"garbage",
        b"\xff" * HEADER_BYTES,
        b"format 2",
        b"other id",
        b"size not digits",
        b"short",
    ],
)
def test_an_invalid_header_means_not_stored(store: PlanStore, root: Path, header: bytes) -> None:
    pid = plan_id(13)
    store.put(pid, b"{}", b"{}")
    path = paths(root, pid)["plan"]
    valid = path.read_bytes()[:HEADER_BYTES]
    if header == b"format 2":
        header = valid.replace(b"holoplan-plan 1 ", b"holoplan-plan 2 ")
    elif header == b"other id":
        header = PlanHeader(Record.of(b"{}"), Record.of(b"{}")).encode(plan_id(14))
    elif header == b"size not digits":
        header = valid[:-3] + b"x2\n"
    elif header == b"short":
        header = valid[:-2] + b"\n"
    path.write_bytes(header + b"{}{}")
    assert store.get_request(pid) is None
    assert store.get_response(pid) is None
    assert store.put_artefact(pid, LOG, b"log") is False


def test_a_plan_file_of_another_id_is_not_a_commit(store: PlanStore, root: Path) -> None:
    a, b = plan_id(15), plan_id(16)
    store.put(a, b"{}", b"{}")
    paths(root, b)["plan"].parent.mkdir(parents=True, exist_ok=True)
    paths(root, b)["plan"].write_bytes(paths(root, a)["plan"].read_bytes())
    assert store.get_response(b) is None
    assert store.get_request(b) is None


@pytest.mark.parametrize("field", ["request sha256", "response sha256", "request size"])
def test_a_changed_record_in_the_header_is_corrupt(
    store: PlanStore, root: Path, field: str
) -> None:
    pid = plan_id(17)
    store.put(pid, request_of(pid), response_of(pid))
    path = paths(root, pid)["plan"]
    content = path.read_bytes()
    part = field.split()[0]
    sha = hashlib.sha256(request_of(pid) if part == "request" else response_of(pid)).hexdigest()
    if field.endswith("sha256"):
        changed = ("0" if sha[0] != "0" else "1") + sha[1:]
        path.write_bytes(content.replace(sha.encode(), changed.encode()))
    else:
        size = b"%020d" % len(request_of(pid))
        path.write_bytes(content.replace(size, b"%020d" % (len(request_of(pid)) - 1)))
    read = store.get_request if part == "request" else store.get_response
    with pytest.raises(CorruptPlanError, match=pid):
        read(pid)


@pytest.mark.parametrize("manifest", [b"", b"{not json", b"[]", b'{"format": 2}', b"\xff"])
def test_an_invalid_artefacts_manifest_means_no_artefacts_and_is_rewritten(
    store: PlanStore, root: Path, manifest: bytes
) -> None:
    pid = plan_id(18)
    put_plan(store, pid)
    paths(root, pid)["manifest"].write_bytes(manifest)
    assert store.get_artefact(pid, LOG) is None
    assert store.get_response(pid) == response_of(pid)  # the plan is unaffected
    assert store.put_artefact(pid, LOG, log_of(pid))
    assert store.get_artefact(pid, LOG) == log_of(pid)


def test_stray_temp_files_are_invisible_and_stale_ones_are_cleaned(
    store: PlanStore, root: Path
) -> None:
    pid = plan_id(19)
    shard = root / pid[:2]
    shard.mkdir(parents=True)
    stale = shard / f".{pid}.plan.abc123.tmp"
    stale_old_layout = shard / f".{pid}.json.ghi789.tmp"
    fresh = shard / f".{pid}.artefacts.def456.tmp"
    stale.write_bytes(response_of(pid))
    stale_old_layout.write_bytes(response_of(pid))
    fresh.write_bytes(b"{}")
    set_age(stale, STALE_TEMP_AGE_S + 60)
    set_age(stale_old_layout, STALE_TEMP_AGE_S + 60)
    assert store.get_response(pid) is None
    assert store.stats() == {"plans": 0, "bytes": 0}

    store.put(plan_id(20), b"{}", b"{}")  # a store's first put rebuilds its total by a scan
    assert not stale.exists() and not stale_old_layout.exists()
    assert fresh.exists(), "a temp file of a live writer must survive the scan"
    assert store.get_response(pid) is None


def test_delete_removes_the_plan(store: PlanStore, root: Path) -> None:
    pid, other = plan_id(21), plan_id(22)
    for p in (pid, other):
        put_plan(store, p)
        assert store.put_artefact(p, "figure.svg", b"<svg/>")
        store.get_response(p)  # creates its recency file
    assert store.delete(pid)
    assert store.get_response(pid) is None
    assert not any(p.exists() for p in paths(root, pid).values())
    assert not store.delete(pid)
    assert store.get_artefact(other, LOG) == log_of(other)
    assert usage_total(root) == store.stats()["bytes"]


def test_delete_unlinks_the_plan_file_and_manifest_durably_before_the_artefacts(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id(23)
    put_plan(store, pid)
    events: list[str] = []
    real_unlink, real_fsync = Path.unlink, os.fsync

    def unlink(self: Path, missing_ok: bool = False) -> None:
        if self.exists():
            events.append(self.name.removeprefix(pid + "."))
        real_unlink(self, missing_ok=missing_ok)

    def fsync(fd: int) -> None:
        events.append("fsync")
        real_fsync(fd)

    monkeypatch.setattr(Path, "unlink", unlink)
    monkeypatch.setattr(os, "fsync", fsync)
    assert store.delete(pid)
    monkeypatch.undo()
    assert events == ["plan", "artefacts.json", "fsync", LOG, "used"]


def test_delete_on_missing_root_creates_nothing(tmp_path: Path) -> None:
    s = PlanStore(tmp_path / "store", max_bytes=BIG)
    assert not s.delete(plan_id(24))
    assert list(tmp_path.iterdir()) == []


# -- size bound ------------------------------------------------------------------------


def plan_bytes(tmp_path: Path, pid: str) -> int:
    """What one plan made by put_plan counts against the bound (plan file and log)."""
    probe = PlanStore(tmp_path / "probe", max_bytes=BIG)
    put_plan(probe, pid)
    return probe.stats()["bytes"]


def test_stats_count_plans_and_bytes(store: PlanStore, root: Path) -> None:
    pids = [plan_id(n) for n in range(3)]
    for pid in pids:
        put_plan(store, pid)
    expected = sum(p.stat().st_size for p in all_files(root) if p.parent != root)
    assert store.stats() == {"plans": 3, "bytes": expected}
    assert usage_total(root) == expected


@pytest.mark.parametrize(
    "read",
    [
        lambda s, i: s.get_request(i),
        lambda s, i: s.get_response(i),
        lambda s, i: s.open_response(i).close(),
        lambda s, i: s.get_artefact(i, LOG),
        lambda s, i: s.open_artefact(i, LOG).close(),
    ],
    ids=["get_request", "get_response", "open_response", "get_artefact", "open_artefact"],
)
def test_reading_refreshes_recency_and_leaves_the_plan_file_alone(
    store: PlanStore, root: Path, read: Callable[[PlanStore, str], object]
) -> None:
    pid = plan_id(25)
    put_plan(store, pid)
    age_plan(root, pid, 1000)
    before = os.stat(paths(root, pid)["plan"])
    read(store, pid)
    assert time.time() - last_use(root, pid) < 60
    after = os.stat(paths(root, pid)["plan"])
    assert (after.st_mtime_ns, after.st_ctime_ns) == (before.st_mtime_ns, before.st_ctime_ns)


@pytest.mark.parametrize("touched", [0, 1])
def test_eviction_is_least_recently_used(tmp_path: Path, root: Path, touched: int) -> None:
    a, b, c = plan_id("a"), plan_id("b"), plan_id("c")
    s = PlanStore(root, max_bytes=2 * plan_bytes(tmp_path, a) + 10)
    put_plan(s, a)
    put_plan(s, b)
    age_plan(root, a, 200)
    age_plan(root, b, 100)
    read = [a, b][touched]
    assert s.get_response(read) is not None  # now the most recently used
    put_plan(s, c)
    evicted = [b, a][touched]
    assert s.get_response(evicted) is None
    assert not any(p.exists() for p in paths(root, evicted).values())
    assert s.get_response(read) == response_of(read)
    assert s.get_artefact(c, LOG) == log_of(c)
    assert s.stats()["bytes"] <= s.max_bytes


def test_total_stays_under_the_bound(tmp_path: Path, root: Path) -> None:
    limit = 5 * plan_bytes(tmp_path, plan_id(0))
    s = PlanStore(root, max_bytes=limit)
    for n in range(40):
        pid = plan_id(n)
        put_plan(s, pid, size=n * 7 % 200, log=n * 31 % 500)
        stats = s.stats()
        assert stats["bytes"] <= limit
        assert s.get_response(pid) == response_of(pid, size=n * 7 % 200)  # never the new one
    assert 2 <= stats["plans"] <= 40


def test_plan_larger_than_the_bound_is_kept_and_evicts_the_rest(root: Path) -> None:
    s = PlanStore(root, max_bytes=2000)
    small, huge = plan_id("small"), plan_id("huge")
    s.put(small, b"{}", b"{}")
    s.put(huge, b"{}", b"\0" * 5000)
    assert s.get_response(huge) == b"\0" * 5000
    assert s.get_response(small) is None
    assert s.stats()["plans"] == 1


def test_orphaned_artefacts_are_removed_by_eviction(tmp_path: Path, root: Path) -> None:
    pid, orphan = plan_id(26), plan_id(27)
    s = PlanStore(root, max_bytes=plan_bytes(tmp_path, pid) + 10)
    put_plan(s, orphan)
    paths(root, orphan)["plan"].unlink()  # as if its eviction was killed after the fsync
    put_plan(s, pid)
    assert not any(p.exists() for p in paths(root, orphan).values())
    assert s.get_response(pid) == response_of(pid)


def write_old_layout(root: Path, pid: str, *, figure: bool = True) -> int:
    """The files of a plan stored by the layout before the plan file; their bytes."""
    shard = root / pid[:2]
    shard.mkdir(parents=True, exist_ok=True)
    response, log = response_of(pid), log_of(pid)
    manifest = {
        "format": 1,
        "plan_id": pid,
        "response": Record.of(response).to_json(),
        "log": Record.of(log).to_json(),
    }
    files = {"json": response, "mcap": log, "manifest.json": json.dumps(manifest).encode()}
    if figure:
        files["figure.png"] = b"\x89PNG old"
    for suffix, data in files.items():
        (shard / f"{pid}.{suffix}").write_bytes(data)
    return sum(len(d) for d in files.values())


def test_files_of_the_old_layout_are_removed_by_reconciliation(root: Path) -> None:
    old, both, new = plan_id("old"), plan_id("both"), plan_id("new")
    leaked = write_old_layout(root, old) + write_old_layout(root, both, figure=False)
    upgraded = PlanStore(root, max_bytes=BIG)
    assert upgraded.get_response(old) is None  # not a plan any more
    assert upgraded.stats() == {"plans": 0, "bytes": leaked}
    put_plan(upgraded, both)  # stored again by the new code, beside its old files
    put_plan(upgraded, new)
    assert upgraded.get_response(both) == response_of(both)
    # the first put of the store reconciled: every file of the old layout is gone
    for pid in (old, both):
        for suffix in ("json", "mcap", "manifest.json"):
            assert not (root / pid[:2] / f"{pid}.{suffix}").exists()
    assert not (root / old[:2] / f"{old}.figure.png").exists()
    assert upgraded.stats()["plans"] == 2
    assert usage_total(root) == upgraded.stats()["bytes"]
    assert all(p.name.split(".", 1)[1] != "json" for p in all_files(root) if p.parent != root)


def test_old_layout_left_after_reconciliation_is_removed_with_its_plan(
    store: PlanStore, root: Path
) -> None:
    pid = plan_id("late-old")
    store.put(pid, b"{}", b"{}")  # reconciled here
    write_old_layout(root, pid)  # e.g. an old process still writing
    assert store.delete(pid)
    assert [p for p in all_files(root) if p.parent != root] == []


# -- running total ---------------------------------------------------------------------


def test_puts_after_the_first_do_not_scan_the_store(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scans = count_scans(monkeypatch)
    put_plan(store, plan_id(30))
    assert scans == [1]  # the first put of a store object rebuilds the total
    for n in range(31, 60):
        put_plan(store, plan_id(n), log=256 if n % 3 else None)
    store.delete(plan_id(31))
    assert scans == [1]
    assert usage_total(root) == store.stats()["bytes"]


def test_eviction_at_the_bound_scans_once_per_store_turnover(
    tmp_path: Path, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plans_at_bound = 10
    s = PlanStore(root, max_bytes=plans_at_bound * plan_bytes(tmp_path, plan_id(0)))
    scans = count_scans(monkeypatch)
    puts = 100
    for n in range(puts):
        pid = plan_id(n)
        put_plan(s, pid)
        assert s.stats()["bytes"] == usage_total(root) <= s.max_bytes
    assert s.stats()["plans"] == plans_at_bound
    # stats() scans too: 2 per put are the test's own; the store's are one per put
    # of a whole store's worth of plans (candidates from one scan last that long).
    assert scans[0] - puts <= 2 + puts // (plans_at_bound - 1)


@settings(max_examples=30, deadline=None)
@given(
    ops=st.lists(
        st.tuples(
            st.sampled_from(["put", "put_log", "put_figure", "delete", "read", "new_store"]),
            st.integers(0, 7),
            st.integers(0, 600),
        ),
        max_size=40,
    )
)
def test_running_total_agrees_with_a_full_scan(ops: list[tuple[str, int, int]]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        s = PlanStore(root, max_bytes=2500)
        for op, n, size in ops:
            pid = plan_id(n)
            if op == "put":
                s.put(pid, request_of(pid, size=size // 4), response_of(pid, size=size))
            elif op == "put_log":
                s.put_artefact(pid, LOG, log_of(pid, size=size))
            elif op == "put_figure":
                s.put_artefact(pid, "figure.svg", log_of(pid, size=size // 2))
            elif op == "delete":
                s.delete(pid)
            elif op == "read":
                s.get_response(pid)
            else:
                s = PlanStore(root, max_bytes=2500)
            running = usage_total(root) if (root / USAGE_NAME).exists() else None
            stats = s.stats()
            if op.startswith("put") and running is not None:
                assert stats["bytes"] <= s.max_bytes or stats["plans"] == 1
            if op == "put":
                assert running is not None
            if running is not None:  # a delete before any put leaves no total
                assert running == stats["bytes"]


@pytest.mark.parametrize("damage", ["missing", "empty", "garbage", "flipped digit", "too low"])
def test_a_damaged_or_wrong_usage_file_is_rebuilt_by_a_scan(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch, damage: str
) -> None:
    put_plan(store, plan_id(0))
    usage = root / USAGE_NAME
    stale = usage.read_bytes()
    for n in range(1, 3):
        put_plan(store, plan_id(n))
    content = usage.read_bytes()
    if damage == "missing":
        usage.unlink()
    elif damage == "empty":
        usage.write_bytes(b"")
    elif damage == "garbage":
        usage.write_bytes(b"\0" * len(content))
    elif damage == "flipped digit":
        i = content.index(b"bytes=") + 20
        usage.write_bytes(content[:i] + bytes([content[i] ^ 1]) + content[i + 1 :])
    else:  # a valid file that undercounts (left by a killed writer): a restart rescans
        usage.write_bytes(stale)
        store = PlanStore(root, max_bytes=BIG)
    scans = count_scans(monkeypatch)
    store.put(plan_id(9), b"{}", b"{}")
    assert scans == [1]
    assert usage_total(root) == store.stats()["bytes"]


def test_the_total_is_rebuilt_every_reconcile_puts(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("service.store.files.RECONCILE_PUTS", 4)
    scans = count_scans(monkeypatch)
    for n in range(13):
        store.put(plan_id(n), b"{}", b"{}")
    assert scans == [4]  # puts 1, 5, 9 and 13: one in every 4
    assert RECONCILE_PUTS >= 1000  # the real period: rare next to the puts


def test_files_removed_behind_the_stores_back_are_found_by_the_next_store(
    root: Path,
) -> None:
    s = PlanStore(root, max_bytes=BIG)
    for n in range(4):
        put_plan(s, plan_id(n))
    for p in paths(root, plan_id(0)).values():
        p.unlink(missing_ok=True)
    restarted = PlanStore(root, max_bytes=BIG)  # a restarted worker
    restarted.put(plan_id(5), b"{}", b"{}")
    assert usage_total(root) == restarted.stats()["bytes"]


# -- concurrency -----------------------------------------------------------------------

WORKERS = 4
PLANS_PER_WORKER = 20
SHARED = 8
"""Ids every worker puts (same deterministic bytes); the rest are the worker's own."""


def worker_ids(worker: int) -> list[str]:
    """The ids one worker puts: the shared ones, then its own."""
    own = [plan_id(f"w{worker}-{n}") for n in range(PLANS_PER_WORKER - SHARED)]
    return [plan_id(f"shared-{n}") for n in range(SHARED)] + own


def all_ids() -> set[str]:
    """Every id any worker puts."""
    return {pid for w in range(WORKERS) for pid in worker_ids(w)}


def run_worker(args: tuple[str, int, int]) -> int:
    """Put this worker's plans and their logs, reading everyone's as it goes; how many
    reads were verified."""
    root, max_bytes, worker = args
    s = PlanStore(Path(root), max_bytes=max_bytes)
    everyone = sorted(all_ids())
    verified = 0
    for n, pid in enumerate(worker_ids(worker)):
        s.put(pid, request_of(pid), response_of(pid, size=n * 13))
        s.put_artefact(pid, LOG, log_of(pid, size=200 + n * 29))
        for other in everyone[n::PLANS_PER_WORKER]:
            request, response = s.get_request(other), s.get_response(other)
            log = s.get_artefact(other, LOG)
            if response is not None:
                assert json.loads(response)["plan_id"] == other
                verified += 1
            if request is not None:
                assert request == request_of(other)
            if log is not None:
                assert log == log_of(other, size=len(log))
    return verified


def expected_response(pid: str) -> bytes:
    """The response every worker writes for ``pid``."""
    n = next(i for w in range(WORKERS) for i, p in enumerate(worker_ids(w)) if p == pid)
    return response_of(pid, size=n * 13)


@pytest.mark.parametrize("bounded", [False, True], ids=["unbounded", "evicting"])
def test_concurrent_puts_from_several_processes(tmp_path: Path, root: Path, bounded: bool) -> None:
    max_bytes = 12_000 if bounded else BIG
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(WORKERS) as pool:
        verified = pool.map(run_worker, [(str(root), max_bytes, w) for w in range(WORKERS)])
    assert all(v > 0 for v in verified)

    s = PlanStore(root, max_bytes=max_bytes)
    present = 0
    for pid in all_ids():
        response = s.get_response(pid)
        if response is None:
            assert bounded, f"{pid} lost without eviction"
            assert not paths(root, pid)["plan"].exists()
            continue
        present += 1
        assert response == expected_response(pid)
        assert s.get_request(pid) == request_of(pid)
        log = s.get_artefact(pid, LOG)
        if not bounded:
            assert log is not None
        assert log is None or log == log_of(pid, size=len(log))
    stats = s.stats()
    assert stats["plans"] == present
    assert usage_total(root) == stats["bytes"], "the running total drifted"
    assert temp_files(root) == set()
    if bounded:
        assert stats["bytes"] <= max_bytes
        assert 0 < present < len(all_ids())
    else:
        assert present == len(all_ids()) == WORKERS * (PLANS_PER_WORKER - SHARED) + SHARED


# -- full disk -------------------------------------------------------------------------


def failing_at(
    monkeypatch: pytest.MonkeyPatch, function: str, failing_call: int, code: int
) -> None:
    """Make call number ``failing_call`` of ``os.<function>`` fail with ``code``."""
    real = getattr(os, function)
    calls = iter(range(1000))

    def failing(*args: Any) -> Any:
        if next(calls) == failing_call:
            raise OSError(code, os.strerror(code))
        return real(*args)

    monkeypatch.setattr(os, function, failing)


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT], ids=["ENOSPC", "EDQUOT"])
@pytest.mark.parametrize(
    ("function", "failing_call"),
    [("write", 0), ("write", 1), ("write", 2), ("fdatasync", 0), ("replace", 0)],
    ids=["write-header", "write-request", "write-response", "sync", "rename"],
)
def test_full_disk_in_a_put_raises_and_leaves_the_store_consistent(
    store: PlanStore,
    root: Path,
    monkeypatch: pytest.MonkeyPatch,
    code: int,
    function: str,
    failing_call: int,
) -> None:
    earlier = [plan_id(n) for n in range(3)]
    for pid in earlier:
        put_plan(store, pid)
    # the running total is invalidated by a failed rename (rebuilt by the next put)
    skip = {".lock"} | ({USAGE_NAME} if function == "replace" else set())
    before = {p: p.read_bytes() for p in all_files(root) if p.name not in skip}
    new = plan_id("new")
    (root / new[:2]).mkdir(exist_ok=True)  # so the failing call is the one the id names
    with monkeypatch.context() as m:
        failing_at(m, function, failing_call, code)
        with pytest.raises(StoreFullError, match=new) as exc:
            store.put(new, request_of(new), response_of(new))
    assert isinstance(exc.value.__cause__, OSError) and exc.value.__cause__.errno == code
    assert temp_files(root) == set()
    assert {p: p.read_bytes() for p in all_files(root) if p.name not in skip} == before
    assert store.get_response(new) is None
    assert store.health()[1] == "store_full"
    for pid in earlier:
        assert store.get_response(pid) == response_of(pid)
        assert store.get_artefact(pid, LOG) == log_of(pid)
    store.put(new, request_of(new), response_of(new))  # recovers once space is back
    assert store.get_request(new) == request_of(new)
    assert store.health() == (True, None, None)
    assert usage_total(root) == store.stats()["bytes"]


@pytest.mark.parametrize(
    ("function", "failing_call"),
    [
        ("write", 0),
        ("fdatasync", 0),
        ("write", 1),
        ("fdatasync", 1),
        ("replace", 0),
        ("replace", 1),
    ],
    ids=[
        "write-artefact",
        "sync-artefact",
        "write-manifest",
        "sync-manifest",
        "rename-artefact",
        "rename-manifest",
    ],
)
def test_full_disk_in_a_put_artefact_raises_and_leaves_the_store_consistent(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch, function: str, failing_call: int
) -> None:
    pid = plan_id("full-artefact")
    put_plan(store, pid)
    skip = {".lock", USAGE_NAME} if function == "replace" else {".lock"}
    before = {p: p.read_bytes() for p in all_files(root) if p.name not in skip}
    with monkeypatch.context() as m:
        failing_at(m, function, failing_call, errno.ENOSPC)
        with pytest.raises(StoreFullError, match=pid):
            store.put_artefact(pid, "figure.png", b"\x89PNG")
    assert temp_files(root) == set()
    after = {p: p.read_bytes() for p in all_files(root) if p.name not in skip}
    if (function, failing_call) == ("replace", 1):  # renamed, but not in the manifest
        assert after.pop(paths(root, pid)["figure.png"]) == b"\x89PNG"
    assert after == before
    assert store.get_artefact(pid, "figure.png") is None
    assert store.get_artefact(pid, LOG) == log_of(pid)
    assert store.put_artefact(pid, "figure.png", b"\x89PNG")
    assert store.get_artefact(pid, "figure.png") == b"\x89PNG"
    assert usage_total(root) == store.stats()["bytes"]


def test_other_os_errors_propagate_and_clean_up(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing(*args: Any) -> Any:
        raise OSError(errno.EIO, "I/O error")

    with monkeypatch.context() as m:
        m.setattr(os, "write", failing)
        with pytest.raises(OSError, match="I/O error") as exc:
            store.put(plan_id(28), b"{}", b"{}")
    assert not isinstance(exc.value, StoreFullError)
    assert temp_files(root) == set()


def test_health_reports_a_full_disk_until_a_put_succeeds(
    store: PlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert store.health() == (True, None, None)
    with monkeypatch.context() as m:
        failing_at(m, "fdatasync", 0, errno.ENOSPC)
        with pytest.raises(StoreFullError):
            store.put(plan_id("h"), b"{}", b"{}")
    ok, code, _ = store.health()
    assert (ok, code) == (False, "store_full")
    store.put(plan_id("h"), b"{}", b"{}")
    assert store.health() == (True, None, None)


# -- reading only what is asked for; verification remembered per file ------------------


def count_hashes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A one-item list counting full verifications (hash passes) of any part or artefact."""
    hashes = [0]
    real = service.store.verify.matches

    def matches(fd: int, expected: Any, *, keep: bool, offset: int = 0) -> Any:
        hashes[0] += 1
        return real(fd, expected, keep=keep, offset=offset)

    monkeypatch.setattr(service.store.verify, "matches", matches)
    return hashes


def plan_file_reads(monkeypatch: pytest.MonkeyPatch, root: Path) -> list[tuple[int, int]]:
    """(offset, length) of every pread of a plan file from now on."""
    reads: list[tuple[int, int]] = []
    real = os.pread

    def pread(fd: int, length: int, offset: int) -> bytes:
        if os.readlink(f"/proc/self/fd/{fd}").endswith(".plan"):
            reads.append((offset, length))
        return real(fd, length, offset)

    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc/self/fd to name read descriptors")
    monkeypatch.setattr(os, "pread", pread)
    return reads


def test_get_request_reads_the_header_and_the_request_not_the_response(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("request-only")
    request, response = request_of(pid, 1000), response_of(pid, 4 * 2**20)
    store.put(pid, request, response)
    assert store.put_artefact(pid, "figure.svg", b"<svg/>")
    reads = plan_file_reads(monkeypatch, root)
    hashes = count_hashes(monkeypatch)
    assert store.get_request(pid) == request
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    request_end = HEADER_BYTES + len(request)
    assert reads and all(offset + length <= request_end for offset, length in reads), reads
    assert sum(length for _, length in reads) <= 2 * HEADER_BYTES + len(request)
    assert hashes[0] == 2  # the request and the figure; the response is never hashed


def test_open_response_reads_ranges_and_verifies_each_file_once(
    store: PlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("ranges")
    response = log_of(pid, 3 * 2**20 + 7)
    store.put(pid, request_of(pid), response)
    settle()
    hashes = count_hashes(monkeypatch)
    for offset in [0, 1, 2**20 - 1, len(response) - 1, len(response), len(response) + 5] * 20:
        reader = store.open_response(pid)
        assert reader is not None
        with reader:
            assert reader.size == len(response)
            assert reader.read(offset, 2) == response[offset : offset + 2]
    assert hashes[0] == 1
    assert store.get_response(pid) == response  # whole reads use the remembered result too
    assert hashes[0] == 1
    assert store.open_response(plan_id("absent")) is None


def test_open_artefact_reads_ranges_and_verifies_each_file_once(
    store: PlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("log-ranges")
    log = log_of(pid, 3 * 2**20 + 7)
    put_plan(store, pid, log=len(log))
    settle()
    hashes = count_hashes(monkeypatch)
    for offset in [0, 1, 2**20 - 1, len(log) - 1, len(log), len(log) + 5] * 20:
        artefact = store.open_artefact(pid, LOG)
        assert artefact is not None
        with artefact:
            assert artefact.size == len(log)
            assert artefact.read(offset, 2) == log[offset : offset + 2]
    assert hashes[0] == 1
    assert store.get_artefact(pid, LOG) == log
    assert hashes[0] == 1
    store.put(plan_id("nolog"), b"{}", b"{}")
    assert store.open_artefact(plan_id("nolog"), LOG) is None


def test_a_response_streamed_while_others_read_the_plan_is_not_disturbed(
    store: PlanStore, root: Path
) -> None:
    """Reads refresh the plan's recency without touching its plan file, so a reader in
    the middle of a stream sees the file exactly as it verified it."""
    pid = plan_id("stream")
    response = log_of(pid, 2**20)
    store.put(pid, request_of(pid), response)
    reader = store.open_response(pid)
    assert reader is not None
    chunks = []
    with reader:
        for offset in range(0, len(response), 2**18):
            chunks.append(reader.read(offset, 2**18))
            other = PlanStore(root, max_bytes=BIG)  # another worker reads the plan
            assert other.get_request(pid) == request_of(pid)
            assert other.get_response(pid) == response
    assert b"".join(chunks) == response


def settle() -> None:
    """Wait until files written now are past the store's racy window."""
    time.sleep(RACY_WINDOW_S + 0.05)


def flip_in_place(path: Path, at: int, *, keep_times: bool) -> os.stat_result:
    """Flip the byte at ``at`` of ``path`` through its open file (same inode and size);
    with ``keep_times`` set its atime and mtime back. The stat from before."""
    before = os.stat(path)
    with open(path, "r+b") as f:
        f.seek(at)
        byte = f.read(1)
        f.seek(at)
        f.write(bytes([byte[0] ^ 0xFF]))
    if keep_times:
        os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))
    return before


def damage_point(root: Path, pid: str, what: str) -> tuple[Path, int]:
    """The file and the offset of a byte in the middle of ``what`` (a part or the log)."""
    if what == LOG:
        path = paths(root, pid)[LOG]
        return path, path.stat().st_size // 2
    start, size = part_range(root, pid, what)
    return paths(root, pid)["plan"], start + size // 2


def reader_of(store: PlanStore, what: str) -> Callable[[str], object]:
    """The whole read of ``what`` (a part or the log)."""
    if what == LOG:
        return lambda pid: store.get_artefact(pid, LOG)
    return store.get_request if what == "request" else store.get_response


def test_a_file_changed_just_before_its_verification_is_not_remembered(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("racy")
    put_plan(store, pid)
    hashes = count_hashes(monkeypatch)
    for _ in range(3):
        assert store.get_artefact(pid, LOG) == log_of(pid)
        assert store.get_response(pid) == response_of(pid)
    assert hashes[0] == 6  # written < RACY_WINDOW_S ago: its times may not change again
    for what in (LOG, "response"):
        flip_in_place(*damage_point(root, pid, what), keep_times=True)
        with pytest.raises(CorruptPlanError, match=pid):
            reader_of(store, what)(pid)


@pytest.mark.parametrize("keep_times", [False, True])
@pytest.mark.parametrize("what", ["request", "response", LOG])
def test_in_place_damage_after_a_remembered_verification_is_found(
    store: PlanStore, root: Path, what: str, keep_times: bool
) -> None:
    """Same inode and size, mtime set back with os.utime: the ctime still tells."""
    pid = plan_id(f"in-place-{what}-{keep_times}")
    put_plan(store, pid)
    settle()
    read = reader_of(store, what)
    assert read(pid) is not None  # verified and remembered
    path, at = damage_point(root, pid, what)
    before = flip_in_place(path, at, keep_times=keep_times)
    after = os.stat(path)
    assert (after.st_ino, after.st_size) == (before.st_ino, before.st_size)
    if keep_times:
        assert after.st_mtime_ns == before.st_mtime_ns
    with pytest.raises(CorruptPlanError, match=pid):
        read(pid)
    if what != "request":
        with pytest.raises(CorruptPlanError, match=pid):
            if what == LOG:
                store.open_artefact(pid, LOG)
            else:
                store.open_response(pid)


@pytest.mark.parametrize("what", ["response", LOG])
def test_damage_between_open_and_read_is_not_served(
    store: PlanStore, root: Path, what: str
) -> None:
    pid = plan_id(f"open-then-damage-{what}")
    put_plan(store, pid, size=4096, log=4096)
    settle()

    def open_() -> Any:
        return store.open_artefact(pid, LOG) if what == LOG else store.open_response(pid)

    open_().close()  # verified and remembered
    reader = open_()
    assert reader is not None
    with reader:
        assert reader.read(0, 10)
        flip_in_place(*damage_point(root, pid, what), keep_times=True)
        with pytest.raises(CorruptPlanError, match=pid):
            reader.read(0, 10)
    with pytest.raises(CorruptPlanError, match=pid):
        open_()


def test_a_replaced_file_is_verified_again(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("replaced")
    put_plan(store, pid)
    settle()
    hashes = count_hashes(monkeypatch)
    store.get_response(pid)
    store.get_response(pid)
    assert hashes[0] == 1
    store.put(pid, request_of(pid), response_of(pid))  # a new inode, same bytes
    assert store.get_response(pid) == response_of(pid)
    assert hashes[0] == 2


def test_remembered_verifications_expire_and_are_bounded(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(service.store.files, "VERIFIED_ENTRIES", 2)
    store = PlanStore(root, max_bytes=BIG)
    ids = [plan_id(f"lru-{i}") for i in range(3)]
    for pid in ids:
        put_plan(store, pid)
    settle()
    hashes = count_hashes(monkeypatch)
    for pid in ids:
        store.get_artefact(pid, LOG)
    assert hashes[0] == 3
    store.get_artefact(ids[2], LOG)
    store.get_artefact(ids[1], LOG)
    assert hashes[0] == 3  # the two most recent are remembered
    store.get_artefact(ids[0], LOG)
    assert hashes[0] == 4  # the least recent was dropped
    monkeypatch.setattr(service.store.verify, "VERIFIED_TTL_S", 0.0)
    time.sleep(0.01)
    store.get_artefact(ids[0], LOG)
    assert hashes[0] == 5


@pytest.mark.parametrize("what", ["response", LOG])
def test_reads_are_clipped_and_checked(store: PlanStore, what: str) -> None:
    pid = plan_id(f"clip-{what}")
    store.put(pid, b"{}", b"0123456789")
    assert store.put_artefact(pid, LOG, b"0123456789")
    reader = store.open_artefact(pid, LOG) if what == LOG else store.open_response(pid)
    assert reader is not None
    with reader:
        assert reader.read() == b"0123456789"
        assert reader.read(8) == b"89"
        assert reader.read(3, 4) == b"3456"
        assert reader.read(9, 10**19) == b"9"
        assert reader.read(10**19, 1) == b""
        with pytest.raises(ValueError):
            reader.read(-1, 1)
    reader.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        reader.read(0, 1)


# -- named artefacts (log, figures) ----------------------------------------------------

FIGURE = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4
"""Stand-in bytes of a rendered figure."""


def test_artefact_round_trip_and_manifest(store: PlanStore, root: Path) -> None:
    pid = plan_id("fig")
    put_plan(store, pid)
    assert store.get_artefact(pid, "figure.png") is None
    assert store.put_artefact(pid, "figure.png", FIGURE) is True
    assert store.put_artefact(pid, "figure.svg", b"<svg/>") is True
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    manifest = json.loads(paths(root, pid)["manifest"].read_bytes())
    assert manifest["format"] == 2 and manifest["plan_id"] == pid
    assert set(manifest["artefacts"]) == {LOG, "figure.png", "figure.svg"}
    assert manifest["artefacts"]["figure.png"] == {
        "sha256": hashlib.sha256(FIGURE).hexdigest(),
        "size": len(FIGURE),
    }
    assert store.get_response(pid) == response_of(pid)  # the rest is untouched
    assert store.get_artefact(pid, LOG) == log_of(pid)
    assert not temp_files(root)
    # replacing an artefact keeps the other ones
    assert store.put_artefact(pid, "figure.png", FIGURE[::-1]) is True
    assert store.get_artefact(pid, "figure.png") == FIGURE[::-1]
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    assert store.get_artefact(pid, LOG) == log_of(pid)


def test_a_plan_without_artefacts_has_no_manifest(store: PlanStore, root: Path) -> None:
    pid = plan_id("plain")
    store.put(pid, b"{}", b"{}")
    assert not paths(root, pid)["manifest"].exists()


def test_artefact_of_unknown_plan_is_not_stored(store: PlanStore, root: Path) -> None:
    pid = plan_id("nobody")
    assert store.put_artefact(pid, "figure.png", FIGURE) is False
    assert store.get_artefact(pid, "figure.png") is None
    assert not root.exists()
    store.put(plan_id("somebody"), b"{}", b"{}")
    assert store.put_artefact(pid, LOG, FIGURE) is False
    assert not (root / pid[:2]).exists() or not any((root / pid[:2]).iterdir())


@pytest.mark.parametrize(
    "name",
    ["figure.jpg", "../x", "json", "manifest.json", "artefacts.json", "plan", "used", "log", ""],
)
def test_unknown_artefact_names_are_refused(store: PlanStore, name: str) -> None:
    pid = plan_id("names")
    store.put(pid, b"{}", b"{}")
    with pytest.raises(ValueError, match="artefact name"):
        store.put_artefact(pid, name, b"x")
    with pytest.raises(ValueError, match="artefact name"):
        store.get_artefact(pid, name)
    with pytest.raises(ValueError, match="artefact name"):
        store.open_artefact(pid, name)


def test_artefact_of_malformed_id_is_refused(store: PlanStore) -> None:
    with pytest.raises(InvalidPlanIdError):
        store.put_artefact("../etc", "figure.png", b"x")
    with pytest.raises(InvalidPlanIdError):
        store.get_artefact("ABC", "figure.png")


@pytest.mark.parametrize("damage", ["flip", "truncate", "delete"])
def test_damaged_artefact_is_never_served(store: PlanStore, root: Path, damage: str) -> None:
    pid = plan_id("bad-fig")
    put_plan(store, pid)
    store.put_artefact(pid, "figure.png", FIGURE)
    path = paths(root, pid)["figure.png"]
    if damage == "flip":
        data = bytearray(path.read_bytes())
        data[100] ^= 0x10
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:-1])
    else:
        path.unlink()
    with pytest.raises(CorruptPlanError, match=pid):
        PlanStore(root, max_bytes=BIG).get_artefact(pid, "figure.png")
    assert store.get_response(pid) == response_of(pid)
    assert store.get_artefact(pid, LOG) == log_of(pid)
    # rendering it again repairs it
    assert store.put_artefact(pid, "figure.png", FIGURE)
    assert store.get_artefact(pid, "figure.png") == FIGURE


def test_artefacts_are_counted_and_deleted_with_the_plan(store: PlanStore, root: Path) -> None:
    pid = plan_id("count")
    put_plan(store, pid)
    store.put_artefact(pid, "figure.png", FIGURE)
    store.put_artefact(pid, "figure.svg", b"<svg/>")
    on_disk = sum(p.stat().st_size for p in all_files(root) if p.parent != root)
    assert store.stats() == {"plans": 1, "bytes": on_disk}
    assert usage_total(root) == on_disk  # the running total, without a scan
    assert store.delete(pid) is True
    assert not any(p.exists() for p in paths(root, pid).values())
    assert store.stats() == {"plans": 0, "bytes": 0}
    assert usage_total(root) == 0


def test_re_put_keeps_the_artefacts(store: PlanStore, root: Path) -> None:
    """The same id carries the same bytes, so what was rendered from it still holds."""
    pid = plan_id("re-put")
    put_plan(store, pid)
    store.put_artefact(pid, "figure.png", FIGURE)
    store.put(pid, request_of(pid), response_of(pid))
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.get_artefact(pid, LOG) == log_of(pid)
    assert usage_total(root) == store.stats()["bytes"]


def test_artefacts_count_against_the_bound_and_are_evicted_with_their_plan(
    tmp_path: Path, root: Path
) -> None:
    a, b, c = plan_id("ea"), plan_id("eb"), plan_id("ec")
    one = plan_bytes(tmp_path, a)
    s = PlanStore(root, max_bytes=3 * one + len(FIGURE) // 2)
    for pid, age in ((a, 300), (b, 200)):
        put_plan(s, pid)
        age_plan(root, pid, age)
    put_plan(s, c)
    assert s.stats()["plans"] == 3
    # The figure takes the store over the bound: the least recently used plan goes.
    assert s.put_artefact(c, "figure.png", FIGURE)
    assert s.get_response(a) is None
    assert s.get_response(b) == response_of(b)
    assert s.get_artefact(c, "figure.png") == FIGURE
    assert s.stats()["bytes"] <= s.max_bytes
    # Over the bound again: c, the only other plan, goes, and its artefacts with it.
    assert s.put_artefact(b, "figure.svg", FIGURE)
    assert s.get_response(c) is None
    assert not any(p.exists() for p in paths(root, c).values())
    assert s.get_artefact(b, "figure.svg") == FIGURE
    assert s.stats()["bytes"] <= s.max_bytes
    assert usage_total(root) == s.stats()["bytes"]


def test_put_artefact_refreshes_recency(store: PlanStore, root: Path) -> None:
    pid = plan_id("recent-fig")
    store.put(pid, b"{}", b"{}")
    age_plan(root, pid, 1000)
    store.put_artefact(pid, "figure.svg", b"<svg/>")
    assert time.time() - last_use(root, pid) < 60


def test_put_artefact_commits_manifest_last(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("order")
    put_plan(store, pid)
    replaced: list[str] = []
    real = os.replace

    def replace(src: Any, dst: Any) -> None:
        replaced.append(Path(dst).name)
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    store.put_artefact(pid, "figure.png", FIGURE)
    assert replaced == [f"{pid}.figure.png", f"{pid}.artefacts.json"]


def test_a_killed_put_artefact_leaves_an_unreferenced_file_that_is_harmless(
    store: PlanStore, root: Path
) -> None:
    pid = plan_id("killed")
    store.put(pid, b"{}", b"{}")
    paths(root, pid)["figure.png"].write_bytes(b"half a figure")  # renamed, manifest not yet
    assert store.get_artefact(pid, "figure.png") is None  # not in the manifest
    fresh = PlanStore(root, max_bytes=BIG)
    assert fresh.put_artefact(pid, "figure.png", FIGURE)
    assert fresh.get_artefact(pid, "figure.png") == FIGURE
    assert usage_total(root) == fresh.stats()["bytes"]
