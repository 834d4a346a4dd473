"""Fault injection: writers SIGKILLed mid-put, a full disk, corrupted files on disk.

(a) A subprocess puts large plans in a loop and is SIGKILLed at random moments, 20
times (10 rounds without eviction, 10 with eviction running on every put); after each
kill a fresh PlanStore must serve every plan either not at all or byte-exact, never a
partial or corrupt one, and every acknowledged put must survive (when nothing evicts).
Then a real 3-worker server under load has workers SIGKILLed; it must keep serving,
and after a restart on the same store every plan it answered 200 for is served intact.
(b) The store on a 2 MiB tmpfs: POSTs until the disk is full must stay 200 (plan
returned with ``log_url: null``, nothing stored) or a 5xx with a code; plans stored
before stay intact. (c) Bytes flipped in stored files are never served as valid.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import io
import os
import random
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader

from service.app import create_app
from service.settings import Settings
from service.store import CorruptPlanError, PlanStore
from service.store.records import HEADER_BYTES

from .load import CLIENT_KEEPALIVE_S, REPO, Server, run_server

pytestmark = pytest.mark.faults

# -- (a) SIGKILL during puts -----------------------------------------------------------

PAYLOAD_SRC = '''
import hashlib

def payload(pid: str) -> tuple[bytes, bytes]:
    """Deterministic response and log of plan ``pid``, 0.25-2.5 MB each."""
    seed = hashlib.sha256(pid.encode()).digest()
    n_json = 250_000 + int.from_bytes(seed[:4], "big") % 2_250_000
    n_log = 250_000 + int.from_bytes(seed[4:8], "big") % 2_250_000
    block = seed.hex().encode()
    pad = (block * (n_json // len(block) + 1))[:n_json]
    response = b'{"id":"' + pid.encode() + b'","pad":"' + pad + b'"}'
    magic = b"\\x89MCAP0\\r\\n"
    log = magic + (seed * (n_log // len(seed) + 1))[:n_log] + magic
    return response, log
'''
_ns: dict[str, Any] = {}
exec(PAYLOAD_SRC, _ns)  # the same function as the writer's
payload = _ns["payload"]

WRITER_SRC = (
    PAYLOAD_SRC
    + """
import random, sys
from pathlib import Path
from service.store import PlanStore

root, max_bytes, seed = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
ids = [hashlib.sha256(f"plan-{i}".encode()).hexdigest() for i in range(int(sys.argv[4]))]
store = PlanStore(root, max_bytes=max_bytes)
rng = random.Random(seed)
print("ready", flush=True)
for _ in range(100_000):  # bounded; the test kills it long before
    pid = rng.choice(ids)
    response, log = payload(pid)
    store.put(pid, pid.encode(), response)
    store.put_artefact(pid, "log.mcap", log)
    print(pid, flush=True)
"""
)

POOL = 40
"""Plan ids the writer draws from (repeats overwrite with identical bytes, like the service)."""
KILLS_PER_PHASE = 10
WRITER_WAIT_S = 30.0


def _pool() -> list[str]:
    return [hashlib.sha256(f"plan-{i}".encode()).hexdigest() for i in range(POOL)]


def _run_writer_and_kill(root: Path, max_bytes: int, seed: int, rng: random.Random) -> list[str]:
    """Start the writer, SIGKILL it after a random time; the ids it acknowledged."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER_SRC, str(root), str(max_bytes), str(seed), str(POOL)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + WRITER_WAIT_S
        line = proc.stdout.readline()
        assert line == b"ready\n", (line, proc.stderr.read() if proc.stderr else b"")
        assert time.monotonic() < deadline
        # Kill at a random moment: mostly mid-put (a put of ~1-5 MB takes tens of ms).
        time.sleep(rng.uniform(0.02, 0.6))
        proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=WRITER_WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=WRITER_WAIT_S)
    assert proc.returncode == -signal.SIGKILL, err.decode(errors="replace")[-2000:]
    acked = [ln for ln in out.decode().split("\n") if len(ln) == 64]
    return acked


def _store_files(root: Path) -> tuple[list[Path], list[Path], list[Path]]:
    """(plan files, other files, temp files) on disk."""
    files = [p for p in root.glob("*/*") if p.is_file()]
    temps = [p for p in files if p.name.endswith(".tmp")]
    manifests = [p for p in files if p.name.endswith(".plan")]
    artefacts = [p for p in files if p not in temps and p not in manifests]
    return manifests, artefacts, temps


def _check_store(root: Path, max_bytes: int, must_have: set[str]) -> dict[str, int]:
    """Every plan in a fresh store is absent or exact; ``must_have`` are all present."""
    store = PlanStore(root, max_bytes=max_bytes)
    present = 0
    for pid in _pool():
        response, log = payload(pid)
        try:
            got_request = store.get_request(pid)
            got_response = store.get_response(pid)
            got_log = store.get_artefact(pid, "log.mcap")
        except CorruptPlanError as exc:  # a committed plan with damaged bytes
            pytest.fail(f"{pid} is corrupt after a SIGKILL: {exc}")
        assert got_request in (None, pid.encode()), f"{pid}: partial or wrong request served"
        assert got_response in (None, response), f"{pid}: partial or wrong response served"
        assert got_log in (None, log), f"{pid}: partial or wrong log served"
        assert (got_request is None) == (got_response is None), f"{pid}: half a plan"
        assert got_log is None or got_response is not None, f"{pid}: a log without its plan"
        if pid in must_have:
            assert got_response == response, f"acknowledged put of {pid} was lost"
        present += got_response is not None
    manifests, artefacts, temps = _store_files(root)
    committed = {p.name.split(".")[0] for p in manifests}
    orphans = [p for p in artefacts if p.name.split(".")[0] not in committed]
    return {"present": present, "temps": len(temps), "orphans": len(orphans)}


@pytest.mark.parametrize(
    ("phase", "max_bytes"),
    [("no_eviction", 10 * 1024**3), ("eviction", 24 * 1024**2)],
)
def test_sigkill_during_put(tmp_path: Path, phase: str, max_bytes: int) -> None:
    root = tmp_path / "store"
    rng = random.Random(f"sigkill-{phase}")
    acked_total: set[str] = set()
    leftovers = {"temps": 0, "orphans": 0}
    mid_write = 0
    for round_ in range(KILLS_PER_PHASE):
        temps_before = len(_store_files(root)[2]) if root.exists() else 0
        acked = _run_writer_and_kill(root, max_bytes, seed=round_, rng=rng)
        mid_write += len(_store_files(root)[2]) > temps_before
        acked_total |= set(acked)
        # Without eviction every acknowledged put must survive; with eviction the put
        # that was killed may have evicted any earlier plan, so only exactness is checked.
        must_have = acked_total if phase == "no_eviction" else set()
        found = _check_store(root, max_bytes, must_have)
        leftovers = {k: max(leftovers[k], found[k]) for k in leftovers}
    print(
        f"\n{phase}: {KILLS_PER_PHASE} kills, {len(acked_total)} ids acknowledged, "
        f"{mid_write} kills left a temp file (mid-write), max leftovers: {leftovers}"
    )

    # Leftover temp files are invisible (checked above) and the next put's scan removes
    # them once they are older than STALE_TEMP_AGE_S.
    _, _, temps = _store_files(root)
    old = time.time() - 2 * 3600
    for temp in temps:
        os.utime(temp, (old, old))
    store = PlanStore(root, max_bytes=max_bytes)
    fresh = _pool()[0]
    store.put(fresh, fresh.encode(), payload(fresh)[0])
    assert _store_files(root)[2] == [], "stale temp files survived a put"
    assert store.get_response(fresh) == payload(fresh)[0]
    if phase == "eviction":
        total = sum(p.stat().st_size for p in root.glob("*/*") if p.is_file())
        assert total <= max_bytes, "the store is over its bound after a put"


# -- (a) SIGKILL of a real server's worker under load ----------------------------------

HTTP_LOAD_S = 12.0
"""Wall time of the load on the server while its workers are killed."""
LOGS_VERIFIED = 24
"""Plans whose log is fetched and read back after the kills (every body is compared; a
log is computed on its first GET, ~0.3 s each for these plans)."""
WORKER_KILLS = 5


def _worker_pids(server: Server) -> list[int]:
    pids = []
    for pid in server.worker_pids():
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"spawn_main" in cmdline and b"resource_tracker" not in cmdline:
            pids.append(pid)
    return pids


def _wait_workers(server: Server, n: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while len(_worker_pids(server)) < n:
        assert time.monotonic() < deadline, f"only {_worker_pids(server)} workers after a kill"
        time.sleep(0.2)


def _wait_serving(server: Server, timeout: float = 60.0) -> None:
    """Until /healthz answers 200: replacements listen once they serve (docs/runtime.md),
    so with every worker just replaced the port refuses connections for a few seconds."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"{server.url}/healthz", timeout=5.0).status_code == 200:
                return
        assert time.monotonic() < deadline, "no worker serves after the kills"
        time.sleep(0.2)


def _big_plan(i: int) -> dict[str, Any]:
    """A chained plan whose body and log are ~1 MB (so workers are often mid-write)."""
    return {
        "system": "chained_form",
        "start": [0, 0, 0],
        "goal": [1 + i * 1e-3, 1, 1],
        "duration": 10.0,
        "sample_rate": 400.0,
    }


async def _load_and_kill(server: Server, rng: random.Random) -> dict[str, Any]:
    ok: dict[str, bytes] = {}
    unknown: list[dict[str, Any]] = []
    statuses: dict[int, int] = {}
    errors: list[str] = []
    kills: list[int] = []
    stop = time.monotonic() + HTTP_LOAD_S
    counter = iter(range(10**6))

    async def client_task(client: httpx.AsyncClient) -> None:
        while time.monotonic() < stop:
            i = next(counter)
            if ok and i % 3 == 0:
                pid = rng.choice(list(ok))
                try:
                    r = await client.get(f"{server.url}/plans/{pid}")
                except httpx.HTTPError as exc:
                    errors.append(repr(exc))
                    continue
                statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
                assert r.status_code == 200 and r.content == ok[pid], (r.status_code, pid)
                continue
            request = _big_plan(i)
            try:
                r = await client.post(f"{server.url}/plan", json=request)
            except httpx.ConnectError as exc:  # refused: no worker listens (never sent)
                errors.append(repr(exc))
                await asyncio.sleep(0.05)
                continue
            except httpx.HTTPError as exc:  # the worker holding the connection was killed
                errors.append(repr(exc))
                unknown.append(request)
                continue
            statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
            assert r.status_code < 500, r.text
            assert r.status_code == 200, r.text
            ok[r.json()["id"]] = r.content

    async def killer() -> None:
        for _ in range(WORKER_KILLS):
            await asyncio.sleep(rng.uniform(1.0, HTTP_LOAD_S / WORKER_KILLS))
            pids = _worker_pids(server)
            if pids:
                victim = rng.choice(pids)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(victim, signal.SIGKILL)
                kills.append(victim)

    limits = httpx.Limits(max_connections=12, keepalive_expiry=CLIENT_KEEPALIVE_S)
    async with httpx.AsyncClient(timeout=60.0, limits=limits) as client:
        await asyncio.wait_for(
            asyncio.gather(killer(), *(client_task(client) for _ in range(12))),
            timeout=HTTP_LOAD_S + 120,
        )
    return {"ok": ok, "unknown": unknown, "statuses": statuses, "errors": errors, "kills": kills}


def _verify_http(url: str, ok: dict[str, bytes]) -> None:
    """Every plan answered 200 is served intact; the logs of LOGS_VERIFIED of them (every
    ``len(ok) // LOGS_VERIFIED``-th) are served and name their plan."""
    stride = max(1, len(ok) // LOGS_VERIFIED)
    with httpx.Client(timeout=60.0) as client:
        for i, (pid, body) in enumerate(sorted(ok.items())):
            r = client.get(f"{url}/plans/{pid}")
            assert r.status_code == 200 and r.content == body, (pid, r.status_code, r.text[:200])
            if i % stride:
                continue
            log = client.get(f"{url}/plans/{pid}/log.mcap")
            assert log.status_code == 200, (pid, log.text[:200])
            reader = make_reader(io.BytesIO(log.content))
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            assert metadata["plan"]["id"] == pid


def test_server_worker_sigkill_under_load(tmp_path: Path) -> None:
    store = tmp_path / "store"
    rng = random.Random("worker-kill")
    with run_server(tmp_path, store=store, workers=3) as server:
        _wait_workers(server, 3)
        seen = asyncio.run(_load_and_kill(server, rng))
        assert len(seen["kills"]) == WORKER_KILLS
        _wait_workers(server, 3)  # the supervisor replaced every killed worker
        _wait_serving(server)
        # Still serving, consistently: every 200 is intact; requests cut by a kill
        # are either absent or intact, and POSTing them again stores them.
        _verify_http(server.url, seen["ok"])
        with httpx.Client(timeout=60.0) as client:
            for request in seen["unknown"]:
                r = client.post(f"{server.url}/plan", json=request)
                assert r.status_code == 200, r.text
                seen["ok"][r.json()["id"]] = r.content
        log = server.log_text()
        temps = len(list(store.glob("*/*.tmp")))
    assert "Traceback" not in log, log[-3000:]
    print(
        f"\nworker SIGKILL: {len(seen['kills'])} kills, statuses {seen['statuses']}, "
        f"{len(seen['errors'])} requests cut, {len(seen['ok'])} plans, {temps} temp files left"
    )
    assert seen["ok"], "no plan succeeded under load"
    # Restart on the same store: everything answered 200 is still served intact.
    with run_server(tmp_path, store=store, workers=2) as server:
        _verify_http(server.url, seen["ok"])


def _listening(pid: int) -> bool:
    """Whether process ``pid`` holds a TCP socket in the LISTEN state."""
    inodes = set()
    with contextlib.suppress(FileNotFoundError, ProcessLookupError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(target[len("socket:[") : -1])
        for line in Path(f"/proc/{pid}/net/tcp").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: TCP_LISTEN
                return True
    return False


def _replacement(server: Server, old: list[int], timeout: float = 60.0) -> tuple[int, float]:
    """The worker started in place of one of ``old``, and seconds until it appeared."""
    start = time.monotonic()
    while True:
        fresh = [p for p in _worker_pids(server) if p not in old]
        if fresh:
            return fresh[0], time.monotonic() - start
        assert time.monotonic() - start < timeout, f"no new worker besides {old}"
        time.sleep(0.005)


def test_a_killed_worker_is_replaced_at_once_and_no_connection_waits_for_it(
    tmp_path: Path,
) -> None:
    """The supervisor starts a replacement as soon as a worker dies (SIGCHLD), also when
    it dies while being pinged (it waited the whole health-check timeout, 5 s, before);
    the replacement listens only once it can serve, so no connection is routed to it
    while it imports the app and warms its kernels (they waited there, seconds, before).
    """
    with run_server(tmp_path, store=tmp_path / "store", workers=2) as server:
        _wait_workers(server, 2)
        timings: list[str] = []
        for case in ("killed", "killed while stopped"):
            deadline = time.monotonic() + 60
            while not all(_listening(p) for p in _worker_pids(server)):  # both serving
                assert time.monotonic() < deadline, "the workers never all listened"
                time.sleep(0.05)
            old = _worker_pids(server)
            victim = old[0]
            if case == "killed while stopped":  # its pong never comes: the master waits
                os.kill(victim, signal.SIGSTOP)
                time.sleep(1.0)
            probes: list[float] = []
            os.kill(victim, signal.SIGKILL)
            new, spawned = _replacement(server, old)
            assert spawned < 1.0, f"{case}: replaced after {spawned:.2f} s"
            start = time.monotonic()
            listening: float | None = None
            # Meanwhile, and for a while after it listens, every connection is served at
            # once: none waits on a worker that has not started.
            while listening is None or time.monotonic() - listening < 3.0:
                t0 = time.monotonic()
                with httpx.Client(timeout=30.0) as client:
                    assert client.get(f"{server.url}/healthz").status_code == 200
                probes.append(time.monotonic() - t0)
                if listening is None and _listening(new):
                    listening = time.monotonic()
                assert time.monotonic() - start < 60, "the replacement never listened"
            serving = spawned + listening - start
            assert probes and max(probes) < 2.0, probes
            timings.append(
                f"{case}: replacement started in {spawned:.3f} s, listening (serving) after"
                f" {serving:.2f} s; {len(probes)} /healthz meanwhile, slowest"
                f" {max(probes) * 1000:.0f} ms"
            )
        assert "Traceback" not in server.log_text()
    print("\n" + "\n".join(timings))


# -- (b) full disk ---------------------------------------------------------------------

TMPFS_SIZE = "2m"


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 2 MiB tmpfs mounted on a fresh directory (root only)."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={TMPFS_SIZE}", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {result.stderr.strip() or result.returncode}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30, check=False)


def _distinct(i: int) -> dict[str, Any]:
    return {
        "system": "chained_form",
        "start": [0, 0, 0],
        "goal": [1, 1 + i * 0.01, 1],
        "duration": 4.0,
        "sample_rate": 100.0,
    }


def _log_ok(data: bytes, pid: str) -> bool:
    reader = make_reader(io.BytesIO(data))
    metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return bool(metadata["plan"]["id"] == pid)


def test_full_disk(tmpfs: Path, tmp_path: Path) -> None:
    store = tmpfs / "store"
    client = TestClient(create_app(Settings(store_path=store)), raise_server_exceptions=False)
    reference = TestClient(create_app(Settings(store_path=tmp_path / "reference")))
    stored: dict[str, bytes] = {}
    degraded: list[tuple[dict[str, Any], Any]] = []
    statuses: dict[int, int] = {}
    for i in range(200):  # a plan is ~100 KB: the 2 MiB disk is full long before
        request = _distinct(i)
        r = client.post("/plan", json=request)
        statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
        assert r.status_code == 200 or (r.status_code >= 500 and "code" in r.json()), r.text
        assert r.status_code == 200, f"observed {r.status_code} {r.text}"  # the documented choice
        body = r.json()
        if body["log_url"] is None:
            degraded.append((request, r))
            if len(degraded) >= 5:
                break
        else:
            assert body["log_url"] == f"/plans/{body['id']}/log.mcap"
            stored[body["id"]] = r.content
    print(
        f"\nfull disk: {len(stored)} plans stored, then {len(degraded)} degraded 200s "
        f"(log_url null); statuses {statuses}"
    )
    assert stored and len(degraded) >= 5, "the disk never filled up"

    for request, r in degraded:
        body = r.json()
        # The same plan as on a roomy disk, only without a log.
        normal = reference.post("/plan", json=request).json()
        assert body == normal | {"log_url": None}
        assert client.get(f"/plans/{body['id']}").json()["code"] == "plan_not_found"
        assert client.get(f"/plans/{body['id']}/log.mcap").status_code == 404
    # Nothing half-written is left on the full disk, and earlier plans are intact.
    assert not list(store.glob("*/*.tmp"))
    for pid, content in stored.items():
        assert client.get(f"/plans/{pid}").content == content
        log = client.get(f"/plans/{pid}/log.mcap")
        assert log.status_code == 200 and _log_ok(log.content, pid)
    # Repeats of a stored plan are still served from the store on the full disk.
    first = next(iter(stored))
    again = client.post("/plan", json=_distinct(0))
    assert again.status_code == 200 and again.content == stored[first]
    # Once space is freed, the degraded request is stored on its next POST.
    PlanStore(store, max_bytes=10**9).delete(first)
    PlanStore(store, max_bytes=10**9).delete(list(stored)[1])
    request, r = degraded[0]
    retry = client.post("/plan", json=request)
    assert retry.status_code == 200 and retry.json()["log_url"] is not None
    assert client.get(f"/plans/{r.json()['id']}/log.mcap").status_code == 200


# -- (c) corruption on disk ------------------------------------------------------------


def _flip(path: Path, offset: int | None = None) -> None:
    data = bytearray(path.read_bytes())
    at = len(data) // 2 if offset is None else offset
    data[at] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.fixture
def stored_plan(tmp_path: Path) -> tuple[TestClient, Path, str, bytes]:
    store = tmp_path / "store"
    client = TestClient(create_app(Settings(store_path=store)))
    r = client.post("/plan", json=_distinct(0))
    assert r.status_code == 200
    pid = r.json()["id"]
    return client, store / pid[:2], pid, r.content


def _response_offset(plan_file: Path) -> int:
    """Where the response starts in a plan file (after its header and the request)."""
    header = plan_file.read_bytes()[:HEADER_BYTES]
    request_size = int(re.search(rb"request=[0-9a-f]{64}:(\d+)", header).group(1))  # type: ignore[union-attr]
    return HEADER_BYTES + request_size


def _logged(client: TestClient, pid: str) -> bytes:
    """The plan's log, written by its first GET (the log is made lazily)."""
    r = client.get(f"/plans/{pid}/log.mcap")
    assert r.status_code == 200 and _log_ok(r.content, pid)
    return r.content


def test_corrupt_response_is_not_served_and_repost_heals(stored_plan: Any) -> None:
    client, shard, pid, content = stored_plan
    plan_file = shard / f"{pid}.plan"
    _flip(plan_file, _response_offset(plan_file) + len(content) // 2)
    r = client.get(f"/plans/{pid}")
    assert (r.status_code, r.json()["code"]) == (404, "plan_corrupt")
    again = client.post("/plan", json=_distinct(0))
    assert again.status_code == 200 and again.content == content  # recomputed, same bytes
    assert client.get(f"/plans/{pid}").content == content
    assert plan_file.read_bytes()[_response_offset(plan_file) :] == content


@pytest.mark.parametrize("range_header", [None, "bytes=0-99", "bytes=-10"])
def test_corrupt_log_is_never_served_it_is_written_again(
    stored_plan: Any, range_header: str | None
) -> None:
    """The log is a function of the stored request: a damaged one is detected, never
    served, and written again from the intact plan."""
    client, shard, pid, content = stored_plan
    good = _logged(client, pid)
    _flip(shard / f"{pid}.log.mcap")
    headers = {} if range_header is None else {"Range": range_header}
    r = client.get(f"/plans/{pid}/log.mcap", headers=headers)
    assert r.status_code == (200 if range_header is None else 206), r.text
    if range_header is None:
        assert r.content == good
    else:
        first, last = (
            int(v) for v in r.headers["content-range"].split()[1].split("/")[0].split("-")
        )
        assert r.content == good[first : last + 1]
    assert (shard / f"{pid}.log.mcap").read_bytes() == good  # replaced on disk
    assert client.get(f"/plans/{pid}").content == content  # the response itself is intact


@pytest.mark.parametrize(
    "damage", ["flip_header", "truncate_plan", "delete_plan", "truncate_log", "delete_log"]
)
def test_other_damage_is_never_served(stored_plan: Any, damage: str) -> None:
    client, shard, pid, content = stored_plan
    good = _logged(client, pid)
    paths = {"plan": shard / f"{pid}.plan", "log": shard / f"{pid}.log.mcap"}
    what = damage.split("_")[1]
    if damage == "flip_header":  # the response's sha256 in the plan file's header
        data = paths["plan"].read_bytes()
        at = data.index(b"response=") + len(b"response=")
        paths["plan"].write_bytes(
            data[:at] + (b"0" if data[at : at + 1] != b"0" else b"1") + data[at + 1 :]
        )
    elif damage.startswith("truncate"):
        data = paths[what].read_bytes()
        paths[what].write_bytes(data[: len(data) // 2])
    else:
        paths[what].unlink()
    plan = client.get(f"/plans/{pid}")
    log = client.get(f"/plans/{pid}/log.mcap")
    for r in (plan, log):
        assert r.status_code in (200, 404), r.text
        if r.status_code == 404:
            assert r.json()["code"] in ("plan_corrupt", "plan_not_found")
    if plan.status_code == 200:
        assert plan.content == content
    if log.status_code == 200:
        assert log.content == good
    if what in ("plan", "header"):  # the plan itself: its response is never served
        assert plan.status_code == 404  # (its log, verified on its own, may be)
    else:  # only the log: the plan is served, the log written again
        assert plan.status_code == 200 and log.status_code == 200
