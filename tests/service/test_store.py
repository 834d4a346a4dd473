"""The plan store: atomic commits, verification, id checks, LRU bound, concurrency, ENOSPC."""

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
import service.store.sync
import service.store.verify
from service.store import (
    CorruptPlanError,
    InvalidPlanIdError,
    PlanStore,
    StoreError,
    StoreFullError,
    is_plan_id,
)
from service.store.files import RECONCILE_PUTS, STALE_TEMP_AGE_S
from service.store.usage import USAGE_NAME
from service.store.verify import RACY_WINDOW_S

BIG = 10**9
"""A bound no test reaches."""


def plan_id(n: int | str) -> str:
    """A well-formed id derived from ``n``."""
    return hashlib.sha256(str(n).encode()).hexdigest()


def response_of(pid: str, size: int = 64) -> bytes:
    """Deterministic response bytes for ``pid``, as two workers computing it would produce."""
    return json.dumps({"plan_id": pid, "pad": "x" * size}).encode()


def log_of(pid: str, size: int = 256) -> bytes:
    """Deterministic binary log bytes for ``pid``."""
    seed = hashlib.sha256(pid.encode()).digest()
    return (seed * (size // len(seed) + 1))[:size]


def paths(root: Path, pid: str) -> dict[str, Path]:
    """The documented layout of one plan's files."""
    shard = root / pid[:2]
    return {
        "json": shard / f"{pid}.json",
        "mcap": shard / f"{pid}.mcap",
        "manifest": shard / f"{pid}.manifest.json",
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
    real = PlanStore._scan

    def scan(self: PlanStore, *, remove_stale_temps: bool) -> Any:
        scans[0] += 1
        return real(self, remove_stale_temps=remove_stale_temps)

    monkeypatch.setattr(PlanStore, "_scan", scan)
    return scans


def set_age(path: Path, seconds_ago: float) -> None:
    """Backdate a file's mtime."""
    t = time.time() - seconds_ago
    os.utime(path, (t, t))


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tmp_path / "store"


@pytest.fixture
def store(root: Path) -> PlanStore:
    return PlanStore(root, max_bytes=BIG)


# -- round trip ------------------------------------------------------------------------


def test_round_trip_with_log(store: PlanStore, root: Path) -> None:
    pid = plan_id(1)
    log = bytes(range(256)) * 10
    store.put(pid, b'{"ok": true}', log)
    assert store.get_response(pid) == b'{"ok": true}'
    assert store.get_log(pid) == log
    assert store.has_log(pid)
    assert store.log_size(pid) == len(log)
    assert {p.name for p in all_files(root / pid[:2])} == {
        f"{pid}.json",
        f"{pid}.mcap",
        f"{pid}.manifest.json",
    }
    manifest = json.loads(paths(root, pid)["manifest"].read_bytes())
    assert manifest["response"] == {
        "sha256": hashlib.sha256(b'{"ok": true}').hexdigest(),
        "size": 12,
    }
    assert manifest["log"] == {"sha256": hashlib.sha256(log).hexdigest(), "size": len(log)}


def test_plan_without_log(store: PlanStore, root: Path) -> None:
    pid = plan_id(2)
    store.put(pid, b"{}", None)
    assert store.get_response(pid) == b"{}"
    assert store.get_log(pid) is None
    assert not store.has_log(pid)
    assert store.log_size(pid) is None
    assert not paths(root, pid)["mcap"].exists()
    assert json.loads(paths(root, pid)["manifest"].read_bytes())["log"] is None


def test_empty_log_is_a_log(store: PlanStore) -> None:
    pid = plan_id(3)
    store.put(pid, b"{}", b"")
    assert store.get_log(pid) == b""
    assert store.has_log(pid)
    assert store.log_size(pid) == 0


def test_re_put_without_log_drops_the_old_log(store: PlanStore, root: Path) -> None:
    pid = plan_id(4)
    store.put(pid, b"{}", b"log")
    store.put(pid, b"{}", None)
    assert store.get_log(pid) is None
    assert not paths(root, pid)["mcap"].exists()


@settings(max_examples=40, deadline=None)
@given(response=st.binary(max_size=4096), log=st.none() | st.binary(max_size=4096))
def test_round_trip_any_bytes(response: bytes, log: bytes | None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        s = PlanStore(Path(tmp), max_bytes=BIG)
        pid = plan_id(response.hex())
        s.put(pid, response, log)
        assert s.get_response(pid) == response
        assert s.get_log(pid) == log
        assert s.log_size(pid) == (None if log is None else len(log))


def test_unknown_id_is_none_and_reading_creates_nothing(store: PlanStore, root: Path) -> None:
    pid = plan_id("unknown")
    assert store.get_response(pid) is None
    assert store.get_log(pid) is None
    assert not store.has_log(pid)
    assert store.log_size(pid) is None
    assert not store.delete(pid)
    assert store.stats() == {"plans": 0, "bytes": 0}
    assert not root.exists()
    store.put(plan_id("other"), b"{}", None)
    assert store.get_response(pid) is None


def test_put_syncs_the_files_then_renames_manifest_last_then_fsyncs_the_directory_once(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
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

    pid = plan_id(5)
    (root / pid[:2]).mkdir(parents=True)
    monkeypatch.setattr(os, "fdatasync", fdatasync)
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    store.put(pid, b"{}", b"log")
    monkeypatch.undo()

    final = {k: os.path.realpath(p) for k, p in paths(root, pid).items()}
    shard = os.path.realpath(root / pid[:2])
    replaces = [e for e in events if e[0] == "replace"]
    assert [e[2] for e in replaces] == [final["json"], final["mcap"], final["manifest"]]
    assert all(Path(e[1]).name.startswith(".") for e in replaces)
    # Every temp's data is on disk before the first rename; then one directory fsync.
    first = events.index(replaces[0])
    assert sorted(events[:first]) == sorted(("fdatasync", e[1]) for e in replaces)
    assert events[first : first + 3] == replaces
    assert events[first + 3 :] == [("fsync", shard)]
    assert store.get_log(pid) == b"log"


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
        lambda s, i: s.put(i, b"{}", b"log"),
        lambda s, i: s.get_response(i),
        lambda s, i: s.get_log(i),
        lambda s, i: s.has_log(i),
        lambda s, i: s.log_size(i),
        lambda s, i: s.delete(i),
    ],
    ids=["put", "get_response", "get_log", "has_log", "log_size", "delete"],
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
    store.put(plan_id(6), b"{}", None)
    outside = store.root.parent
    before = all_files(outside)
    with pytest.raises(InvalidPlanIdError):
        store.put(bad_id, b"{}", b"log")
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


@pytest.mark.parametrize("artefact", ["json", "mcap"])
@pytest.mark.parametrize("damage", ["flip", "truncate", "extend", "delete"])
def test_damaged_artefact_is_corrupt(
    store: PlanStore, root: Path, artefact: str, damage: str
) -> None:
    pid = plan_id(9)
    store.put(pid, response_of(pid), log_of(pid))
    path = paths(root, pid)[artefact]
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
    read = store.get_response if artefact == "json" else store.get_log
    other = store.get_log if artefact == "json" else store.get_response
    with pytest.raises(CorruptPlanError, match=pid) as exc:
        read(pid)
    assert exc.value.plan_id == pid
    assert other(pid) is not None  # the intact artefact still verifies


def test_missing_manifest_means_uncommitted(store: PlanStore, root: Path) -> None:
    pid = plan_id(10)
    store.put(pid, b"{}", b"log")
    paths(root, pid)["manifest"].unlink()
    assert store.get_response(pid) is None
    assert store.get_log(pid) is None
    assert not store.has_log(pid)
    assert store.stats()["plans"] == 0


@pytest.mark.parametrize(
    "manifest",
    [
        b"",
        b"{not json",
        b"\xff\xfe",
        b"[]",
        b'{"format": 1}',
        b'{"format": 99, "plan_id": "%s", "response": {"sha256": "%s", "size": 2}, "log": null}',
        b'{"format": 1, "plan_id": "%s", "response": {"sha256": "%s", "size": -1}, "log": null}',
        b'{"format": 1, "plan_id": "%s", "response": {"sha256": "%s", "size": 2}, "log": 7}',
        b'{"format": 1, "plan_id": "%s", "response": {"sha256": "%s", "size": true}, "log": null}',
    ],
)
def test_invalid_manifest_means_uncommitted(store: PlanStore, root: Path, manifest: bytes) -> None:
    pid = plan_id(11)
    store.put(pid, b"{}", None)
    if b"%s" in manifest:
        manifest = manifest % (pid.encode(), hashlib.sha256(b"{}").hexdigest().encode())
    paths(root, pid)["manifest"].write_bytes(manifest)
    assert store.get_response(pid) is None


def test_manifest_of_another_id_is_not_a_commit(store: PlanStore, root: Path) -> None:
    a, b = plan_id(12), plan_id(13)
    store.put(a, b"{}", None)
    paths(root, b)["json"].parent.mkdir(parents=True, exist_ok=True)
    paths(root, b)["json"].write_bytes(b"{}")
    paths(root, b)["manifest"].write_bytes(paths(root, a)["manifest"].read_bytes())
    assert store.get_response(b) is None


def test_stray_temp_files_are_invisible_and_stale_ones_are_cleaned(
    store: PlanStore, root: Path
) -> None:
    pid = plan_id(14)
    shard = root / pid[:2]
    shard.mkdir(parents=True)
    stale = shard / f".{pid}.json.abc123.tmp"
    fresh = shard / f".{pid}.manifest.def456.tmp"
    stale.write_bytes(response_of(pid))
    fresh.write_bytes(b"{}")
    set_age(stale, STALE_TEMP_AGE_S + 60)
    assert store.get_response(pid) is None
    assert store.stats() == {"plans": 0, "bytes": 0}

    store.put(plan_id(15), b"{}", None)  # a store's first put rebuilds its total by a scan
    assert not stale.exists()
    assert fresh.exists(), "a temp file of a live writer must survive the scan"
    assert store.get_response(pid) is None


def test_delete_removes_the_plan(store: PlanStore, root: Path) -> None:
    pid, other = plan_id(16), plan_id(17)
    store.put(pid, b"{}", b"log")
    store.put(other, b"{}", b"log")
    assert store.delete(pid)
    assert store.get_response(pid) is None
    assert not any(p.exists() for p in paths(root, pid).values())
    assert not store.delete(pid)
    assert store.get_log(other) == b"log"


def test_delete_on_missing_root_creates_nothing(tmp_path: Path) -> None:
    s = PlanStore(tmp_path / "store", max_bytes=BIG)
    assert not s.delete(plan_id(18))
    assert list(tmp_path.iterdir()) == []


# -- size bound ------------------------------------------------------------------------


def plan_bytes(tmp_path: Path, pid: str) -> int:
    """What one plan made by response_of/log_of counts against the bound."""
    probe = PlanStore(tmp_path / "probe", max_bytes=BIG)
    probe.put(pid, response_of(pid), log_of(pid))
    return probe.stats()["bytes"]


def test_stats_count_plans_and_bytes(store: PlanStore, root: Path) -> None:
    pids = [plan_id(n) for n in range(3)]
    for pid in pids:
        store.put(pid, response_of(pid), log_of(pid))
    expected = sum(p.stat().st_size for pid in pids for p in paths(root, pid).values())
    assert store.stats() == {"plans": 3, "bytes": expected}


def test_reading_refreshes_recency(store: PlanStore, root: Path) -> None:
    pid = plan_id(19)
    store.put(pid, b"{}", b"log")
    manifest = paths(root, pid)["manifest"]
    for read in (store.get_response, store.get_log):
        set_age(manifest, 1000)
        read(pid)
        assert time.time() - manifest.stat().st_mtime < 60


@pytest.mark.parametrize("touched", [0, 1])
def test_eviction_is_least_recently_used(tmp_path: Path, root: Path, touched: int) -> None:
    a, b, c = plan_id("a"), plan_id("b"), plan_id("c")
    s = PlanStore(root, max_bytes=2 * plan_bytes(tmp_path, a) + 10)
    s.put(a, response_of(a), log_of(a))
    s.put(b, response_of(b), log_of(b))
    set_age(paths(root, a)["manifest"], 200)
    set_age(paths(root, b)["manifest"], 100)
    read = [a, b][touched]
    assert s.get_response(read) is not None  # now the most recently used
    s.put(c, response_of(c), log_of(c))
    evicted = [b, a][touched]
    assert s.get_response(evicted) is None
    assert not any(p.exists() for p in paths(root, evicted).values())
    assert s.get_response(read) == response_of(read)
    assert s.get_log(c) == log_of(c)
    assert s.stats()["bytes"] <= s.max_bytes


def test_total_stays_under_the_bound(tmp_path: Path, root: Path) -> None:
    limit = 5 * plan_bytes(tmp_path, plan_id(0))
    s = PlanStore(root, max_bytes=limit)
    for n in range(40):
        pid = plan_id(n)
        s.put(pid, response_of(pid, size=n * 7 % 200), log_of(pid, size=n * 31 % 500))
        stats = s.stats()
        assert stats["bytes"] <= limit
        assert s.get_response(pid) == response_of(pid, size=n * 7 % 200)  # never the new one
    assert 2 <= stats["plans"] <= 40


def test_plan_larger_than_the_bound_is_kept_and_evicts_the_rest(root: Path) -> None:
    s = PlanStore(root, max_bytes=2000)
    small, huge = plan_id("small"), plan_id("huge")
    s.put(small, b"{}", b"log")
    s.put(huge, b"{}", b"\0" * 5000)
    assert s.get_log(huge) == b"\0" * 5000
    assert s.get_response(small) is None
    assert s.stats()["plans"] == 1


def test_orphaned_artefacts_are_removed_by_eviction(tmp_path: Path, root: Path) -> None:
    pid, orphan = plan_id(20), plan_id(21)
    s = PlanStore(root, max_bytes=plan_bytes(tmp_path, pid) + 10)
    s.put(orphan, response_of(orphan), log_of(orphan))
    paths(root, orphan)["manifest"].unlink()  # as if its put was killed before committing
    s.put(pid, response_of(pid), log_of(pid))
    assert not paths(root, orphan)["json"].exists()
    assert not paths(root, orphan)["mcap"].exists()
    assert s.get_response(pid) == response_of(pid)


# -- running total ---------------------------------------------------------------------


def test_puts_after_the_first_do_not_scan_the_store(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scans = count_scans(monkeypatch)
    store.put(plan_id(30), b"{}", b"log")
    assert scans == [1]  # the first put of a store object rebuilds the total
    for n in range(31, 60):
        store.put(plan_id(n), response_of(plan_id(n)), log_of(plan_id(n)) if n % 3 else None)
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
        s.put(pid, response_of(pid), log_of(pid))
        assert s.stats()["bytes"] == usage_total(root) <= s.max_bytes
    assert s.stats()["plans"] == plans_at_bound
    # stats() scans too: 2 per put are the test's own; the store's are one per put
    # of a whole store's worth of plans (candidates from one scan last that long).
    assert scans[0] - puts <= 2 + puts // (plans_at_bound - 1)


@settings(max_examples=30, deadline=None)
@given(
    ops=st.lists(
        st.tuples(
            st.sampled_from(["put", "put_without_log", "delete", "read", "new_store"]),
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
                s.put(pid, response_of(pid, size=size), log_of(pid, size=size))
            elif op == "put_without_log":
                s.put(pid, response_of(pid, size=size), None)
            elif op == "delete":
                s.delete(pid)
            elif op == "read":
                s.get_response(pid)
            else:
                s = PlanStore(root, max_bytes=2500)
            running = usage_total(root) if (root / USAGE_NAME).exists() else None
            stats = s.stats()
            if op.startswith("put"):
                assert running is not None
                assert stats["bytes"] <= s.max_bytes or stats["plans"] == 1
            if running is not None:  # a delete before any put leaves no total
                assert running == stats["bytes"]


@pytest.mark.parametrize("damage", ["missing", "empty", "garbage", "flipped digit", "too low"])
def test_a_damaged_or_wrong_usage_file_is_rebuilt_by_a_scan(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch, damage: str
) -> None:
    store.put(plan_id(0), response_of(plan_id(0)), log_of(plan_id(0)))
    usage = root / USAGE_NAME
    stale = usage.read_bytes()
    for n in range(1, 3):
        store.put(plan_id(n), response_of(plan_id(n)), log_of(plan_id(n)))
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
    store.put(plan_id(9), b"{}", None)
    assert scans == [1]
    assert usage_total(root) == store.stats()["bytes"]


def test_the_total_is_rebuilt_every_reconcile_puts(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("service.store.files.RECONCILE_PUTS", 4)
    scans = count_scans(monkeypatch)
    for n in range(13):
        store.put(plan_id(n), b"{}", None)
    assert scans == [4]  # puts 1, 5, 9 and 13: one in every 4
    assert RECONCILE_PUTS >= 1000  # the real period: rare next to the puts


def test_files_removed_behind_the_stores_back_are_found_by_the_next_store(
    root: Path,
) -> None:
    s = PlanStore(root, max_bytes=BIG)
    for n in range(4):
        s.put(plan_id(n), response_of(plan_id(n)), log_of(plan_id(n)))
    for p in paths(root, plan_id(0)).values():
        p.unlink()
    restarted = PlanStore(root, max_bytes=BIG)  # a restarted worker
    restarted.put(plan_id(5), b"{}", None)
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
    """Put this worker's plans, reading everyone's as it goes; how many reads were verified."""
    root, max_bytes, worker = args
    s = PlanStore(Path(root), max_bytes=max_bytes)
    everyone = sorted(all_ids())
    verified = 0
    for n, pid in enumerate(worker_ids(worker)):
        s.put(pid, response_of(pid, size=n * 13), log_of(pid, size=200 + n * 29))
        for other in everyone[n::PLANS_PER_WORKER]:
            response, log = s.get_response(other), s.get_log(other)
            if response is not None:
                assert json.loads(response)["plan_id"] == other
                verified += 1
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
            assert not paths(root, pid)["manifest"].exists()
            continue
        present += 1
        assert response == expected_response(pid)
        log = s.get_log(pid)
        assert log is not None and log == log_of(pid, size=len(log))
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


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT], ids=["ENOSPC", "EDQUOT"])
@pytest.mark.parametrize(
    ("function", "failing_call"),
    [
        ("write", 0),
        ("write", 1),
        ("write", 2),
        ("fdatasync", 0),
        ("fdatasync", 1),
        ("fdatasync", 2),
    ],
    ids=["write-json", "write-mcap", "write-manifest", "sync-json", "sync-mcap", "sync-manifest"],
)
def test_full_disk_raises_and_leaves_the_store_consistent(
    store: PlanStore,
    root: Path,
    monkeypatch: pytest.MonkeyPatch,
    code: int,
    function: str,
    failing_call: int,
) -> None:
    earlier = [plan_id(n) for n in range(3)]
    for pid in earlier:
        store.put(pid, response_of(pid), log_of(pid))
    before = {p: p.read_bytes() for p in all_files(root) if p.name != ".lock"}
    real = getattr(os, function)
    calls = iter(range(1000))

    def failing(*args: Any) -> Any:
        if next(calls) == failing_call:
            raise OSError(code, os.strerror(code))
        return real(*args)

    new = plan_id("new")
    (root / new[:2]).mkdir(exist_ok=True)  # so the failing call is the one the id names
    with monkeypatch.context() as m:
        m.setattr(os, function, failing)
        with pytest.raises(StoreFullError, match=new) as exc:
            store.put(new, response_of(new), log_of(new))
    assert isinstance(exc.value.__cause__, OSError) and exc.value.__cause__.errno == code
    assert temp_files(root) == set()
    assert {p: p.read_bytes() for p in all_files(root) if p.name != ".lock"} == before
    assert store.get_response(new) is None
    for pid in earlier:
        assert store.get_response(pid) == response_of(pid)
        assert store.get_log(pid) == log_of(pid)
    store.put(new, response_of(new), log_of(new))  # recovers once space is back
    assert store.get_log(new) == log_of(new)


def test_other_os_errors_propagate_and_clean_up(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing(*args: Any) -> Any:
        raise OSError(errno.EIO, "I/O error")

    with monkeypatch.context() as m:
        m.setattr(os, "write", failing)
        with pytest.raises(OSError, match="I/O error") as exc:
            store.put(plan_id(22), b"{}", b"log")
    assert not isinstance(exc.value, StoreFullError)
    assert temp_files(root) == set()


# -- verification remembered per file --------------------------------------------------


def count_hashes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A one-item list counting full verifications (hash passes) of any artefact."""
    hashes = [0]
    real = service.store.files.matches

    def matches(fd: int, expected: Any, *, keep: bool) -> Any:
        hashes[0] += 1
        return real(fd, expected, keep=keep)

    monkeypatch.setattr(service.store.files, "matches", matches)
    return hashes


def settle() -> None:
    """Wait until files written now are past the store's racy window."""
    time.sleep(RACY_WINDOW_S + 0.05)


def flip_in_place(path: Path, *, keep_times: bool) -> os.stat_result:
    """Flip one byte of ``path`` through its open file (same inode and size); with
    ``keep_times`` set its atime and mtime back. The stat from before."""
    before = os.stat(path)
    with open(path, "r+b") as f:
        f.seek(before.st_size // 2)
        byte = f.read(1)
        f.seek(before.st_size // 2)
        f.write(bytes([byte[0] ^ 0xFF]))
    if keep_times:
        os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))
    return before


def test_open_log_reads_ranges_and_verifies_each_file_once(
    store: PlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("ranges")
    log = log_of(pid, 3 * 2**20 + 7)
    store.put(pid, response_of(pid), log)
    settle()
    hashes = count_hashes(monkeypatch)
    for offset in [0, 1, 2**20 - 1, len(log) - 1, len(log), len(log) + 5] * 20:
        artefact = store.open_log(pid)
        assert artefact is not None
        with artefact:
            assert artefact.size == len(log)
            assert artefact.read(offset, 2) == log[offset : offset + 2]
    assert hashes[0] == 1
    assert store.get_log(pid) == log  # whole reads use the remembered result too
    assert hashes[0] == 1
    assert store.open_log(plan_id("absent")) is None
    store.put(plan_id("nolog"), b"{}", None)
    assert store.open_log(plan_id("nolog")) is None


def test_a_file_changed_just_before_its_verification_is_not_remembered(
    store: PlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("racy")
    store.put(pid, response_of(pid), log_of(pid))
    hashes = count_hashes(monkeypatch)
    for _ in range(3):
        assert store.get_log(pid) == log_of(pid)
    assert hashes[0] == 3  # written < RACY_WINDOW_S ago: its times may not change again
    flip_in_place(paths(store.root, pid)["mcap"], keep_times=True)
    with pytest.raises(CorruptPlanError, match=pid):
        store.get_log(pid)


@pytest.mark.parametrize("keep_times", [False, True])
@pytest.mark.parametrize("artefact", ["json", "mcap"])
def test_in_place_damage_after_a_remembered_verification_is_found(
    store: PlanStore, root: Path, artefact: str, keep_times: bool
) -> None:
    """Same inode and size, mtime set back with os.utime: the ctime still tells."""
    pid = plan_id(f"in-place-{artefact}-{keep_times}")
    store.put(pid, response_of(pid), log_of(pid))
    settle()
    read = store.get_response if artefact == "json" else store.get_log
    assert read(pid) is not None  # verified and remembered
    path = paths(root, pid)[artefact]
    before = flip_in_place(path, keep_times=keep_times)
    after = os.stat(path)
    assert (after.st_ino, after.st_size) == (before.st_ino, before.st_size)
    if keep_times:
        assert after.st_mtime_ns == before.st_mtime_ns
    with pytest.raises(CorruptPlanError, match=pid):
        read(pid)
    if artefact == "mcap":
        with pytest.raises(CorruptPlanError, match=pid):
            store.open_log(pid)


def test_damage_between_open_and_read_is_not_served(store: PlanStore, root: Path) -> None:
    pid = plan_id("open-then-damage")
    store.put(pid, response_of(pid), log_of(pid, 4096))
    settle()
    store.get_log(pid)
    artefact = store.open_log(pid)
    assert artefact is not None
    with artefact:
        flip_in_place(paths(root, pid)["mcap"], keep_times=True)
        with pytest.raises(CorruptPlanError, match=pid):
            artefact.read(0, 10)
    with pytest.raises(CorruptPlanError, match=pid):
        store.open_log(pid)


def test_a_replaced_file_is_verified_again(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("replaced")
    store.put(pid, response_of(pid), log_of(pid))
    settle()
    hashes = count_hashes(monkeypatch)
    store.get_log(pid)
    store.get_log(pid)
    assert hashes[0] == 1
    store.put(pid, response_of(pid), log_of(pid))  # a new inode, same bytes
    assert store.get_log(pid) == log_of(pid)
    assert hashes[0] == 2


def test_remembered_verifications_expire_and_are_bounded(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(service.store.files, "VERIFIED_ENTRIES", 2)
    store = PlanStore(root, max_bytes=BIG)
    ids = [plan_id(f"lru-{i}") for i in range(3)]
    for pid in ids:
        store.put(pid, response_of(pid), log_of(pid))
    settle()
    hashes = count_hashes(monkeypatch)
    for pid in ids:
        store.get_log(pid)
    assert hashes[0] == 3
    store.get_log(ids[2])
    store.get_log(ids[1])
    assert hashes[0] == 3  # the two most recent are remembered
    store.get_log(ids[0])
    assert hashes[0] == 4  # the least recent was dropped
    monkeypatch.setattr(service.store.verify, "VERIFIED_TTL_S", 0.0)
    time.sleep(0.01)
    store.get_log(ids[0])
    assert hashes[0] == 5


def test_artefact_reads_are_clipped_and_checked(store: PlanStore) -> None:
    pid = plan_id("clip")
    store.put(pid, b"{}", b"0123456789")
    artefact = store.open_log(pid)
    assert artefact is not None
    with artefact:
        assert artefact.read() == b"0123456789"
        assert artefact.read(8) == b"89"
        assert artefact.read(3, 4) == b"3456"
        assert artefact.read(9, 10**19) == b"9"
        assert artefact.read(10**19, 1) == b""
        with pytest.raises(ValueError):
            artefact.read(-1, 1)
    artefact.close()  # idempotent


# -- named artefacts (figures) ---------------------------------------------------------

FIGURE = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4
"""Stand-in bytes of a rendered figure."""


def figure_path(root: Path, pid: str, name: str = "figure.png") -> Path:
    """Where a plan's named artefact is stored."""
    return root / pid[:2] / f"{pid}.{name}"


def test_artefact_round_trip_and_manifest(store: PlanStore, root: Path) -> None:
    pid = plan_id("fig")
    store.put(pid, response_of(pid), log_of(pid))
    assert store.get_artefact(pid, "figure.png") is None
    assert store.put_artefact(pid, "figure.png", FIGURE) is True
    assert store.put_artefact(pid, "figure.svg", b"<svg/>") is True
    assert store.get_artefact(pid, "figure.png") == FIGURE
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"
    manifest = json.loads(paths(root, pid)["manifest"].read_bytes())
    assert manifest["artefacts"]["figure.png"] == {
        "sha256": hashlib.sha256(FIGURE).hexdigest(),
        "size": len(FIGURE),
    }
    assert store.get_response(pid) == response_of(pid)  # the rest is untouched
    assert store.get_log(pid) == log_of(pid)
    assert not temp_files(root)
    # replacing an artefact keeps the other one
    assert store.put_artefact(pid, "figure.png", FIGURE[::-1]) is True
    assert store.get_artefact(pid, "figure.png") == FIGURE[::-1]
    assert store.get_artefact(pid, "figure.svg") == b"<svg/>"


def test_manifest_without_artefacts_is_unchanged(store: PlanStore, root: Path) -> None:
    pid = plan_id("plain")
    store.put(pid, b"{}", None)
    assert "artefacts" not in json.loads(paths(root, pid)["manifest"].read_bytes())


def test_artefact_of_unknown_plan_is_not_stored(store: PlanStore, root: Path) -> None:
    pid = plan_id("nobody")
    assert store.put_artefact(pid, "figure.png", FIGURE) is False
    assert store.get_artefact(pid, "figure.png") is None
    assert not all_files(root) - {root / ".lock", root / USAGE_NAME}


@pytest.mark.parametrize("name", ["figure.jpg", "../x", "json", "manifest.json", ""])
def test_unknown_artefact_names_are_refused(store: PlanStore, name: str) -> None:
    pid = plan_id("names")
    store.put(pid, b"{}", None)
    with pytest.raises(ValueError, match="artefact name"):
        store.put_artefact(pid, name, b"x")
    with pytest.raises(ValueError, match="artefact name"):
        store.get_artefact(pid, name)


def test_artefact_of_malformed_id_is_refused(store: PlanStore) -> None:
    with pytest.raises(InvalidPlanIdError):
        store.put_artefact("../etc", "figure.png", b"x")
    with pytest.raises(InvalidPlanIdError):
        store.get_artefact("ABC", "figure.png")


@pytest.mark.parametrize("damage", ["flip", "truncate", "delete"])
def test_damaged_artefact_is_never_served(store: PlanStore, root: Path, damage: str) -> None:
    pid = plan_id("bad-fig")
    store.put(pid, response_of(pid), log_of(pid))
    store.put_artefact(pid, "figure.png", FIGURE)
    path = figure_path(root, pid)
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
    assert store.get_log(pid) == log_of(pid)
    # rendering it again repairs it
    assert store.put_artefact(pid, "figure.png", FIGURE)
    assert store.get_artefact(pid, "figure.png") == FIGURE


def test_artefacts_are_counted_and_deleted_with_the_plan(store: PlanStore, root: Path) -> None:
    pid = plan_id("count")
    store.put(pid, response_of(pid), log_of(pid))
    store.put_artefact(pid, "figure.png", FIGURE)
    store.put_artefact(pid, "figure.svg", b"<svg/>")
    on_disk = sum(p.stat().st_size for p in all_files(root) if p.parent != root)
    assert store.stats() == {"plans": 1, "bytes": on_disk}
    assert usage_total(root) == on_disk  # the running total, without a scan
    assert store.delete(pid) is True
    assert not figure_path(root, pid).exists()
    assert not figure_path(root, pid, "figure.svg").exists()
    assert store.stats() == {"plans": 0, "bytes": 0}
    assert usage_total(root) == 0


def test_re_put_drops_the_artefacts(store: PlanStore, root: Path) -> None:
    pid = plan_id("re-put")
    store.put(pid, response_of(pid), log_of(pid))
    store.put_artefact(pid, "figure.png", FIGURE)
    store.put(pid, response_of(pid), log_of(pid))
    assert store.get_artefact(pid, "figure.png") is None
    assert not figure_path(root, pid).exists()
    assert usage_total(root) == store.stats()["bytes"]


def test_artefacts_count_against_the_bound_and_are_evicted_with_their_plan(
    tmp_path: Path, root: Path
) -> None:
    a, b, c = plan_id("ea"), plan_id("eb"), plan_id("ec")
    one = plan_bytes(tmp_path, a)
    s = PlanStore(root, max_bytes=3 * one + len(FIGURE) // 2)
    for pid, age in ((a, 300), (b, 200)):
        s.put(pid, response_of(pid), log_of(pid))
        set_age(paths(root, pid)["manifest"], age)
    s.put(c, response_of(c), log_of(c))
    assert s.stats()["plans"] == 3
    # The figure takes the store over the bound: the least recently used plan goes.
    assert s.put_artefact(c, "figure.png", FIGURE)
    assert s.get_response(a) is None
    assert s.get_response(b) == response_of(b)
    assert s.get_artefact(c, "figure.png") == FIGURE
    assert s.stats()["bytes"] <= s.max_bytes
    # Over the bound again: c, the only other plan, goes, and its figure with it.
    assert s.put_artefact(b, "figure.svg", FIGURE)
    assert s.get_response(c) is None
    assert not figure_path(root, c).exists()
    assert s.get_artefact(b, "figure.svg") == FIGURE
    assert s.stats()["bytes"] <= s.max_bytes
    assert usage_total(root) == s.stats()["bytes"]


def test_reading_an_artefact_refreshes_recency(store: PlanStore, root: Path) -> None:
    pid = plan_id("recent-fig")
    store.put(pid, b"{}", None)
    store.put_artefact(pid, "figure.svg", b"<svg/>")
    set_age(paths(root, pid)["manifest"], 1000)
    store.get_artefact(pid, "figure.svg")
    assert time.time() - paths(root, pid)["manifest"].stat().st_mtime < 60


def test_put_artefact_commits_manifest_last(
    store: PlanStore, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = plan_id("order")
    store.put(pid, b"{}", b"log")
    replaced: list[str] = []
    real = os.replace

    def replace(src: Any, dst: Any) -> None:
        replaced.append(Path(dst).name)
        real(src, dst)

    monkeypatch.setattr(service.store.files.os, "replace", replace)
    store.put_artefact(pid, "figure.png", FIGURE)
    assert replaced == [f"{pid}.figure.png", f"{pid}.manifest.json"]


def test_a_killed_put_artefact_leaves_an_unreferenced_file_that_is_harmless(
    store: PlanStore, root: Path
) -> None:
    pid = plan_id("killed")
    store.put(pid, b"{}", b"log")
    figure_path(root, pid).write_bytes(b"half a figure")  # renamed, manifest not yet
    assert store.get_artefact(pid, "figure.png") is None  # not in the manifest
    fresh = PlanStore(root, max_bytes=BIG)
    assert fresh.put_artefact(pid, "figure.png", FIGURE)
    assert fresh.get_artefact(pid, "figure.png") == FIGURE
    assert usage_total(root) == fresh.stats()["bytes"]


def test_health_reports_a_full_disk_until_a_put_succeeds(
    store: PlanStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert store.health() == (True, None, None)
    real = service.store.sync.sync_data

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(service.store.sync, "sync_data", full)
    with pytest.raises(StoreFullError):
        store.put(plan_id("h"), b"{}", None)
    ok, code, _ = store.health()
    assert (ok, code) == (False, "store_full")
    monkeypatch.setattr(service.store.sync, "sync_data", real)
    store.put(plan_id("h"), b"{}", None)
    assert store.health() == (True, None, None)
