"""Load test of a real ``python -m service`` (3 uvicorn workers) on a free loopback port.

Sends >= 10,000 requests at concurrency 32 (asyncio + httpx), mixing valid chained-form
plans (distinct goals and a small pool of repeated ones), a few arm plans, invalid
requests of many kinds, GET /plans/{id}, log downloads (whole and byte ranges) and
/healthz. Every response is checked on the fly against what its request must get
(status and error ``code``); afterwards every plan id a 200 returned is read back:
GET /plans/{id} must equal the POST body byte for byte, the log must parse with
``mcap.reader.make_reader`` with metadata ``plan.id`` equal to the id, and every 206
must equal the same slice of the whole log. The store is sized so nothing is evicted.

Run it directly (exit status 0 when every check passed)::

    .venv/bin/python tests/robustness/load.py                 # 10,000 requests
    .venv/bin/python tests/robustness/load.py --requests 2000 --concurrency 8

``tests/robustness/test_load.py`` runs it under pytest.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import ctypes
import hashlib
import io
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from mcap.reader import make_reader

REPO = Path(__file__).resolve().parents[2]
SERVER_START_S = 60.0
"""Bound on a fresh server answering /healthz (it imports numpy and scipy first)."""
REQUEST_TIMEOUT_S = 60.0
"""Bound on one request (an arm plan is ~2-4 s of CPU; 3 workers on 2 cores)."""
CLIENT_KEEPALIVE_S = 2.0
"""Idle connections are dropped by the client after this, s: below the server's
keep-alive timeout (HOLOPLAN_KEEP_ALIVE_TIMEOUT, 5 s). httpx's default expiry equals
uvicorn's 5 s, and a request sent on a connection the server is closing at that very
moment fails with ReadError (seen once in ~8 runs) - a client/server race, not a fault."""
PR_SET_PDEATHSIG = 1
"""prctl option: the signal a process gets when its parent dies (linux/prctl.h)."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
ERROR_KEYS = {"code", "detail", "argument"}


# -- the server ------------------------------------------------------------------------


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    """A running ``python -m service``."""

    url: str
    proc: subprocess.Popen[bytes]
    log_path: Path

    def log_text(self) -> str:
        """The server's output so far."""
        return self.log_path.read_text(errors="replace")

    def worker_pids(self) -> list[int]:
        """Pids of the uvicorn worker processes (children of the supervisor)."""
        children = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children")
        try:
            return [int(p) for p in children.read_text().split()]
        except FileNotFoundError:
            return []


def wait_healthy(url: str, proc: subprocess.Popen[bytes], log_path: Path) -> None:
    """Block until ``url``/healthz answers 200; raise with the server's output if it dies."""
    deadline = time.monotonic() + SERVER_START_S
    while True:
        try:
            with urllib.request.urlopen(f"{url}/healthz", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            tail = log_path.read_text(errors="replace")[-3000:]
            raise RuntimeError(f"the server did not answer /healthz:\n{tail}")
        time.sleep(0.2)


def _die_with_parent() -> None:
    """In the child: SIGTERM it when the process that started it dies (Linux).

    A test runner killed mid-run (SIGTERM, SIGKILL) then leaves no server behind; the
    uvicorn supervisor stops its workers on SIGTERM.
    """
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@contextlib.contextmanager
def run_server(
    workdir: Path,
    *,
    store: Path,
    workers: int = 3,
    store_max_bytes: int = 8 * 1024**3,
    port: int | None = None,
    env: dict[str, str] | None = None,
) -> Iterator[Server]:
    """Start ``python -m service`` on a free loopback port; stop it (and its workers) after."""
    port = port or free_port()
    environ = os.environ | {
        "HOLOPLAN_HOST": "127.0.0.1",
        "HOLOPLAN_PORT": str(port),
        "HOLOPLAN_WORKERS": str(workers),
        "HOLOPLAN_STORE_PATH": str(store),
        "HOLOPLAN_STORE_MAX_BYTES": str(store_max_bytes),
        "HOLOPLAN_LOG_LEVEL": "warning",
        # the load and fault tests drive up to 32 clients at once and expect every plan
        # computed: a pool that large (tests/robustness/test_bounded_work.py tests the
        # default pool and its 503 busy)
        "HOLOPLAN_PLANNING_WORKERS": "32",
    }
    environ |= env or {}
    log_path = workdir / f"server-{port}.log"
    url = f"http://127.0.0.1:{port}"
    with log_path.open("ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service"],
            env=environ,
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: workers are stopped with it
            preexec_fn=_die_with_parent,
        )
    try:
        wait_healthy(url, proc, log_path)
        yield Server(url=url, proc=proc, log_path=log_path)
    finally:
        stop_server(proc)


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM the server's process group, SIGKILL it if it lingers."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, 15)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 9)
        proc.wait(timeout=20)
    # Workers left behind by a killed supervisor share its process group.
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, 9)


# -- the requests ----------------------------------------------------------------------

FORMS = ["42", "43", "44", "45", "47", "48", "49", "50"]
ORDERS = [
    ["xi1", "xi2", "xi3"],
    ["xi1", "xi3", "xi2"],
    ["xi2", "xi1", "xi3"],
    ["xi2", "xi3", "xi1"],
    ["xi3", "xi1", "xi2"],
    ["xi3", "xi2", "xi1"],
]
VALID_ARM = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "duration": 3.0,
    "holonomy": {"form": "48", "sign": "upper"},
    "sample_rate": 2.0,
}
BASE = {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0}

# kind -> weight (per 1000 requests). Arm plans are scheduled separately (slow).
WEIGHTS = {
    "plan_new": 110,
    "plan_repeat": 110,
    "arm_unreachable": 5,
    "bad_json": 20,
    "nan": 20,
    "unknown_field": 20,
    "wrong_type": 15,
    "empty_body": 10,
    "too_large": 10,
    "duration_out_of_range": 15,
    "not_utf8": 5,
    "get_plan": 150,
    "get_plan_unknown": 25,
    "get_plan_malformed": 25,
    "get_log": 90,
    "get_log_range": 150,
    "get_log_unsatisfiable": 30,
    "healthz": 150,
    "no_route": 20,
    "wrong_method": 20,
}
ARM_PLANS = 3
"""Valid arm plans in the whole run (each ~2-4 s of full-dynamics validation)."""


@dataclass
class Spec:
    """One request and what it must get."""

    kind: str
    method: str
    path: str
    content: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    statuses: frozenset[int] = frozenset({200})
    code: str | None = None
    """The error code the response must carry (None: any, for 4xx)."""
    key: str | None = None
    """For POST /plan: the canonical request text (identical requests, identical bodies)."""
    plan: str | None = None
    """For GETs: the plan id asked for."""


def _json_spec(kind: str, request: dict[str, Any], **kw: Any) -> Spec:
    content = json.dumps(request).encode()
    return Spec(
        kind,
        "POST",
        "/plan",
        content,
        {"Content-Type": "application/json"},
        key=json.dumps(request, sort_keys=True),
        **kw,
    )


def _raw_spec(kind: str, content: bytes, statuses: set[int], code: str | None) -> Spec:
    return Spec(
        kind,
        "POST",
        "/plan",
        content,
        {"Content-Type": "application/json"},
        statuses=frozenset(statuses),
        code=code,
    )


class Mix:
    """Draws request specs; GETs ask for plans stored earlier in the run."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.kinds = list(WEIGHTS)
        self.weights = [WEIGHTS[k] for k in self.kinds]
        self.repeated = [self._new_chained() for _ in range(16)]
        self.ids: list[str] = []
        """Plan ids a POST returned 200 for, in order."""
        self.log_sizes: dict[str, int] = {}

    def _new_chained(self) -> dict[str, Any]:
        r = self.rng
        request: dict[str, Any] = {
            "system": "chained_form",
            "start": [round(r.uniform(-3, 3), 6) for _ in range(3)],
            "goal": [round(r.uniform(-3, 3), 6) for _ in range(3)],
            "duration": round(r.uniform(1, 8), 4),
            "sample_rate": r.choice([2.0, 5.0, 10.0, 20.0]),
        }
        if r.random() < 0.5:
            request["holonomy"] = {"form": r.choice(FORMS), "sign": r.choice(["upper", "lower"])}
        if r.random() < 0.3:
            request["phase_order"] = r.choice(ORDERS)
        if r.random() < 0.2:
            request["ratio"] = round(r.uniform(0.2, 5), 4)
        return request

    def _some_id(self) -> str | None:
        if not self.ids:
            return None
        # Half the time one of the 50 newest plans (still being written by other workers).
        if self.rng.random() < 0.5:
            return self.rng.choice(self.ids[-50:])
        return self.rng.choice(self.ids)

    def arm(self) -> Spec:
        return _json_spec("plan_arm", VALID_ARM)

    def draw(self) -> Spec:
        r = self.rng
        kind = r.choices(self.kinds, self.weights)[0]
        if kind == "plan_new":
            return _json_spec(kind, self._new_chained())
        if kind == "plan_repeat":
            return _json_spec(kind, r.choice(self.repeated))
        if kind == "arm_unreachable":
            goal = {"x": r.uniform(5, 50), "y": r.uniform(5, 50), "theta": 0.0}
            return _json_spec(
                kind, VALID_ARM | {"goal": goal}, statuses=frozenset({422}), code="unreachable_pose"
            )
        if kind == "bad_json":
            text = json.dumps(self._new_chained()).encode()
            return _raw_spec(kind, text[: r.randrange(1, len(text) - 1)], {422}, "json_invalid")
        if kind == "nan":
            literal = r.choice([b"NaN", b"Infinity", b"-Infinity", b"1e400"])
            body = b'{"system":"chained_form","start":[0,0,0],"goal":[1,%s,1],"duration":4}'
            return _raw_spec(kind, body % literal, {422}, "request_invalid")
        if kind == "unknown_field":
            name = r.choice(["sampel_rate", "durration", "foo", "holonomy_form"])
            return _json_spec(
                kind, BASE | {name: 1}, statuses=frozenset({422}), code="request_invalid"
            )
        if kind == "wrong_type":
            change = r.choice(
                [{"duration": "4"}, {"start": [True, 0, 0]}, {"goal": None}, {"start": [0, 0]}]
            )
            return _json_spec(
                kind, BASE | change, statuses=frozenset({422}), code="request_invalid"
            )
        if kind == "empty_body":
            return _raw_spec(kind, b"", {422}, "body_missing")
        if kind == "too_large":
            padding = "a" * r.randrange(70_000, 200_000)
            body = json.dumps(BASE | {"x": padding}).encode()
            return _raw_spec(kind, body, {413}, "body_too_large")
        if kind == "duration_out_of_range":
            duration = r.choice([1e-6, 1e5, 1e9])
            return _json_spec(
                kind,
                BASE | {"duration": duration},
                statuses=frozenset({422}),
                code="duration_out_of_range",
            )
        if kind == "not_utf8":
            return _raw_spec(kind, b'{"system":"\xe9"}', {422}, "json_invalid")
        if kind == "healthz":
            return Spec(kind, "GET", "/healthz")
        if kind == "no_route":
            return Spec(kind, "GET", "/nope", statuses=frozenset({404}), code="not_found")
        if kind == "wrong_method":
            return Spec(kind, "GET", "/plan", statuses=frozenset({405}), code="method_not_allowed")
        if kind == "get_plan_unknown":
            pid = f"{r.getrandbits(256):064x}"
            return Spec(
                kind, "GET", f"/plans/{pid}", statuses=frozenset({404}), code="plan_not_found"
            )
        if kind == "get_plan_malformed":
            bad = r.choice(["abc", "A" * 64, "0" * 63 + "g", "0" * 65, "%2E%2E"])
            suffix = r.choice(["", "/log.mcap"])
            return Spec(
                kind,
                "GET",
                f"/plans/{bad}{suffix}",
                statuses=frozenset({422}),
                code="invalid_plan_id",
            )
        pid = self._some_id()
        if pid is None:
            return Spec("healthz", "GET", "/healthz")
        if kind == "get_plan":
            return Spec(kind, "GET", f"/plans/{pid}", plan=pid)
        if kind == "get_log":
            return Spec(kind, "GET", f"/plans/{pid}/log.mcap", plan=pid)
        size = self.log_sizes.get(pid)
        if kind == "get_log_unsatisfiable":
            first = (size or 10**9) + r.randrange(1, 1000)
            return Spec(
                kind,
                "GET",
                f"/plans/{pid}/log.mcap",
                headers={"Range": f"bytes={first}-"},
                statuses=frozenset({416}),
                code="range_not_satisfiable",
                plan=pid,
            )
        assert kind == "get_log_range"
        top = size or 200  # every log is longer than 200 bytes
        a = r.randrange(0, top)
        b = r.randrange(a, top)
        header = r.choice([f"bytes={a}-{b}", f"bytes=-{r.randrange(1, top + 1)}", f"bytes={a}-"])
        return Spec(
            kind,
            "GET",
            f"/plans/{pid}/log.mcap",
            headers={"Range": header},
            statuses=frozenset({206}),
            plan=pid,
        )


# -- the run ---------------------------------------------------------------------------


@dataclass
class Report:
    """What a run saw."""

    sent: int = 0
    wall_s: float = 0.0
    by_status: collections.Counter[int] = field(default_factory=collections.Counter)
    by_kind: collections.Counter[str] = field(default_factory=collections.Counter)
    failures: list[str] = field(default_factory=list)
    plans: int = 0
    verified_plans: int = 0
    verified_ranges: int = 0
    latencies: list[float] = field(default_factory=list)
    kind_latencies: dict[str, list[float]] = field(
        default_factory=lambda: collections.defaultdict(list)
    )

    def fail(self, message: str) -> None:
        if len(self.failures) < 200:  # keep the report readable
            self.failures.append(message)
        elif len(self.failures) == 200:
            self.failures.append("... more failures not shown")

    def summary(self) -> str:
        lat = sorted(self.latencies) or [0.0]
        lines = [
            f"requests sent: {self.sent}",
            f"wall time: {self.wall_s:.1f} s, {self.sent / max(self.wall_s, 1e-9):.0f} req/s",
            f"latency: p50 {lat[len(lat) // 2] * 1e3:.1f} ms, "
            f"p99 {lat[int(len(lat) * 0.99)] * 1e3:.1f} ms, max {lat[-1] * 1e3:.0f} ms",
            "by status: " + ", ".join(f"{k}: {v}" for k, v in sorted(self.by_status.items())),
            "by kind: " + ", ".join(f"{k}: {v}" for k, v in sorted(self.by_kind.items())),
            "latency by kind (p50/p99/max ms): "
            + ", ".join(
                f"{k} {_ms(v, 0.5)}/{_ms(v, 0.99)}/{_ms(v, 1.0)}"
                for k, v in sorted(self.kind_latencies.items())
            ),
            f"5xx: {sum(v for k, v in self.by_status.items() if k >= 500)}",
            f"distinct plans stored: {self.plans}, verified after the run: "
            f"{self.verified_plans}; byte ranges verified: {self.verified_ranges}",
            f"failures: {len(self.failures)}",
            *[f"  {f}" for f in self.failures[:50]],
        ]
        return "\n".join(lines)


def _ms(values: list[float], q: float) -> str:
    ordered = sorted(values)
    return f"{ordered[min(len(ordered) - 1, int(len(ordered) * q))] * 1e3:.0f}"


class Run:
    """State shared by the client tasks."""

    def __init__(self, url: str, requests: int, seed: int) -> None:
        self.url = url
        self.total = requests
        self.mix = Mix(random.Random(seed))
        self.report = Report()
        self.bodies: dict[str, bytes] = {}
        """Plan id -> the POST body returned for it (must be identical every time)."""
        self.by_key: dict[str, str] = {}
        """Canonical request text -> plan id."""
        self.ranges: list[tuple[str, int, int, str]] = []
        """(plan id, first, last, sha256 of the 206 body)."""
        self.log_sha: dict[str, str] = {}
        self.drawn = 0
        rng = random.Random(seed + 1)
        self.arm_at = set(rng.sample(range(requests // 10, requests), ARM_PLANS))

    def next_spec(self) -> Spec | None:
        if self.drawn >= self.total:
            return None
        self.drawn += 1
        if self.drawn in self.arm_at:
            return self.mix.arm()
        return self.mix.draw()

    def check(self, spec: Spec, response: httpx.Response) -> None:
        rep = self.report
        status = response.status_code
        where = f"{spec.kind} {spec.method} {spec.path} -> {status}"
        if status >= 500:
            rep.fail(f"{where}: 5xx: {response.text[:300]}")
            return
        body_json: Any = None
        if status >= 400:
            try:
                body_json = response.json()
            except ValueError:
                rep.fail(f"{where}: error body is not JSON: {response.text[:200]!r}")
                return
            if not (isinstance(body_json, dict) and isinstance(body_json.get("code"), str)):
                rep.fail(f"{where}: error body without a string code: {response.text[:200]}")
                return
            if set(body_json) != ERROR_KEYS:
                rep.fail(f"{where}: error body keys {sorted(body_json)}")
        if status not in spec.statuses:
            rep.fail(f"{where}: expected {sorted(spec.statuses)}: {response.text[:300]}")
            return
        if spec.code is not None and body_json is not None and body_json["code"] != spec.code:
            rep.fail(f"{where}: code {body_json['code']!r}, expected {spec.code!r}")
        if spec.method == "POST" and status == 200:
            self._check_plan(spec, response, where)
        elif spec.kind == "get_plan":
            assert spec.plan is not None
            if response.content != self.bodies[spec.plan]:
                rep.fail(f"{where}: GET body differs from the POST body")
        elif spec.kind == "get_log":
            assert spec.plan is not None
            data = response.content
            if not data.startswith(MCAP_MAGIC) or not data.endswith(MCAP_MAGIC):
                rep.fail(f"{where}: not a whole MCAP file ({len(data)} bytes)")
            if response.headers.get("accept-ranges") != "bytes":
                rep.fail(f"{where}: no Accept-Ranges: bytes")
            sha = hashlib.sha256(data).hexdigest()
            if self.log_sha.setdefault(spec.plan, sha) != sha:
                rep.fail(f"{where}: the log changed between downloads")
            self.mix.log_sizes[spec.plan] = len(data)
        elif spec.kind == "get_log_range":
            assert spec.plan is not None
            content_range = response.headers.get("content-range", "")
            try:
                unit, rest = content_range.split(" ", 1)
                span, total = rest.split("/")
                first, last = (int(x) for x in span.split("-"))
                size = int(total)
            except ValueError:
                rep.fail(f"{where}: bad Content-Range {content_range!r}")
                return
            if unit != "bytes" or len(response.content) != last - first + 1 or last >= size:
                rep.fail(f"{where}: Content-Range {content_range!r}, {len(response.content)} B")
            self.mix.log_sizes[spec.plan] = size
            sha = hashlib.sha256(response.content).hexdigest()
            self.ranges.append((spec.plan, first, last, sha))

    def _check_plan(self, spec: Spec, response: httpx.Response, where: str) -> None:
        rep = self.report
        try:
            body = response.json()
        except ValueError:
            rep.fail(f"{where}: body is not JSON")
            return
        pid = body.get("id")
        if not isinstance(pid, str) or len(pid) != 64:
            rep.fail(f"{where}: no plan id")
            return
        if body.get("log_url") != f"/plans/{pid}/log.mcap":
            rep.fail(f"{where}: log_url {body.get('log_url')!r} (store full or evicted?)")
        assert spec.key is not None
        if self.by_key.setdefault(spec.key, pid) != pid:
            rep.fail(f"{where}: the same request got two ids")
        previous = self.bodies.setdefault(pid, response.content)
        if previous != response.content:
            rep.fail(f"{where}: the same request got two different bodies")
        if pid not in self.mix.ids:
            self.mix.ids.append(pid)

    async def client_task(self, client: httpx.AsyncClient) -> None:
        while (spec := self.next_spec()) is not None:
            self.report.sent += 1
            self.report.by_kind[spec.kind] += 1
            started = time.perf_counter()
            try:
                response = await client.request(
                    spec.method, self.url + spec.path, content=spec.content, headers=spec.headers
                )
            except httpx.HTTPError as exc:
                self.report.fail(f"{spec.kind} {spec.method} {spec.path}: {exc!r}")
                continue
            elapsed = time.perf_counter() - started
            self.report.latencies.append(elapsed)
            self.report.kind_latencies[spec.kind].append(elapsed)
            self.report.by_status[response.status_code] += 1
            self.check(spec, response)

    async def verify(self, client: httpx.AsyncClient, concurrency: int) -> None:
        """Every stored plan: same body, a log that parses with the right id, ranges agree."""
        rep = self.report
        rep.plans = len(self.bodies)
        ranges: dict[str, list[tuple[int, int, str]]] = collections.defaultdict(list)
        for pid, first, last, sha in self.ranges:
            ranges[pid].append((first, last, sha))
        queue = list(self.bodies)
        semaphore = asyncio.Semaphore(concurrency)

        async def one(pid: str) -> None:
            async with semaphore:
                got = await client.get(f"{self.url}/plans/{pid}")
                if got.status_code != 200 or got.content != self.bodies[pid]:
                    rep.fail(f"verify {pid}: GET /plans -> {got.status_code}, body differs")
                    return
                log = await client.get(f"{self.url}/plans/{pid}/log.mcap")
            if log.status_code != 200:
                rep.fail(f"verify {pid}: log -> {log.status_code} {log.text[:200]}")
                return
            data = log.content
            try:
                reader = make_reader(io.BytesIO(data))
                metadata = {m.name: m.metadata for m in reader.iter_metadata()}
                messages = sum(1 for _ in reader.iter_messages())
            except Exception as exc:  # the mcap reader raises several types
                rep.fail(f"verify {pid}: log does not parse: {exc!r}")
                return
            if metadata.get("plan", {}).get("id") != pid:
                rep.fail(f"verify {pid}: metadata plan.id is {metadata.get('plan')!r}")
                return
            if messages == 0:
                rep.fail(f"verify {pid}: log without messages")
                return
            for first, last, sha in ranges.get(pid, []):
                if hashlib.sha256(data[first : last + 1]).hexdigest() != sha:
                    rep.fail(f"verify {pid}: 206 bytes {first}-{last} differ from the log")
                else:
                    rep.verified_ranges += 1
            rep.verified_plans += 1

        await asyncio.gather(*(one(pid) for pid in queue))


async def _main(url: str, requests: int, concurrency: int, seed: int, time_limit: float) -> Report:
    run = Run(url, requests, seed)
    limits = httpx.Limits(
        max_connections=concurrency,
        max_keepalive_connections=concurrency,
        keepalive_expiry=CLIENT_KEEPALIVE_S,
    )
    timeout = httpx.Timeout(REQUEST_TIMEOUT_S)
    async with httpx.AsyncClient(limits=limits, timeout=timeout) as client:
        started = time.perf_counter()
        tasks = [asyncio.create_task(run.client_task(client)) for _ in range(concurrency)]
        try:
            await asyncio.wait_for(asyncio.gather(*tasks), timeout=time_limit)
        except TimeoutError:
            for task in tasks:
                task.cancel()
            run.report.fail(
                f"time limit of {time_limit} s reached after {run.report.sent} requests"
            )
        run.report.wall_s = time.perf_counter() - started
        await asyncio.wait_for(run.verify(client, concurrency), timeout=time_limit)
    return run.report


def run_load(
    *,
    requests: int = 10_000,
    concurrency: int = 32,
    workers: int = 3,
    seed: int = 20191107,
    time_limit: float = 600.0,
    workdir: Path | None = None,
) -> tuple[Report, str]:
    """Start a server on a fresh store, load it, verify; the report and the server log."""
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="holoload-")))
        with run_server(workdir, store=workdir / "store", workers=workers) as server:
            if len(server.worker_pids()) < workers:
                time.sleep(2)  # workers come up one by one
            report = asyncio.run(_main(server.url, requests, concurrency, seed, time_limit))
            if server.proc.poll() is not None:
                report.fail(f"the server exited with {server.proc.returncode}")
        log = server.log_text()
        for marker in ("Traceback", "unhandled error"):
            if marker in log:
                report.fail(f"the server log holds {marker!r}:\n{log[-3000:]}")
        return report, log


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--requests", type=int, default=10_000)
    parser.add_argument("--concurrency", type=int, default=32)
    parser.add_argument("--workers", type=int, default=3)
    parser.add_argument("--seed", type=int, default=20191107)
    parser.add_argument("--time-limit", type=float, default=600.0, help="s, each of load, verify")
    args = parser.parse_args(argv)
    report, _ = run_load(
        requests=args.requests,
        concurrency=args.concurrency,
        workers=args.workers,
        seed=args.seed,
        time_limit=args.time_limit,
    )
    print(report.summary())
    return 0 if not report.failures else 1


if __name__ == "__main__":
    sys.exit(main())
