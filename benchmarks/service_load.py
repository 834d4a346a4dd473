"""The HTTP service under load: latency and throughput, memory, scaling of time and sizes."""

from __future__ import annotations

import dataclasses
import itertools
import json
import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

from benchmarks import load
from benchmarks.cases import Case
from benchmarks.inprocess import validated_plan
from benchmarks.server import Server, cpu_seconds
from benchmarks.timing import summarize, time_once

PLANNING_WORKERS = 32
"""HOLOPLAN_PLANNING_WORKERS of the :func:`throughput` server: at least the highest
concurrency, so that, as before the service queued plans, a request waits for a CPU
instead of being refused 503 busy; kept so that these runs compare with earlier reports.
The default settings (queue included) are measured by :mod:`benchmarks.capacity`."""
GOAL_STEP = 1e-9
"""Added to the goal's xi3 per distinct request: a new plan id, the same work."""
_SERIAL = itertools.count(1)
"""Shared by every DistinctBodies: no two bodies of one run are equal, whatever the case."""


class DistinctBodies:
    """Request bodies of one case that are all different (so none is served from the store)."""

    def __init__(self, case: Case, **request: Any) -> None:
        self.case = case
        self.request = request
        self._k: Iterator[int] = _SERIAL

    def next_body(self) -> bytes:
        """A body never sent before by this object."""
        value = self.case.request(goal_offset=GOAL_STEP * next(self._k), **self.request)
        return json.dumps(value, separators=(",", ":")).encode()

    def make(self) -> Callable[[int], load.Request]:
        """A request maker for :func:`load.run`."""
        return lambda _i: ("POST", "/plan", self.next_body())


def _measured_run(
    server: Server,
    make: Callable[[int], load.Request],
    *,
    concurrency: int,
    count: int,
    seconds: float,
    warmup: int,
) -> dict[str, Any]:
    if warmup:
        load.run(server.port, make, concurrency=concurrency, count=warmup, seconds=seconds)
    pids = server.worker_pids()
    before = {p: cpu_seconds(p) for p in pids}
    client = time.process_time()
    result = load.run(server.port, make, concurrency=concurrency, count=count, seconds=seconds)
    result.pop("latencies_in_order")
    result["worker_cpu_seconds"] = {str(p): cpu_seconds(p) - before[p] for p in pids}
    result["client_cpu_seconds"] = time.process_time() - client
    return result


def throughput(
    case: Case,
    arm: Case | None,
    *,
    workers: int,
    levels: tuple[int, ...],
    bounds: dict[str, tuple[int, float]],
    warmup: int,
) -> dict[str, Any]:
    """GET /healthz, POST /plan identical (cached) and distinct, at each concurrency."""
    out: dict[str, Any] = {
        "workers": workers,
        "planning_workers": PLANNING_WORKERS,
        "log_level": "info",
        "levels": list(levels),
        "bounds": {k: list(v) for k, v in bounds.items()},
        "runs": [],
    }
    cached_body = json.dumps(case.request(), separators=(",", ":")).encode()
    distinct = DistinctBodies(case)
    env = {"HOLOPLAN_PLANNING_WORKERS": str(PLANNING_WORKERS)}
    with Server(workers=workers, env=env) as server:
        out["startup_seconds"] = server.startup_seconds
        out["memory_at_start_kib"] = {str(k): v for k, v in server.memory().items()}
        load.fetch(server.port, "POST", "/plan", cached_body)  # store it
        workloads: list[tuple[str, Callable[[int], load.Request]]] = [
            ("healthz", lambda _i: ("GET", "/healthz", None)),
            ("plan_cached", lambda _i: ("POST", "/plan", cached_body)),
            ("plan_distinct", distinct.make()),
        ]
        for c in levels:
            for name, make in workloads:
                count, seconds = bounds[name]
                run = _measured_run(
                    server,
                    make,
                    concurrency=c,
                    count=count,
                    seconds=seconds,
                    warmup=min(warmup, count),
                )
                run["workload"] = name
                out["runs"].append(run)
        if arm is not None:
            count, seconds = bounds["arm_distinct"]
            run = _measured_run(
                server,
                DistinctBodies(arm).make(),
                concurrency=1,
                count=count,
                seconds=seconds,
                warmup=1,
            )
            run["workload"] = "arm_distinct"
            out["runs"].append(run)
        out["memory_at_end_kib"] = {str(k): v for k, v in server.memory().items()}
        out["plans_stored"] = sum(1 for _ in server.store.rglob("*.plan"))
    return out


def paired_latency(
    case: Case,
    *,
    workers: int,
    rounds: int,
    per_round: int,
    ipopt: Callable[[], object] | None = None,
) -> dict[str, Any]:
    """POST /plan (distinct, concurrency 1) against the in-process validated plan, paired.

    Each round times ``per_round`` in-process validated plans, ``per_round`` distinct
    POSTs back to back and (with ``ipopt``, one IPOPT solve of the same case) one IPOPT
    solve; the ratios of the medians (POST / in-process, POST / IPOPT) are taken per round.
    """
    distinct = DistinctBodies(case)
    http: list[float] = []
    local: list[float] = []
    solves: list[float] = []
    ratios: list[float] = []
    over_ipopt: list[float] = []
    with Server(workers=workers) as server:
        for _ in range(3 * workers):  # warm-up both paths (every worker's first call)
            validated_plan(case)
            load.fetch(server.port, "POST", "/plan", distinct.next_body())
        if ipopt is not None:
            ipopt()
        conn_port = server.port
        for _ in range(rounds):
            a = [time_once(lambda: validated_plan(case))[0] for _ in range(per_round)]
            b = []
            for _ in range(per_round):
                reply, seconds = load.fetch(conn_port, "POST", "/plan", distinct.next_body())
                if reply.status != 200:
                    raise RuntimeError(f"POST /plan answered {reply.status}: {reply.body[:200]!r}")
                b.append(seconds)
            local += a
            http += b
            ratios.append(statistics.median(b) / statistics.median(a))
            if ipopt is not None:
                solve = time_once(ipopt)[0]
                solves.append(solve)
                over_ipopt.append(statistics.median(b) / solve)
    out: dict[str, Any] = {
        "case": case.name,
        "workers": workers,
        "rounds": rounds,
        "per_round": per_round,
        "note": "each POST on a fresh loopback connection; the connect is not timed",
        "in_process_validated": summarize(local).as_dict(),
        "http_post_distinct": summarize(http).as_dict(),
        "ratio_http_over_in_process": summarize(ratios).as_dict(),
        "samples": {"in_process": local, "http": http, "ratios": ratios},
    }
    if ipopt is not None:
        out["ipopt_solve"] = summarize(solves).as_dict()
        out["ratio_http_over_ipopt"] = summarize(over_ipopt).as_dict()
        out["samples"] |= {"ipopt": solves, "ratios_over_ipopt": over_ipopt}
    return out


def memory(
    case: Case, *, plans: int, warmup: int, concurrency: int, seconds: float
) -> dict[str, Any]:
    """Peak RSS of a single-worker server after ``plans`` distinct plans."""
    distinct = DistinctBodies(case)
    with Server(workers=1) as server:
        (pid,) = server.worker_pids()
        at_start = server.memory()[pid]
        load.run(
            server.port, distinct.make(), concurrency=1, count=warmup, seconds=seconds, stagger=0.0
        )
        after_warmup = server.memory()[pid]
        run = load.run(
            server.port, distinct.make(), concurrency=concurrency, count=plans, seconds=seconds
        )
        after = server.memory()[pid]
        order = run.pop("latencies_in_order")
        head = order[: max(1, len(order) // 10)]
        tail = order[-max(1, len(order) // 10) :]
        stored = sum(1 for _ in server.store.rglob("*.plan"))
        probe = [
            load.fetch(server.port, "POST", "/plan", distinct.next_body())[1] for _ in range(20)
        ]
    return {
        "workers": 1,
        "plans": run["requests"],
        "statuses": run["statuses"],
        "concurrency": concurrency,
        "rss_kib_at_start": at_start["VmRSS"],
        "rss_kib_after_warmup": after_warmup["VmRSS"],
        "rss_kib_after_plans": after["VmRSS"],
        "peak_rss_kib_after_plans": after["VmHWM"],
        "plans_in_store": stored,
        "latency_during": run["latency"],
        "latency_first_tenth": summarize(head).as_dict(),
        "latency_last_tenth": summarize(tail).as_dict(),
        "latency_after_c1": summarize(probe).as_dict(),
    }


def scaling(
    case: Case,
    *,
    rates: tuple[float, ...],
    durations: tuple[float, ...],
    base_rate: float,
    reps: int,
) -> dict[str, Any]:
    """Time, response size and log size against sample rate (at the case's duration) and
    duration (at ``base_rate``)."""
    points = [("rate", case.duration, r) for r in rates]
    points += [("duration", d, base_rate) for d in durations]
    rows = []
    with Server(workers=2) as server:
        for sweep, duration, rate in points:
            variant = dataclasses.replace(case, duration=duration)
            distinct = DistinctBodies(variant, sample_rate=rate)
            validated_plan(variant, rate)
            local = [
                time_once(lambda v=variant, r=rate: validated_plan(v, r))[0] for _ in range(reps)
            ]
            planned = variant.plan()
            chained = getattr(planned, "chained", planned)
            sampling = [
                time_once(lambda p=planned, c=chained, r=rate: p.evaluate(c.sample_times(r)))[0]
                for _ in range(reps)
            ]
            load.fetch(server.port, "POST", "/plan", distinct.next_body())  # warm-up
            http, sizes, logs, log_times = [], [], [], []
            samples = 0
            for _ in range(reps):
                reply, seconds = load.fetch(server.port, "POST", "/plan", distinct.next_body())
                if reply.status != 200:
                    raise RuntimeError(f"POST /plan answered {reply.status}: {reply.body[:300]!r}")
                http.append(seconds)
                sizes.append(len(reply.body))
                body = json.loads(reply.body)
                samples = len(body["trajectory"]["t"])
                log, log_seconds = load.fetch(server.port, "GET", body["log_url"])
                logs.append(len(log.body))
                log_times.append(log_seconds)
            rows.append(
                {
                    "sweep": sweep,
                    "duration": duration,
                    "sample_rate": rate,
                    "samples": samples,
                    "in_process_validated": summarize(local).as_dict(),
                    "in_process_sample": summarize(sampling).as_dict(),
                    "http_post": summarize(http).as_dict(),
                    "response_bytes": int(statistics.median(sizes)),
                    "log_bytes": int(statistics.median(logs)),
                    "log_get": summarize(log_times).as_dict(),
                }
            )
    return {"case": case.name, "reps": reps, "workers": 2, "rows": rows}
