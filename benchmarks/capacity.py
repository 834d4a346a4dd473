"""The HTTP service's capacity under its default settings: the load issue's measurements.

1. :func:`concurrency_sweep`: distinct chained POST /plan at concurrency 1..32 with the
   asyncio client of :mod:`benchmarks.load`: statuses, median and p99, and whether every
   request was answered 200 within the deadline.
2. :func:`goodput`: validated distinct chained plans per second at 8 connections, by
   ``wrk`` with ``wrk_distinct.lua`` (every body distinct, responses counted by status).
3. :func:`healthz` on the current tree and on :func:`baseline_tree` (the service at
   :data:`BASELINE_REVISION`, exported with ``git archive``), ``wrk`` at 8 connections.
4. :func:`overload`: a burst of heavy arm plans (feedback and an 8-sample Monte Carlo),
   all at once, while a separate process probes /healthz every 20 ms; then refused
   requests retried after their Retry-After, and every plan answered 200 read back.

Every server is ``python -m service`` with the service's defaults (no HOLOPLAN_WORKERS or
HOLOPLAN_PLANNING_WORKERS: as many worker processes and planning threads as CPUs, a
queue of 128 per process); the overload server raises only the store's size bound, so
that its plans (2.3 MB each) are not evicted before they are read back. :func:`section`
writes the report's "Capacity" section.
"""

from __future__ import annotations

import asyncio
import copy
import hashlib
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks import load
from benchmarks.cases import Case
from benchmarks.server import REPO, Server, Usage
from benchmarks.service_load import DistinctBodies
from benchmarks.timing import percentile, summarize

DEADLINE_S = 30.0
"""The service's default request_timeout: a plan answered later has failed."""
WRK_SCRIPT = "benchmarks/wrk_distinct.lua"
"""The goodput run's wrk script, relative to the repository (wrk runs there)."""
WRK_BASE = 100_000_000
"""Offset of the wrk script's body counter: its bodies never repeat the Python client's
(:data:`benchmarks.service_load.GOAL_STEP` times a serial far below this)."""
BASELINE_REVISION = "6c83d3b33999fe7d655ebb95e6620b4bcfe7f6a8"
"""The service as it was when the load issue's work started."""
HEAVY_REQUEST: dict[str, Any] = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "duration": 3.0,
    "holonomy": {"form": "48"},
    "feedback": {},
    "robustness": {"samples": 8},
}
"""The overload's request: the Section 4 arm with feedback gains and a Monte Carlo."""
HEAVY_STEP = 1e-6
"""Added to the heavy request's goal x per request (each one distinct), m."""
PROBE_INTERVAL_S = 0.02
"""Period of the /healthz probe during the overload."""
OVERLOAD_STORE_BYTES = 8 * 2**30
"""HOLOPLAN_STORE_MAX_BYTES of the overload server: above what its plans take."""
RETRY_SAMPLE = 20
"""Refused requests retried after their Retry-After."""
RETRY_ROUNDS = 3
"""Attempts per retried request (each after the Retry-After of the last refusal)."""
READ_BACK_CONNECTIONS = 4
"""Connections that read the stored plans back."""
_ID = re.compile(rb'"id":"([0-9a-f]{64})"')


@dataclass(frozen=True)
class Counts:
    """Sizes of one mode's capacity runs."""

    levels: tuple[int, ...] = (1, 4, 8, 16, 32)
    per_level: int = 300
    """Requests per concurrency: at least this many, and ``per_connection`` each."""
    per_connection: int = 25
    level_seconds: float = 60.0
    """Wall-time bound of one concurrency's run, s."""
    warmup: int = 20
    goodput_seconds: int = 10
    healthz_seconds: int = 8
    overload: int = 400


FULL = Counts()
QUICK = Counts(
    per_level=24,
    per_connection=3,
    level_seconds=20.0,
    warmup=8,
    goodput_seconds=3,
    healthz_seconds=2,
    overload=40,
)


def _server_info(server: Server) -> dict[str, Any]:
    reply, _ = load.fetch(server.port, "GET", "/healthz")
    health = json.loads(reply.body)
    return {
        "workers": server.workers,
        "default_workers": server.default_workers,
        "env": {k: v for k, v in server.extra_env.items()},
        "startup_seconds": server.startup_seconds,
        "healthz": health,
    }


# -- 1. concurrency sweep ---------------------------------------------------------------


def concurrency_sweep(server: Server, case: Case, counts: Counts) -> list[dict[str, Any]]:
    """Distinct POST /plan of ``case`` at each concurrency (closed loop, keep-alive)."""
    distinct = DistinctBodies(case)
    load.run(server.port, distinct.make(), concurrency=2, count=counts.warmup, seconds=30.0)
    rows = []
    for c in counts.levels:
        n = max(counts.per_level, counts.per_connection * c)
        usage = Usage(server)
        run = load.run(
            server.port,
            distinct.make(),
            concurrency=c,
            count=n,
            seconds=counts.level_seconds,
            timeout=DEADLINE_S + 10.0,
            count_errors=True,
        )
        lat = sorted(run.pop("latencies_in_order"))
        in_time = sum(1 for x in lat if x <= DEADLINE_S)
        ok = run["statuses"].get("200", 0)
        run |= usage.done()
        run["max"] = lat[-1] if lat else float("nan")
        run["all_ok_in_deadline"] = bool(
            run["sent"] and ok == run["sent"] and in_time == len(lat) and not run["errors"]
        )
        run["served_share"] = min(ok, in_time) / max(run["sent"], 1)
        rows.append(run)
    return rows


# -- 2. goodput ---------------------------------------------------------------------------


def goodput(
    server: Server, *, seconds: int, ipopt_seconds: float, connections: int = 8
) -> dict[str, Any]:
    """Validated distinct chained plans per second by wrk at ``connections``, and that
    rate times one IPOPT solve (plans per IPOPT-solve time)."""
    args = [
        "-t1",
        f"-c{connections}",
        f"-d{seconds}s",
        "--timeout",
        f"{DEADLINE_S:g}s",
        "-s",
        WRK_SCRIPT,
        f"{server.url}/plan",
        "--",
        str(WRK_BASE),
    ]
    usage = Usage(server)
    command, out = load.wrk(args, seconds)
    line = next((x for x in out.splitlines() if x.startswith("HOLOPLAN-WRK ")), None)
    if line is None:
        raise RuntimeError(f"wrk_distinct.lua printed no result: {out[-500:]}")
    counted = json.loads(line.split(" ", 1)[1])
    wall = counted["duration_us"] / 1e6
    plans = counted["validated"] / wall if wall > 0 else float("nan")
    return {
        "command": command.replace(f":{server.port}/", ":PORT/"),
        "connections": connections,
        "seconds": seconds,
        "wrk": counted,
        "summary": load.wrk_summary(out),
        "plans_per_second": plans,
        "ipopt_seconds": ipopt_seconds,
        "plans_per_ipopt_solve": plans * ipopt_seconds,
        **usage.done(),
    }


# -- 3. /healthz, current and baseline ----------------------------------------------------


def healthz(server: Server, *, seconds: int, connections: int = 8) -> dict[str, Any]:
    """GET /healthz by ``wrk -t1 -c<connections> -d<seconds>s --latency``."""
    usage = Usage(server)
    args = ["-t1", f"-c{connections}", f"-d{seconds}s", "--latency", f"{server.url}/healthz"]
    command, out = load.wrk(args, seconds)
    return {
        "command": command.replace(f":{server.port}/", ":PORT/"),
        "connections": connections,
        "seconds": seconds,
        **load.wrk_summary(out),
        **usage.done(),
    }


def baseline_tree(revision: str = BASELINE_REVISION) -> Path | str:
    """The repository at ``revision`` (``git archive | tar -x``) in a directory of the
    temporary directory, or why not (a revision the clone lacks).

    The export is kept between runs (marked complete by a file naming the revision) so
    that its numba cache, beside its sources, is warm after the first run: a cold one
    compiles every kernel at startup (~20 s here).
    """
    has = subprocess.run(
        ["git", "cat-file", "-e", f"{revision}^{{commit}}"], cwd=REPO, capture_output=True
    )
    if has.returncode != 0:
        return f"revision {revision[:12]} is not in this clone (shallow?)"
    dest = Path(tempfile.gettempdir()) / f"holoplan-baseline-{revision[:12]}"
    marker = dest / ".holoplan-export"
    if marker.is_file() and marker.read_text() == revision:
        return dest
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    archive = subprocess.Popen(["git", "archive", revision], cwd=REPO, stdout=subprocess.PIPE)
    untar = subprocess.run(["tar", "-x", "-C", str(dest)], stdin=archive.stdout, check=False)
    assert archive.stdout is not None
    archive.stdout.close()
    if archive.wait() != 0 or untar.returncode != 0:
        return f"git archive {revision[:12]} | tar -x failed"
    marker.write_text(revision)
    return dest


def baseline_healthz(*, seconds: int, revision: str = BASELINE_REVISION) -> dict[str, Any]:
    """:func:`healthz` of ``python -m service`` at ``revision``, one worker (its default),
    its own ``planner`` and ``service`` first on the path; ``skipped`` if impossible."""
    tree = baseline_tree(revision)
    if isinstance(tree, str):
        return {"revision": revision, "skipped": tree}
    env = {"PYTHONPATH": str(tree)}
    with Server(workers=1, env=env, cwd=tree) as server:
        info = _server_info(server)
        info["cwd"] = str(tree)
        # the tree at the revision answers /healthz without the planning load
        info["verified"] = "planning" not in info["healthz"]
        result = healthz(server, seconds=seconds)
    out = {"revision": revision, "server": info, **result}
    if not info["verified"]:
        out["skipped"] = "its /healthz has the new planning field: not the baseline's code"
    return out


# -- 4. overload ------------------------------------------------------------------------


def heavy_body(k: int) -> bytes:
    """The ``k``-th distinct heavy request."""
    value = copy.deepcopy(HEAVY_REQUEST)
    value["goal"]["x"] = 1 + k * HEAVY_STEP
    return json.dumps(value, separators=(",", ":")).encode()


def _answer(reply: load.Reply, latency: float, at: float) -> dict[str, Any]:
    """What is kept of one answer: status, error code, Retry-After, body hash and id."""
    out: dict[str, Any] = {"status": reply.status, "latency": latency, "at": at}
    if reply.status == 200:
        m = _ID.search(reply.body)
        out["id"] = m[1].decode() if m else None
        out["sha256"] = hashlib.sha256(reply.body).hexdigest()
        out["stored"] = b'"log_url":null' not in reply.body
        return out
    try:
        out["code"] = json.loads(reply.body).get("code")
    except (ValueError, AttributeError):
        out["code"] = None
        out["body"] = reply.body[:120].decode("latin-1")
    retry = reply.headers.get("retry-after")
    out["retry_after"] = retry
    out["retry_after_ok"] = retry is not None and retry.isdigit() and int(retry) >= 1
    return out


async def _post(port: int, body: bytes, t0: float) -> dict[str, Any]:
    """One POST /plan on a fresh connection, as :func:`_answer` (or its failure)."""
    conn = load.Connection(port)
    start = time.perf_counter()
    try:
        await conn.open()
        reply = await asyncio.wait_for(conn.send("POST", "/plan", body), DEADLINE_S + 30.0)
        return _answer(reply, time.perf_counter() - start, start - t0)
    except (OSError, EOFError, TimeoutError, RuntimeError, ValueError, load.LIMIT) as exc:
        return {"status": None, "error": type(exc).__name__, "latency": time.perf_counter() - start}
    finally:
        await conn.close()


async def _retry(port: int, body: bytes, refused: dict[str, Any], t0: float) -> dict[str, Any]:
    """Wait the refusal's Retry-After and post again, up to :data:`RETRY_ROUNDS` times."""
    attempts = []
    answer = refused
    for _ in range(RETRY_ROUNDS):
        if not _is_busy(answer) or not answer.get("retry_after_ok"):
            break
        await asyncio.sleep(int(answer["retry_after"]))
        answer = await _post(port, body, t0)
        attempts.append(answer)
        if answer["status"] == 200:
            break
    return {
        "first_retry_after": refused.get("retry_after"),
        "attempts": attempts,
        "served": answer["status"] == 200,
        "rounds": len(attempts),
    }


async def _burst(port: int, n: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]], float]:
    """``n`` heavy POSTs at once, each on its own connection (``n`` tasks); the first
    :data:`RETRY_SAMPLE` refused ones retried (each as soon as it is refused)."""
    bodies = [heavy_body(k) for k in range(n)]
    retries: list[asyncio.Task[dict[str, Any]]] = []
    t0 = time.perf_counter()

    async def one(k: int) -> dict[str, Any]:
        answer = await _post(port, bodies[k], t0)
        if _is_busy(answer) and len(retries) < RETRY_SAMPLE:
            retries.append(asyncio.create_task(_retry(port, bodies[k], answer, t0)))
        return answer

    answers = await asyncio.gather(*(one(k) for k in range(n)))
    wall = time.perf_counter() - t0
    retried = list(await asyncio.gather(*retries))
    return list(answers), retried, wall


async def _read_back(port: int, plans: list[dict[str, Any]]) -> dict[str, int]:
    """GET /plans/{id} of every plan answered 200: same bytes, other bytes, or not."""
    counts = {"checked": 0, "same": 0, "different": 0, "missing": 0, "not_stored": 0}
    queue = list(plans)

    async def reader() -> None:
        conn = load.Connection(port)
        await conn.open()
        try:
            while queue:
                plan = queue.pop()
                counts["checked"] += 1
                if not plan.get("stored", True) or plan.get("id") is None:
                    counts["not_stored"] += 1
                    continue
                reply = await conn.send("GET", f"/plans/{plan['id']}")
                if reply.status != 200:
                    counts["missing"] += 1
                elif hashlib.sha256(reply.body).hexdigest() == plan["sha256"]:
                    counts["same"] += 1
                else:
                    counts["different"] += 1
        finally:
            await conn.close()

    await asyncio.gather(*(reader() for _ in range(READ_BACK_CONNECTIONS)))
    return counts


def _is_busy(answer: dict[str, Any]) -> bool:
    return answer["status"] == 503 and answer.get("code") == "busy"


def _is_capped(answer: dict[str, Any]) -> bool:
    """503 ``over_capacity``: a connection cap (one client's connections beyond
    HOLOPLAN_MAX_CONNECTIONS_PER_CLIENT, or the process's), refused before its request."""
    return answer["status"] == 503 and answer.get("code") == "over_capacity"


def _probe_summary(probe: dict[str, Any]) -> dict[str, Any]:
    lat = sorted(probe["latencies"])
    return {
        "interval": probe["interval"],
        "probes": len(lat),
        "errors": probe["errors"],
        "p50": percentile(lat, 50),
        "p99": percentile(lat, 99),
        "max": lat[-1] if lat else float("nan"),
        "peak_queued": probe["peaks"]["queued"],
        "peak_running": probe["peaks"]["running"],
    }


def overload(server: Server, n: int) -> dict[str, Any]:
    """:func:`_burst` of ``n`` heavy requests under a /healthz probe (its own process),
    then every plan answered 200 read back."""
    usage = Usage(server)
    probe = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.load", "probe", str(server.port), f"{PROBE_INTERVAL_S}"],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.0)  # the probe's interpreter up and probing before the burst
        answers, retried, wall = asyncio.run(_burst(server.port, n))
        time.sleep(0.5)
    finally:
        out, _ = probe.communicate("\n", timeout=60)
    probed = _probe_summary(json.loads(out.strip().splitlines()[-1]))
    after, _ = load.fetch(server.port, "GET", "/healthz")
    served = [a for a in answers if a["status"] == 200]
    served_retries = [r["attempts"][-1] for r in retried if r["served"]]
    read_back = asyncio.run(_read_back(server.port, served + served_retries))
    busy = [a for a in answers if _is_busy(a)]
    capped = [a for a in answers if _is_capped(a)]
    others: dict[str, int] = {}
    for a in answers:
        if a["status"] != 200 and not _is_busy(a) and not _is_capped(a):
            key = f"{a['status']} {a.get('code') or a.get('error') or a.get('body', '')}"
            others[key] = others.get(key, 0) + 1
    retry_values = sorted(int(a["retry_after"]) for a in busy if a["retry_after_ok"])
    ok_lat = sorted(a["latency"] for a in served)
    refusal_lat = sorted(a["latency"] for a in busy)
    rounds: dict[str, int] = {}
    attempts: dict[str, int] = {}
    for r in retried:
        key = str(r["rounds"]) if r["served"] else "not served"
        rounds[key] = rounds.get(key, 0) + 1
        for a in r["attempts"]:
            key = f"{a['status']} {a.get('code') or a.get('error') or ''}".strip()
            attempts[key] = attempts.get(key, 0) + 1
    return {
        "requests": n,
        "request": json.loads(heavy_body(0)),
        "step": HEAVY_STEP,
        "wall_seconds": wall,
        "ok": len(served),
        "busy": len(busy),
        "other": others,
        "busy_retry_after_ok": sum(1 for a in busy if a["retry_after_ok"]),
        "capped": len(capped),
        "capped_retry_after_ok": sum(1 for a in capped if a["retry_after_ok"]),
        "retry_after": summarize(retry_values).as_dict() if retry_values else None,
        "ok_in_deadline": sum(1 for x in ok_lat if x <= DEADLINE_S),
        "ok_latency": summarize(ok_lat).as_dict() if ok_lat else None,
        "ok_p99": percentile(ok_lat, 99),
        "refusal_latency": summarize(refusal_lat).as_dict() if refusal_lat else None,
        "healthz_probe": probed,
        "healthz_after": json.loads(after.body),
        "retry_sample": RETRY_SAMPLE,
        "retry_rounds_max": RETRY_ROUNDS,
        "retried": len(retried),
        "retried_served": sum(1 for r in retried if r["served"]),
        "retried_served_first_round": sum(1 for r in retried if r["served"] and r["rounds"] == 1),
        "retry_rounds": rounds,
        "retry_first_retry_after": [r["first_retry_after"] for r in retried],
        "retry_attempts": attempts,
        "read_back": read_back,
        **usage.done(),
    }


# -- all of it ------------------------------------------------------------------------------


def measure(case: Case, *, ipopt_seconds: float, counts: Counts) -> dict[str, Any]:
    """Every capacity measurement (see the module docstring); ``ipopt_seconds``: one IPOPT
    solve of ``case`` in this run (the goodput's unit)."""
    out: dict[str, Any] = {"deadline_seconds": DEADLINE_S, "counts": counts.__dict__.copy()}
    have_wrk = shutil.which("wrk") is not None
    with Server(workers=None) as server:
        out["server"] = _server_info(server)
        out["concurrency"] = concurrency_sweep(server, case, counts)
        if have_wrk:
            out["goodput"] = goodput(
                server, seconds=counts.goodput_seconds, ipopt_seconds=ipopt_seconds
            )
            out["healthz"] = {"current": healthz(server, seconds=counts.healthz_seconds)}
        out["plans_stored"] = sum(1 for _ in server.store.rglob("*.plan"))
    if have_wrk:
        out["healthz"]["baseline"] = baseline_healthz(seconds=counts.healthz_seconds)
    else:
        out["goodput"] = {"skipped": "wrk not found"}
        out["healthz"] = {"skipped": "wrk not found"}
    env = {"HOLOPLAN_STORE_MAX_BYTES": str(OVERLOAD_STORE_BYTES)}
    with Server(workers=None, env=env) as server:
        info = _server_info(server)
        out["overload"] = overload(server, counts.overload)
        out["overload"]["server"] = info
    return out


# -- the report's section -------------------------------------------------------------------


def _ms(seconds: float | None) -> str:
    if seconds is None or seconds != seconds:
        return "n/a"
    return f"{seconds * 1e3:.3g} ms" if seconds < 1 else f"{seconds:.3g} s"


def _load(x: dict[str, Any]) -> str:
    """The 1-minute load average before and after a measurement."""
    return f"{x['load_average_before'][0]:.2f} -> {x['load_average_after'][0]:.2f}"


def _cpu(x: dict[str, Any]) -> str:
    return " + ".join(f"{v:.1f}" for v in x["worker_cpu_seconds"].values())


def _skew(x: dict[str, Any], what: str) -> str:
    """A sentence if one worker process did >= 90 % of the server CPU of ``x``."""
    cpu = list(x["worker_cpu_seconds"].values())
    total = sum(cpu)
    if len(cpu) < 2 or total < 0.5 or max(cpu) < 0.9 * total:
        return ""
    return (
        f"{what}: one of the {len(cpu)} worker processes did {max(cpu) / total:.0%} of the "
        "server CPU (its connections, opened at once, were accepted by one process)."
    )


def _statuses(x: dict[str, int]) -> str:
    return ", ".join(f"{k}: {v}" for k, v in x.items()) or "none"


def _server(info: dict[str, Any]) -> str:
    p = info["healthz"].get("planning") or {}
    env = ", ".join(f"`{k}={v}`" for k, v in info["env"].items() if k.startswith("HOLOPLAN_"))
    return (
        f"{info['workers']} worker processes ("
        + ("HOLOPLAN_WORKERS unset, the default" if info["default_workers"] else "set")
        + f"), per process {p.get('workers', '?')} planning workers and a queue of "
        f"{p.get('max_queue', '?')} (its /healthz); "
        + (f"{env} " if env else "no other HOLOPLAN_* setting ")
        + f"(started in {info['startup_seconds']:.1f} s)"
    )


def section(r: dict[str, Any], w: Callable[[str], None]) -> None:
    """The report's "Capacity" section from ``r["capacity"]``."""
    c = r.get("capacity")
    if not c:
        return
    w("## Capacity")
    w("")
    w(
        "The load issue's measurements, on real `python -m service` servers with the "
        f"service's default settings: {_server(c['server'])}; a fresh store each. *load* "
        "is the machine's 1-minute load average before and after each measurement "
        f"({r['meta'].get('cpus', '?')} CPUs; the clients run on the same machine). A "
        f"request answered later than the deadline ({c['deadline_seconds']:g} s, the "
        "default request_timeout) counts as not served."
    )
    w("")
    rows = c["concurrency"]
    w(
        "**Concurrency.** Distinct case A POST /plan (the goal's xi3 raised by 1e-9 per "
        "request, so none is served from the store), closed loop on keep-alive connections "
        "opened 20 ms apart, the asyncio client of `benchmarks/load.py` in the benchmark "
        f"process, after {c['counts']['warmup']} warm-up requests; at each concurrency "
        f"max({c['counts']['per_level']}, {c['counts']['per_connection']} x concurrency) "
        f"requests, at most {c['counts']['level_seconds']:g} s."
    )
    w("")
    w(
        "| concurrency | sent | statuses | errors | median | p99 | max | 200/s | all 200 "
        "in time | worker CPU s | load |"
    )
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    for x in rows:
        w(
            f"| {x['concurrency']} | {x['sent']} | {_statuses(x['statuses'])} | "
            f"{_statuses(x['errors'])} | {_ms(x['p50'])} | {_ms(x['p99'])} | {_ms(x['max'])} "
            f"| {x['ok_per_second']:.1f} | {'yes' if x['all_ok_in_deadline'] else '**no**'} | "
            f"{_cpu(x)} | {_load(x)} |"
        )
    w("")
    g = c.get("goodput", {})
    w(
        "**Goodput.** Validated distinct chained plans per second: `wrk` (one thread, so a "
        "core is left for the server) with `benchmarks/wrk_distinct.lua`, which makes every "
        "body distinct (`goal` [1, 1, 1 + k 1e-9], k from a per-thread offset above the "
        "Python client's counter) and counts responses by status and 200s whose body says "
        '`"passed":true` (validation); plans/s = that count over the run\'s duration, and '
        "times one IPOPT solve of case A (its in-process median in this run)."
    )
    w("")
    if "skipped" in g:
        w(f"Skipped: {g['skipped']}.")
    else:
        errs = g["summary"]["socket_errors"]
        w(
            "| command | statuses | validated | wrk latency p50 / p99 | plans/s | IPOPT solve "
            "| plans per IPOPT solve | worker CPU s | wrk CPU s | load |"
        )
        w("|---|---|---|---|---|---|---|---|---|---|")
        lat = g["wrk"]["latency_us"]
        w(
            f"| `{g['command']}` | {_statuses(g['wrk']['statuses'])}"
            f"{'; socket errors ' + _statuses(errs) if any(errs.values()) else ''}"
            f" | {g['wrk']['validated']} | {_ms(lat['p50'] / 1e6)} / {_ms(lat['p99'] / 1e6)} | "
            f"**{g['plans_per_second']:.1f}** | {_ms(g['ipopt_seconds'])} | "
            f"**{g['plans_per_ipopt_solve']:.3g}** | {_cpu(g)} | "
            f"{g['client_children_cpu_seconds']:.1f} | {_load(g)} |"
        )
        if _skew(g, "Goodput"):
            w("")
            w(_skew(g, "Goodput"))
    w("")
    _healthz_table(c.get("healthz", {}), w)
    _overload_tables(c["overload"], w)


def _healthz_table(h: dict[str, Any], w: Callable[[str], None]) -> None:
    w(
        "**/healthz.** `wrk` at 8 connections on (a) the current tree's server above and "
        "(b) the service at the revision this work started from, exported with `git archive "
        f"{BASELINE_REVISION[:12]} | tar -x` into a directory of the temporary directory "
        "(kept between runs so that its numba cache is warm) and run as `python -m "
        "service` with `PYTHONPATH` and the working directory there (the same venv; its "
        "own `planner` and `service` come first on the path) and `HOLOPLAN_WORKERS=1`, its "
        "default; it is checked to be that code by its /healthz lacking the `planning` "
        "field. The two runs follow each other."
    )
    w("")
    if "skipped" in h:
        w(f"Skipped: {h['skipped']}.")
        w("")
        return
    w(
        "| server | command | requests | req/s | latency p50 / p99 | non-2xx | socket errors "
        "| worker CPU s | wrk CPU s | load |"
    )
    w("|---|---|---|---|---|---|---|---|---|---|")
    base = h.get("baseline", {})
    for name, x in (("(a) current", h["current"]), (f"(b) {BASELINE_REVISION[:7]}", base)):
        if "requests_per_second" not in x:
            w(f"| {name} | n/a: {x.get('skipped', 'not measured')} | | | | | | | | |")
            continue
        lat = x["latency"]
        w(
            f"| {name} | `{x['command']}` | {x['requests']} | **{x['requests_per_second']:.0f}**"
            f" | {_ms(lat.get('p50'))} / {_ms(lat.get('p99'))} | {x['non_2xx']} | "
            f"{_statuses(x['socket_errors'])} | {_cpu(x)} | "
            f"{x['client_children_cpu_seconds']:.1f} | {_load(x)} |"
        )
    w("")
    cur = h["current"]["requests_per_second"]
    line = f"(a) / 1,200 req/s (the issue's figure): {cur / 1200:.2f}"
    if "requests_per_second" in base and "skipped" not in base:
        line = f"(a) / (b): **{cur / base['requests_per_second']:.2f}**; " + line
    elif "skipped" in base:
        line = f"(b) n/a ({base['skipped']}); " + line
    w(f"{line}. {_skew(h['current'], '(a)')}".rstrip())
    w("")


def _overload_tables(o: dict[str, Any], w: Callable[[str], None]) -> None:
    p = o["healthz_probe"]
    w(
        f"**Overload.** {o['requests']} distinct heavy requests (`{json.dumps(o['request'])}`"
        f", the goal's x raised by {o['step']:g} per request) sent at once by the asyncio "
        f"client, {o['requests']} tasks each on its own connection, on a fresh server of "
        f"the default settings but `HOLOPLAN_STORE_MAX_BYTES={OVERLOAD_STORE_BYTES}` (a "
        "response is 2.3 MB; the default 512 MiB bound would evict plans before they are "
        "read back). Meanwhile a separate process (`python -m benchmarks.load probe`, "
        f"blocking sockets) sends GET /healthz every {p['interval'] * 1e3:g} ms on one "
        "keep-alive connection (a failed probe counts with its wait, and reconnects). "
        "Server: " + _server(o["server"]) + "."
    )
    w("")
    ok = o["ok_latency"] or {}
    ra = o["retry_after"] or {}
    refusal = o["refusal_latency"] or {}
    w(
        "| sent | 200 (in time) | 503 busy (Retry-After >= 1) | 503 over_capacity "
        "(Retry-After >= 1) | other | 200 latency median / p99 / max | busy latency median | "
        "Retry-After min-max | burst wall | worker CPU s | load |"
    )
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    w(
        f"| {o['requests']} | {o['ok']} ({o['ok_in_deadline']}) | {o['busy']} "
        f"({o['busy_retry_after_ok']}) | {o.get('capped', 0)} "
        f"({o.get('capped_retry_after_ok', 0)}) | {_statuses(o['other'])} | "
        f"{_ms(ok.get('median'))} / "
        f"{_ms(o['ok_p99'])} / {_ms(ok.get('max'))} | {_ms(refusal.get('median'))} | "
        + (f"{ra['min']:g}-{ra['max']:g} s" if ra else "-")
        + f" | {_ms(o['wall_seconds'])} | {_cpu(o)} | {_load(o)} |"
    )
    w("")
    if _skew(o, "The burst"):
        w(_skew(o, "The burst"))
        w("")
    w("| /healthz probes | failed | p50 | p99 | max | peak queued / running (probed process) |")
    w("|---|---|---|---|---|---|")
    w(
        f"| {p['probes']} | {_statuses(p['errors'])} | {_ms(p['p50'])} | **{_ms(p['p99'])}** |"
        f" {_ms(p['max'])} | {p['peak_queued']} / {p['peak_running']} |"
    )
    w("")
    rb = o["read_back"]
    rounds = ", ".join(f"{k}: {v}" for k, v in sorted(o["retry_rounds"].items())) or "-"
    w(
        f"Retry: the first {o['retry_sample']} requests refused busy (here {o['retried']}) "
        "each wait their Retry-After from the moment they are refused (concurrently, while "
        "the burst is still served) and post again on a fresh connection; refused again, "
        f"they wait the new Retry-After, up to {o['retry_rounds_max']} attempts. Served: "
        f"**{o['retried_served']} of {o['retried']}** ({o['retried_served_first_round']} at "
        f"the first retry; attempts needed: {rounds}; answers to the attempts: "
        f"{_statuses(o.get('retry_attempts', {}))}). Read back (GET /plans/{{id}} of every "
        f"plan answered 200, {READ_BACK_CONNECTIONS} connections, SHA-256 of the bytes): "
        f"{rb['checked']} checked, **{rb['same']} the same**, {rb['different']} different, "
        f"{rb['missing']} missing, {rb['not_stored']} answered without being stored."
    )
    w("")
