"""The response examples in the OpenAPI page are real, current responses."""

from __future__ import annotations

import json
import os
from importlib.resources import files
from pathlib import Path

import pytest

from service.contract import ChainedPlanResponse, ManipulatorPlanResponse

CASES = {
    "chained_response.json": (
        ChainedPlanResponse,
        {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0},
    ),
    "manipulator_response.json": (
        ManipulatorPlanResponse,
        {
            "system": "manipulator",
            "start": {"x": 0, "y": 0, "theta": 0},
            "goal": {"x": 1, "y": 1, "theta": 0},
            "duration": 3.0,
            "holonomy": {"form": "48", "sign": "upper"},
        },
    ),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_example_is_what_the_service_returns_today(client, name: str) -> None:
    model, request = CASES[name]
    example = json.loads((files("service.contract") / "examples" / name).read_text())
    body = client.post("/plan", json=request | {"sample_rate": 1.0}).json()
    if os.environ.get("HOLOPLAN_REGENERATE_EXAMPLES") == "1":
        path = Path(str(files("service.contract") / "examples" / name))
        path.write_text(json.dumps(body, indent=1, sort_keys=True) + "\n")
        example = body
    model.model_validate(body)
    assert body == example, (
        f"service/contract/examples/{name} is stale: regenerate it with "
        "HOLOPLAN_REGENERATE_EXAMPLES=1 pytest tests/service/test_examples.py"
    )


def test_examples_are_in_the_openapi_page(client) -> None:
    spec = client.get("/openapi.json").json()
    content = spec["paths"]["/plan"]["post"]["responses"]["200"]["content"]["application/json"]
    assert set(content["examples"]) == {"chained_form", "manipulator"}
