"""/openapi.json offers request and error examples, and every example is true to the app.

Each request example must plan (200), and each error example must be what the app
answers to a request that fails that way (same status, code and argument).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.contract import ErrorResponse
from service.http.openapi import (
    ERROR_EXAMPLES,
    NOT_FOUND_EXAMPLES,
    PLAN_ID_EXAMPLES,
    REQUEST_EXAMPLES,
    TIMEOUT_EXAMPLES,
    TOO_LARGE_EXAMPLES,
)

from .conftest import CHAINED, SECTION4, make_client

ARM = {k: v for k, v in SECTION4.items() if k != "sample_rate"}
OPEN = {k: v for k, v in CHAINED.items() if k != "duration"}

ERROR_REQUESTS: dict[str, dict[str, Any]] = {
    "singular_orientation": ARM
    | {"goal": {"x": 1, "y": 1, "theta": 1.6}, "chart_rotation": 0, "sample_rate": 5.0},
    "motion_unreachable": ARM | {"ratio": 1e4},
    "unreachable_pose": ARM | {"goal": {"x": 3, "y": 3, "theta": 0}},
    "request_invalid": ARM | {"holonomy": {"form": "46"}},
    "conflicting_options": CHAINED | {"select": "effort", "ratio": 2.0},
    "duration_required": OPEN,
    "duration_out_of_range": CHAINED | {"duration": 1e5},
    "too_expensive": {k: v for k, v in ARM.items() if k != "holonomy"}
    | {
        "select": "effort",
        "obstacles": [
            {
                "type": "polygon",
                "vertices": [
                    [
                        1.0 + 0.01 * k + 0.05 * math.cos(2 * math.pi * i / 64),
                        1.5 + 0.05 * math.sin(2 * math.pi * i / 64),
                    ]
                    for i in range(64)
                ],
            }
            for k in range(20)
        ],
    },
    "limits_violated": CHAINED | {"limits": {"u1_max": 3.0, "u2_max": 3.0}},
}
"""A POST /plan body that fails as each 422 example says."""


def _spec(client: TestClient) -> dict[str, Any]:
    spec: dict[str, Any] = client.get("/openapi.json").json()
    return spec


def _examples(responses: dict[str, Any], status: int) -> dict[str, Any]:
    examples: dict[str, Any] = responses[str(status)]["content"]["application/json"]["examples"]
    return examples


def _same_error(response: Any, status: int, example: dict[str, Any]) -> None:
    assert response.status_code == status, response.text
    body = response.json()
    expected = example["value"]
    assert (body["code"], body["argument"]) == (expected["code"], expected["argument"])
    assert type(body["detail"]) is type(expected["detail"])
    if isinstance(expected["detail"], list):
        assert [e["loc"] for e in body["detail"]] == [e["loc"] for e in expected["detail"]]


def test_request_examples_are_in_the_schema(client: TestClient) -> None:
    body = _spec(client)["paths"]["/plan"]["post"]["requestBody"]["content"]["application/json"]
    assert body["examples"] == REQUEST_EXAMPLES
    assert list(body["examples"]) == [
        "chained_section_3_3",
        "arm_section_4",
        "arm_limits_obstacle",
        "chained_select_effort",
        "chained_refine",
        "chained_limits_open_duration",
    ]
    systems = {e["value"]["system"] for e in body["examples"].values()}
    assert systems == {"chained_form", "manipulator"}
    for example in body["examples"].values():
        assert example["summary"]


@pytest.mark.parametrize("name", list(REQUEST_EXAMPLES))
def test_request_examples_plan(client: TestClient, name: str) -> None:
    request = REQUEST_EXAMPLES[name]["value"]
    response = client.post("/plan", json=request | {"sample_rate": 5.0})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["system"] == request["system"]
    assert body["validation"]["passed"]
    if "duration" in request:
        assert math.isclose(body["duration"], request["duration"])
    else:
        assert body["limits"]["duration_from_limits"] and body["limits"]["satisfied"]
    if request.get("refine"):
        assert body["schedule"]["chebyshev"] is not None
    if request.get("select"):
        assert body["selection"]["criterion"] == request["select"]
    if request.get("obstacles"):
        assert body["clearance"]["lower_bound"] > 0


def test_error_examples_are_in_the_schema(client: TestClient) -> None:
    paths = _spec(client)["paths"]
    post = paths["/plan"]["post"]["responses"]
    assert _examples(post, 422) == ERROR_EXAMPLES
    assert set(ERROR_EXAMPLES) >= {
        "singular_orientation",
        "motion_unreachable",
        "request_invalid",
        "conflicting_options",
        "duration_required",
    }
    assert _examples(post, 503) == TIMEOUT_EXAMPLES
    assert _examples(post, 413) == TOO_LARGE_EXAMPLES
    for route in ("/plans/{plan_id}", "/plans/{plan_id}/log.mcap"):
        responses = paths[route]["get"]["responses"]
        assert _examples(responses, 404) == NOT_FOUND_EXAMPLES
        assert _examples(responses, 422) == PLAN_ID_EXAMPLES
    every = (ERROR_EXAMPLES, TIMEOUT_EXAMPLES, TOO_LARGE_EXAMPLES, NOT_FOUND_EXAMPLES)
    for examples in (*every, PLAN_ID_EXAMPLES):
        for name, example in examples.items():
            value = example["value"]
            assert set(value) == {"code", "detail", "argument"}
            assert ErrorResponse.model_validate(value).code == name
    schema = post["422"]["content"]["application/json"]["schema"]
    assert schema == {"$ref": "#/components/schemas/ErrorResponse"}


@pytest.mark.parametrize("name", list(ERROR_EXAMPLES))
def test_error_examples_are_what_the_app_answers(client: TestClient, name: str) -> None:
    response = client.post("/plan", json=ERROR_REQUESTS[name])
    _same_error(response, 422, ERROR_EXAMPLES[name])


def test_other_error_examples_are_what_the_app_answers(tmp_path: Path) -> None:
    client = make_client(tmp_path / "store", max_body_bytes=65536)
    _same_error(client.get("/plans/abc"), 422, PLAN_ID_EXAMPLES["invalid_plan_id"])
    missing = client.get(f"/plans/{'0' * 64}")
    _same_error(missing, 404, NOT_FOUND_EXAMPLES["plan_not_found"])
    assert missing.json() == NOT_FOUND_EXAMPLES["plan_not_found"]["value"]
    big = client.post("/plan", content=b" " * 70_000, headers={"Content-Type": "application/json"})
    _same_error(big, 413, TOO_LARGE_EXAMPLES["body_too_large"])
    assert big.json() == TOO_LARGE_EXAMPLES["body_too_large"]["value"]

    plan = client.post("/plan", json=CHAINED).json()
    (stored,) = (tmp_path / "store").rglob(f"{plan['id']}.plan")
    data = bytearray(stored.read_bytes())
    data[-len(data) // 4] ^= 0xFF  # in the response, the file's last part
    stored.write_bytes(bytes(data))
    _same_error(client.get(f"/plans/{plan['id']}"), 404, NOT_FOUND_EXAMPLES["plan_corrupt"])

    slow = make_client(tmp_path / "slow", request_timeout=1e-6)
    _same_error(slow.post("/plan", json=SECTION4), 503, TIMEOUT_EXAMPLES["plan_timeout"])
