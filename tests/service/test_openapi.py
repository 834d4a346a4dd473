"""/openapi.json offers request and error examples, and every example is true to the app.

Each request example must plan (200), and each error example must be what the app
answers to a request that fails that way (same status, code and argument).
"""

from __future__ import annotations

import ast
import math
import re
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.contract import ErrorCode, ErrorResponse
from service.contract.errors import ERROR_STATUS, HTTP_CODES, PLANNER_CODES
from service.http.logs import MCAP_MEDIA_TYPE
from service.http.openapi import (
    ERROR_EXAMPLES,
    NAMED_ENUMS,
    NOT_AN_ARM_EXAMPLES,
    NOT_FOUND_EXAMPLES,
    PLAN_ID_EXAMPLES,
    REQUEST_EXAMPLES,
    ROUTE_CODES,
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
        "arm_feedback_robustness",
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
    if request.get("feedback") is not None:
        assert body["feedback"]["rate"] == request["feedback"]["rate"]
        assert body["feedback"]["closed_loop"]["final_pose_error_max"] < 1e-4
    if request.get("robustness") is not None:
        assert body["robustness"]["samples"] == request["robustness"]["samples"]
        assert body["robustness"]["closed_loop"]["final_pose_error"]["p95"] < 1e-2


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
    for route in ("/plans/{plan_id}/arm.urdf", "/plans/{plan_id}/arm.mjcf"):
        responses = paths[route]["get"]["responses"]
        assert _examples(responses, 404) == NOT_FOUND_EXAMPLES | NOT_AN_ARM_EXAMPLES
    every = (ERROR_EXAMPLES, TIMEOUT_EXAMPLES, TOO_LARGE_EXAMPLES, NOT_FOUND_EXAMPLES)
    for examples in (*every, PLAN_ID_EXAMPLES, NOT_AN_ARM_EXAMPLES):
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
    chained = client.get(f"/plans/{plan['id']}/arm.urdf")
    assert chained.json() == NOT_AN_ARM_EXAMPLES["not_an_arm_plan"]["value"]
    (stored,) = (tmp_path / "store").rglob(f"{plan['id']}.plan")
    data = bytearray(stored.read_bytes())
    data[-len(data) // 4] ^= 0xFF  # in the response, the file's last part
    stored.write_bytes(bytes(data))
    _same_error(client.get(f"/plans/{plan['id']}"), 404, NOT_FOUND_EXAMPLES["plan_corrupt"])

    slow = make_client(tmp_path / "slow", request_timeout=1e-6)
    _same_error(slow.post("/plan", json=SECTION4), 503, TIMEOUT_EXAMPLES["plan_timeout"])


# -- names, media types, error codes -------------------------------------------------------

OPERATIONS = {
    ("post", "/plan"): ("create_plan", "plans"),
    ("get", "/plans/{plan_id}"): ("get_plan", "plans"),
    ("get", "/plans/{plan_id}/log.mcap"): ("get_plan_log", "artefacts"),
    ("get", "/plans/{plan_id}/figure.{fmt}"): ("get_plan_figure", "artefacts"),
    ("get", "/plans/{plan_id}/arm.urdf"): ("get_plan_urdf", "exports"),
    ("get", "/plans/{plan_id}/arm.mjcf"): ("get_plan_mjcf", "exports"),
    ("get", "/plans/{plan_id}/trajectory.csv"): ("get_plan_trajectory", "exports"),
    ("get", "/healthz"): ("get_health", "health"),
}
"""Every operation of the schema: its id and its one tag."""


def _operations(spec: dict[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    return {
        (method, path): operation
        for path, item in spec["paths"].items()
        for method, operation in item.items()
    }


def test_operations_have_hand_written_ids_and_tags(client: TestClient) -> None:
    spec = _spec(client)
    operations = _operations(spec)
    assert set(operations) == set(OPERATIONS)
    for key, operation in operations.items():
        assert (operation["operationId"], operation["tags"]) == (
            OPERATIONS[key][0],
            [OPERATIONS[key][1]],
        )
    assert [tag["name"] for tag in spec["tags"]] == ["plans", "artefacts", "exports", "health"]
    assert set(ROUTE_CODES) == {op for op, _ in OPERATIONS.values()}
    figure = operations[("get", "/plans/{plan_id}/figure.{fmt}")]
    (fmt,) = (p for p in figure["parameters"] if p["name"] == "fmt")
    assert fmt["schema"] == {"$ref": "#/components/schemas/FigureFormat"}
    assert spec["components"]["schemas"]["FigureFormat"]["enum"] == ["png", "svg"]
    names = set(spec["components"]["schemas"])
    assert not [n for n in names if "Plans" in n or "Get" in n or "Post" in n], names
    assert {name for name, _ in NAMED_ENUMS.values()} <= names


def _inline_enums(node: object, path: str) -> list[str]:
    if isinstance(node, list):
        return [p for i, item in enumerate(node) for p in _inline_enums(item, f"{path}/{i}")]
    if not isinstance(node, dict):
        return []
    found = [path] if "enum" in node and path.count("/") > 3 else []  # not a named one
    return found + [p for k, v in node.items() for p in _inline_enums(v, f"{path}/{k}")]


def test_every_enum_is_a_named_schema(client: TestClient) -> None:
    """Generated clients name an inline enum after its place (``HolonomySignType0``)."""
    spec = _spec(client)
    assert not _inline_enums(spec["components"]["schemas"], "#/components/schemas")
    assert not _inline_enums(spec["paths"], "#/paths/x")
    form = spec["components"]["schemas"]["Holonomy"]["properties"]["form"]
    assert form["anyOf"] == [{"$ref": "#/components/schemas/HolonomyForm"}, {"type": "null"}]
    assert form["description"].startswith("Paper equation number")


def test_every_non_json_body_is_binary(client: TestClient) -> None:
    media: set[str] = set()
    for operation in _operations(_spec(client)).values():
        for answer in operation["responses"].values():
            for kind, content in answer.get("content", {}).items():
                if kind == "application/json":
                    assert "schema" in content
                    continue
                media.add(kind)
                assert content == {"schema": {"type": "string", "format": "binary"}}, kind
    assert media == {"image/png", "image/svg+xml", MCAP_MEDIA_TYPE, "application/xml", "text/csv"}


def test_the_error_code_is_the_enum_of_stable_codes(client: TestClient) -> None:
    schemas = _spec(client)["components"]["schemas"]
    code = schemas["ErrorResponse"]["properties"]["code"]
    assert code["$ref"] == "#/components/schemas/ErrorCode"
    assert schemas["ErrorCode"]["enum"] == [c.value for c in ErrorCode]
    assert set(ERROR_STATUS) == set(ErrorCode)
    assert all(isinstance(c, ErrorCode) for _, c in PLANNER_CODES)
    assert all(isinstance(c, ErrorCode) for c in HTTP_CODES.values())


_CODE_CALLS = {
    "ServiceError": 1,
    "error_body": 0,
    "error_response": 1,
    "_error_app": 1,
    "_Rejection": 1,
    "_error": 1,
}
"""Functions that take an error code, and the position of their code argument (the CLI's
``CliError`` is not among them: its own codes, e.g. ``server_unreachable``, are the
client's and never in an HTTP answer)."""


def _emitted_literals() -> dict[str, str]:
    """Every error code written as a string literal in the service: code arguments of
    :data:`_CODE_CALLS`, ``"code": "..."`` in dict literals, ``code="..."`` keywords."""
    found: dict[str, str] = {}
    for path in sorted((Path(__file__).parents[2] / "service").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            values: list[ast.expr] = []
            if isinstance(node, ast.Call):
                func = node.func
                name = func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")
                if name in _CODE_CALLS and len(node.args) > _CODE_CALLS[name]:
                    values.append(node.args[_CODE_CALLS[name]])
                values += [k.value for k in node.keywords if k.arg == "code"]
            elif isinstance(node, ast.Dict):
                values += [
                    v
                    for k, v in zip(node.keys, node.values, strict=True)
                    if isinstance(k, ast.Constant) and k.value == "code"
                ]
            for value in values:
                if isinstance(value, ast.Constant) and isinstance(value.value, str):
                    found[value.value] = f"{path.name}:{value.lineno}"
    return found


def test_every_code_the_service_can_emit_is_in_the_enum() -> None:
    literals = _emitted_literals()
    protocol = {
        "over_capacity",
        "bad_request",
        "request_timeout",
        "headers_too_large",
        "http_version_not_supported",
    }
    assert protocol <= set(literals), literals  # the HTTP layer's, which answers before the app
    unknown = {code: where for code, where in literals.items() if code not in set(ErrorCode)}
    assert not unknown, unknown


def test_the_docs_error_table_is_the_enum() -> None:
    text = (Path(__file__).parents[2] / "docs" / "api.md").read_text()
    table = text[text.index("## Error codes") :]
    rows: dict[str, int] = {}
    for line in table.splitlines():
        match = re.match(r"\| (\d{3}) \| (.+?) \|", line)
        if match:
            for code in re.findall(r"`(\w+)`", match.group(2)):
                rows[code] = int(match.group(1))
    assert rows == {code.value: status for code, status in ERROR_STATUS.items()}


# -- each route documents exactly the errors it returns --------------------------------------


def _documented(spec: dict[str, Any], method: str, path: str, response: Any) -> None:
    operation = spec["paths"][path][method]
    status = str(response.status_code)
    assert status in operation["responses"], (path, status, response.text)
    if response.status_code >= 400:
        code = response.json()["code"]
        assert ErrorCode(code) in ROUTE_CODES[operation["operationId"]], (path, code)
        assert f"`{code}`" in operation["responses"][status]["description"], (path, code)


def test_each_error_a_route_returns_is_documented_for_it(tmp_path: Path) -> None:
    client = make_client(tmp_path / "store", max_body_bytes=65536)
    spec = _spec(client)
    post = [
        client.post("/plan", json=ERROR_REQUESTS["request_invalid"]),
        client.post("/plan", json=ERROR_REQUESTS["unreachable_pose"]),
        client.post("/plan", json=ERROR_REQUESTS["duration_required"]),
        client.post("/plan", content=b"{", headers={"Content-Type": "application/json"}),
        client.post("/plan"),
        client.post("/plan", content=b" " * 70_000, headers={"Content-Type": "application/json"}),
        client.post("/plan", json=CHAINED | {"sample_rate": 1e9}),
        make_client(tmp_path / "slow", request_timeout=1e-6).post("/plan", json=SECTION4),
    ]
    plan = client.post("/plan", json=CHAINED).json()["id"]
    missing = "0" * 64
    gets = {
        "/plans/{plan_id}": [client.get(f"/plans/{pid}") for pid in ("abc", missing, plan)],
        "/plans/{plan_id}/log.mcap": [
            *(client.get(f"/plans/{pid}/log.mcap") for pid in ("abc", missing, plan)),
            client.get(f"/plans/{plan}/log.mcap", headers={"Range": "bytes=0-9"}),
            client.get(f"/plans/{plan}/log.mcap", headers={"Range": "bytes=999999999-"}),
        ],
        "/plans/{plan_id}/figure.{fmt}": [
            client.get(f"/plans/{plan}/figure.gif"),
            client.get("/plans/abc/figure.png"),
            client.get(f"/plans/{missing}/figure.svg"),
        ],
        "/plans/{plan_id}/arm.urdf": [
            client.get(f"/plans/{plan}/arm.urdf"),  # a chained plan: not_an_arm_plan
            client.get("/plans/abc/arm.urdf"),
            client.get(f"/plans/{missing}/arm.urdf"),
        ],
        "/plans/{plan_id}/arm.mjcf": [
            client.get(f"/plans/{plan}/arm.mjcf"),
            client.get("/plans/abc/arm.mjcf"),
            client.get(f"/plans/{missing}/arm.mjcf"),
        ],
        "/plans/{plan_id}/trajectory.csv": [
            client.get(f"/plans/{plan}/trajectory.csv"),
            client.get("/plans/abc/trajectory.csv"),
            client.get(f"/plans/{missing}/trajectory.csv"),
        ],
        "/healthz": [client.get("/healthz")],
    }
    statuses = {r.status_code for r in post}
    assert statuses == {413, 422, 503}, [r.text for r in post]
    for response in post:
        _documented(spec, "post", "/plan", response)
    for path, responses in gets.items():
        for response in responses:
            _documented(spec, "get", path, response)
    assert {r.status_code for r in gets["/plans/{plan_id}/log.mcap"]} == {200, 206, 404, 416, 422}
    # nothing documented that the route cannot return
    assert "404" not in spec["paths"]["/plan"]["post"]["responses"]
    for path in gets:
        assert "413" not in spec["paths"][path]["get"]["responses"], path
    assert set(spec["paths"]["/healthz"]["get"]["responses"]) == {"200"}
