"""Memory known before the work and bounded: the estimate bounds the measured peak, the
Monte Carlo no longer grows with its samples, and the process limit fails a request, not
the server."""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

import planner
from service.contract.requests import PlanRequest
from service.planning.encoding import check_response_size
from service.planning.pipeline import RESPONSE_MEMORY_FACTOR
from service.planning.problems import bounds, problem
from service.runtime.memory import memory_bound
from service.settings import Settings

from .load import REPO, run_server

ARM = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "holonomy": {"form": "48"},
}
CHAINED = {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1]}
HEAVIEST = ARM | {"duration": 5.0, "feedback": {"rate": 10_000}, "robustness": {"samples": 256}}
"""The issue's request: 27.7 s of estimated CPU (of 30), 4.1 GiB before the Monte Carlo
ran in batches."""

_MEASURE = textwrap.dedent(
    """
    import json, sys
    from pydantic import TypeAdapter
    import planner
    from service.contract.requests import PlanRequest
    from service.planning import pipeline
    from service.planning.identity import plan_id, request_json
    from service.settings import Settings

    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) * 1024

    settings = Settings(max_cost=1e12, max_plan_memory=2**40, max_response_bytes=2**31)
    parse = TypeAdapter(PlanRequest).validate_python
    request = json.loads(sys.argv[1])
    warm = {k: v for k, v in request.items() if k not in ("feedback", "robustness")}
    warm |= {"duration": 1.0, "sample_rate": 10.0}
    if "feedback" in request or "robustness" in request:
        warm |= {"feedback": {}, "robustness": {"samples": 1}}
    r = parse(warm)
    pipeline.plan_request(r, settings, plan_id(r, request_json(r)))
    open("/proc/self/clear_refs", "w").write("5")  # the peak (VmHWM) from here
    rest = status("VmRSS:")
    r = parse(request)
    body = pipeline.plan_request(r, settings, plan_id(r, request_json(r))).body
    print(json.dumps({"peak": status("VmHWM:") - rest, "body": len(body)}))
    """
)


def _measured_peak(request: dict[str, Any]) -> dict[str, int]:
    """Growth of the peak resident set of a warm process answering ``request``, bytes."""
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, json.dumps(request)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    result: dict[str, int] = json.loads(out.stdout.splitlines()[-1])
    return result


def _estimate(request: dict[str, Any]) -> float:
    """The service's memory estimate of ``request`` (planner + response), bytes."""
    from pydantic import TypeAdapter

    settings = Settings(max_cost=1e12, max_plan_memory=2**40, max_response_bytes=2**31)
    model = TypeAdapter(PlanRequest).validate_python(request)
    cost = planner.check_problem(problem(model), bounds(settings))
    rate = model.feedback.rate if model.feedback is not None else 1000.0
    tracked = model.feedback is not None or model.robustness is not None
    assert model.duration is not None
    body = check_response_size(
        model.system,
        planner.sample_count(model.duration, model.sample_rate),
        settings,
        int(model.duration * rate + 1) if tracked else 0,
    )
    return cost.memory_total + RESPONSE_MEMORY_FACTOR * body


@pytest.mark.parametrize(
    "request_body",
    [
        HEAVIEST,
        CHAINED | {"duration": 5.0, "feedback": {"rate": 10_000}, "robustness": {"samples": 64}},
        ARM | {"duration": 9.99, "sample_rate": 10_000},
        CHAINED | {"duration": 9.99, "sample_rate": 10_000},
        ARM | {"duration": 5.0, "sample_rate": 10_000, "feedback": {"rate": 10_000}},
    ],
    ids=["arm-mc256-10kHz", "chained-mc64-10kHz", "arm-100k", "chained-100k", "arm-50k-10kHz"],
)
def test_the_estimate_bounds_the_measured_peak(request_body: dict[str, Any]) -> None:
    """Each of the heaviest kinds of request, measured alone in a warm process: its peak
    growth is under its estimate, and not absurdly far under (within 4x)."""
    measured = _measured_peak(request_body)
    estimate = _estimate(request_body)
    assert measured["peak"] <= estimate, (measured, estimate)
    assert estimate <= 4 * measured["peak"] + 64 * 2**20, (measured, estimate)


def test_the_monte_carlo_does_not_grow_with_its_samples() -> None:
    """128 samples at 20,000 control steps need no more than 8 (held whole, their
    trajectories were 128 x 20,001 x 14 x 8 x 2 B = 573 MB; a batch is 64 MiB)."""
    base = ARM | {"duration": 2.0, "feedback": {"rate": 10_000}}
    few = _measured_peak(base | {"robustness": {"samples": 8}})["peak"]
    many = _measured_peak(base | {"robustness": {"samples": 128}})["peak"]
    assert many <= few + 80 * 2**20, (few, many)


def test_a_request_over_the_memory_budget_is_refused_before_any_work() -> None:
    settings = Settings(max_plan_memory=64 * 2**20)
    from fastapi.testclient import TestClient

    from service.app import create_app

    with TestClient(create_app(settings)) as client:
        response = client.post("/plan", json=HEAVIEST)
    assert response.status_code == 422, response.text[:300]
    error = response.json()
    assert error["code"] == "too_expensive"
    assert error["argument"] == "feedback.rate"
    assert "MiB of memory" in error["detail"] and "64 MiB" in error["detail"]


def test_the_process_limit_fails_the_request_not_the_server(tmp_path: Path) -> None:
    """A limit below what a request needs (the estimate turned off): 503 out_of_memory,
    and the same worker goes on serving."""
    env = {
        "HOLOPLAN_MEMORY_LIMIT": str(600 * 2**20),
        "HOLOPLAN_MAX_PLAN_MEMORY": str(2**40),
        "HOLOPLAN_MAX_RESPONSE_BYTES": str(2**31),
        "HOLOPLAN_MAX_COST": "1e12",
        "HOLOPLAN_PLANNING_WORKERS": "1",
        "HOLOPLAN_REQUEST_TIMEOUT": "120",
    }
    with run_server(tmp_path, store=tmp_path / "store", workers=1, env=env) as server:
        huge = ARM | {"duration": 30.0, "sample_rate": 1000, "feedback": {"rate": 10_000}}
        response = httpx.post(f"{server.url}/plan", json=huge, timeout=180)
        assert response.status_code == 503, response.text[:300]
        assert response.json()["code"] == "out_of_memory"
        assert int(response.headers["retry-after"]) >= 1
        assert httpx.get(f"{server.url}/healthz", timeout=5).status_code == 200
        small = httpx.post(f"{server.url}/plan", json=ARM | {"duration": 3.0}, timeout=60)
        assert small.status_code == 200
        assert server.proc.poll() is None
    assert "out of memory" in server.log_path.read_text()


def _tree(pid: int) -> list[int]:
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except FileNotFoundError:
        return []
    return [pid, *(p for child in children for p in _tree(int(child)))]


def _rss(pid: int) -> int:
    """VmRSS of ``pid`` and its descendants, bytes."""
    total = 0
    for p in _tree(pid):
        with contextlib.suppress(FileNotFoundError):
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
    return total


MEMORY_HEAVIEST = ARM | {"duration": 5.0, "feedback": {"rate": 10_000}}
"""The largest memory estimate the defaults accept among the kinds measured above
(359 MiB of 512: 50,000 control steps and a 50 MB body); a Monte Carlo adds CPU,
not memory."""
BIG = ARM | {"duration": 9.99, "sample_rate": 10_000}
"""A 36.7 MB plan to GET."""


def test_two_heaviest_plans_and_60_stalled_readers_stay_under_the_bound(tmp_path: Path) -> None:
    """The issue's case: the server (default settings, one process, its 2 planning
    workers) runs two of the heaviest requests while 60 clients GET a 36.7 MB plan and
    read nothing. Its resident set stays under the documented bound (memory_bound, the
    process limit) and under rest + the two estimates + 60 x (chunk + buffers)."""
    env = {"HOLOPLAN_PLANNING_WORKERS": "2", "HOLOPLAN_FIRST_BYTE_TIMEOUT": "30"}
    settings = Settings(planning_workers=2)
    with run_server(tmp_path, store=tmp_path / "store", workers=1, env=env) as server:
        host, port = server.url.removeprefix("http://").split(":")
        big = httpx.post(f"{server.url}/plan", json=BIG, timeout=120)
        assert big.status_code == 200
        pid = big.json()["id"]
        rest = _rss(server.proc.pid)
        sockets = []
        for _ in range(60):
            s = socket.create_connection((host, int(port)))
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
            s.sendall(f"GET /plans/{pid} HTTP/1.1\r\nHost: test\r\n\r\n".encode())
            sockets.append(s)
        answers: list[int] = []

        def post(k: int) -> None:
            body = MEMORY_HEAVIEST | {"goal": {"x": 1, "y": 1, "theta": 1e-6 * (k + 1)}}
            answers.append(httpx.post(f"{server.url}/plan", json=body, timeout=120).status_code)

        threads = [threading.Thread(target=post, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        peak, health = rest, []
        while any(t.is_alive() for t in threads):
            peak = max(peak, _rss(server.proc.pid))
            start = time.monotonic()
            assert httpx.get(f"{server.url}/healthz", timeout=10).status_code == 200
            health.append(time.monotonic() - start)
            time.sleep(0.05)
        for t in threads:
            t.join()
        peak = max(peak, _rss(server.proc.pid))
        for s in sockets:
            s.close()
    assert answers == [200, 200]
    bound = memory_bound(settings)
    tight = rest + 2 * _estimate(MEMORY_HEAVIEST) + 60 * 2 * 2**20
    print(
        f"\nRSS {rest / 2**20:.0f} -> peak {peak / 2**20:.0f} MiB; documented bound "
        f"{bound / 2**20:.0f} MiB, rest + estimates {tight / 2**20:.0f} MiB; /healthz max "
        f"{max(health) * 1e3:.0f} ms over {len(health)}"
    )
    assert peak < bound
    assert peak < tight
    assert max(health) < 1.0
