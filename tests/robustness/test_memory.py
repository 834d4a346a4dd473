"""Memory known before the work and bounded: the estimate bounds the measured peak, the
Monte Carlo no longer grows with its samples, and the process limit fails a request, not
the server."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import httpx
import pytest

import planner
from service.contract.requests import PlanRequest
from service.planning.encoding import check_response_size
from service.planning.pipeline import RESPONSE_MEMORY_FACTOR
from service.planning.problems import bounds, problem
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
