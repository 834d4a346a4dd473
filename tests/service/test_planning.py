"""service.planning is a mapping: request -> Problem, Solution -> response model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import TypeAdapter

from planner import (
    Arm,
    ArmLimits,
    ArmProblem,
    ChainedProblem,
    Circle,
    Holonomy,
    JointPose,
    TaskPose,
)
from service import contract as schemas
from service.planning import bounds, plan_id, plan_request, problem
from service.settings import Settings

REQUESTS = TypeAdapter(schemas.PlanRequest)


def _request(data: dict[str, object]) -> schemas.ChainedFormRequest | schemas.ManipulatorRequest:
    parsed = REQUESTS.validate_python(data)
    assert isinstance(parsed, schemas.ChainedFormRequest | schemas.ManipulatorRequest)
    return parsed


def test_chained_request_keeps_not_given_as_none() -> None:
    p = problem(_request({"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1]}))
    assert p.start == (0, 0, 0) and p.goal == (1, 1, 1)
    assert isinstance(p, ChainedProblem) and p.duration is None
    assert p.holonomy == Holonomy() and p.ratio is None and p.phase_order is None
    assert p.limits is None and p.select is None and not p.refine


def test_arm_request_maps_every_field() -> None:
    data = {
        "system": "manipulator",
        "start": {"x": 0.1, "y": 0.2, "theta": 0.3},
        "goal": {"q": [1.0, 0.5, -0.2]},
        "duration": 2.5,
        "holonomy": {"form": "48", "sign": "lower"},
        "phase_order": ["xi2", "xi1", "xi3"],
        "limits": {"tau1_max": 20, "enforce": False},
        "obstacles": [{"type": "circle", "center": [1.6, 0.1], "radius": 0.08}],
        "clearance_margin": 0.01,
        "elbow": "down",
        "theta_margin": 0.05,
        "chart_rotation": "auto",
        "sample_rate": 10.0,
        "validation": {"rtol": 1e-10, "atol": 1e-11, "tolerance": 1e-5},
    }
    p = problem(_request(data))
    assert isinstance(p, ArmProblem)
    assert p.start == TaskPose(0.1, 0.2, 0.3)
    assert p.goal == JointPose((1.0, 0.5, -0.2))
    assert p.arm == Arm()
    assert p.holonomy == Holonomy(form="48", sign="lower")
    assert p.phase_order == ("xi2", "xi1", "xi3")
    assert p.limits == ArmLimits(tau1_max=20, enforce=False)
    assert p.obstacles == (Circle(center=(1.6, 0.1), radius=0.08),)
    assert (p.clearance_margin, p.elbow, p.theta_margin) == (0.01, "down", 0.05)
    assert (p.chart_rotation, p.sample_rate, p.duration) == ("auto", 10.0, 2.5)
    assert (p.validation.rtol, p.validation.atol, p.validation.tolerance) == (1e-10, 1e-11, 1e-5)


def test_bounds_come_from_the_settings(tmp_path: Path) -> None:
    settings = Settings(store_path=tmp_path, max_duration=10.0, max_samples=77, max_input=5.0)
    b = bounds(settings)
    assert (b.max_duration, b.max_samples, b.max_input) == (10.0, 77, 5.0)
    assert (b.min_duration, b.max_sample_rate) == (settings.min_duration, settings.max_sample_rate)


@pytest.mark.parametrize(
    "data",
    [
        {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0},
        {
            "system": "manipulator",
            "start": {"x": 0, "y": 0, "theta": 0},
            "goal": {"x": 1, "y": 1, "theta": 0},
            "duration": 3.0,
            "sample_rate": 20.0,
        },
    ],
)
def test_response_is_the_model_and_its_bytes_are_deterministic(
    tmp_path: Path, data: dict[str, object]
) -> None:
    settings = Settings(store_path=tmp_path)
    request = _request(data)
    pid = plan_id(request)
    first, second = plan_request(request, settings, pid), plan_request(request, settings, pid)
    assert first.body == second.body
    assert first.log() == second.log()
    model = TypeAdapter(schemas.PlanResponse).validate_json(first.body)  # the contract
    data = first.data()
    assert data == model.model_dump(mode="json")
    assert json.loads(first.body) == data  # plain JSON, any parser
    assert data["id"] == pid and data["log_url"] == f"/plans/{pid}/log.mcap"
    assert json.loads(first.without_log())["log_url"] is None
    # sorted keys, compact: the bytes are canonical
    assert list(data) == sorted(data) and b": " not in first.body and b", " not in first.body
    assert data["trajectory"]["t"] == list(model.trajectory.t)


def test_a_response_over_the_size_bound_is_refused_before_the_work(tmp_path: Path) -> None:
    from .conftest import make_client

    small = 2 * 1024 * 1024
    request = {
        "system": "chained_form",
        "start": [0, 0, 0],
        "goal": [1, 1, 1],
        "duration": 10.0,
        "sample_rate": 10_000.0,
    }
    with make_client(tmp_path / "s", max_response_bytes=small) as client:
        refused = client.post("/plan", json=request)
        assert refused.status_code == 422
        body = refused.json()
        assert (body["code"], body["argument"]) == ("response_too_large", "sample_rate")
        assert "at most" in body["detail"]
        open_duration = {k: v for k, v in request.items() if k != "duration"}
        late = client.post("/plan", json=open_duration | {"limits": {"u1_max": 3.0, "u2_max": 3.0}})
        assert late.json()["code"] == "response_too_large"  # once the duration is known
        assert client.post("/plan", json=request | {"sample_rate": 100.0}).status_code == 200
