"""Bad input gets a 4xx with a stable code, never a 500, never a silent clamp."""

from __future__ import annotations

import math
from collections.abc import Set as AbstractSet

import pytest

from planner import errors as planner_errors
from service.contract.errors import MAX_ECHO, MAX_ERRORS, planner_error_code, request_names
from service.settings import get_settings

from .conftest import CHAINED, SECTION4, make_client

ARM_FAST = SECTION4 | {"sample_rate": 5.0}


def post_raw(client, body: bytes, content_type: str = "application/json"):
    return client.post("/plan", content=body, headers={"Content-Type": content_type})


@pytest.mark.parametrize(
    ("body", "code"),
    [
        (
            b'{"system":"chained_form","start":[NaN,0,0],"goal":[1,1,1],"duration":4}',
            "request_invalid",
        ),
        (
            b'{"system":"chained_form","start":[Infinity,0,0],"goal":[1,1,1],"duration":4}',
            "request_invalid",
        ),
        (
            b'{"system":"chained_form","start":[1e400,0,0],"goal":[1,1,1],"duration":4}',
            "request_invalid",
        ),
        (
            b'{"system":"chained_form","start":[0,0,0],"goal":[1,1,1],"duration":-Infinity}',
            "request_invalid",
        ),
        (b'{"system":"chained_form","start":[0,0', "json_invalid"),
        (b"", "body_missing"),
        (b"[]", "request_invalid"),
        (b"null", "request_invalid"),
        (b'"plan"', "request_invalid"),
    ],
)
def test_malformed_bodies(client, body: bytes, code: str) -> None:
    response = post_raw(client, body)
    assert response.status_code == 422
    assert response.json()["code"] == code


def test_non_json_content_type_is_refused(client) -> None:
    response = post_raw(client, b"start=0", "application/x-www-form-urlencoded")
    assert response.status_code == 422
    assert response.json()["code"] in {"request_invalid", "body_missing"}


@pytest.mark.parametrize(
    ("change", "argument"),
    [
        ({"start": ["0", 0, 0]}, "start.0"),
        ({"start": [True, 0, 0]}, "start.0"),
        ({"start": [0, 0]}, "start"),
        ({"goal": None}, "goal"),
        ({"duration": "4"}, "duration"),
        ({"duration": 0}, "duration"),
        ({"ratio": -1}, "ratio"),
        ({"holonomy": {"form": "46"}}, "holonomy.form"),
        ({"holonomy": {"form": "42", "sign": "+"}}, "holonomy.sign"),
        ({"phase_order": ["xi1", "xi1", "xi3"]}, "phase_order"),
        ({"sample_rate": 0}, "sample_rate"),
        ({"validation": {"rtol": 1e-20}}, "validation.rtol"),
        ({"sampel_rate": 10}, "sampel_rate"),
        ({"system": "unicycle"}, None),
    ],
)
def test_schema_violations_name_the_field(client, change, argument) -> None:
    response = client.post("/plan", json=CHAINED | change)
    assert response.status_code == 422
    body = response.json()
    assert body["code"] == "request_invalid"
    assert isinstance(body["detail"], list) and body["detail"]
    if argument is not None:
        assert body["argument"] == argument


def test_missing_fields(client) -> None:
    for field in ("start", "goal", "system"):
        request = {k: v for k, v in CHAINED.items() if k != field}
        response = client.post("/plan", json=request)
        assert response.status_code == 422 and response.json()["code"] == "request_invalid"
    # duration may be left open, but only with limits to derive it from
    request = {k: v for k, v in CHAINED.items() if k != "duration"}
    response = client.post("/plan", json=request)
    assert response.status_code == 422 and response.json()["code"] == "duration_required"


@pytest.mark.parametrize(
    ("change", "code", "argument"),
    [
        ({"duration": 1e-6}, "duration_out_of_range", "duration"),
        ({"duration": 1e9}, "duration_out_of_range", "duration"),
        ({"sample_rate": 1e6}, "sample_rate_out_of_range", "sample_rate"),
        ({"duration": 3000.0, "sample_rate": 1000.0}, "too_many_samples", "sample_rate"),
        ({"goal": [1e6, 0, 0], "duration": 1e-3}, "input_overflow", "duration"),
        ({"start": [-1e308, 0, 0], "goal": [1e308, 0, 0]}, "input_overflow", "goal"),
    ],
)
def test_domain_limits(client, change, code, argument) -> None:
    response = client.post("/plan", json=CHAINED | change)
    assert response.status_code == 422, response.text
    body = response.json()
    assert (body["code"], body["argument"]) == (code, argument)
    assert isinstance(body["detail"], str)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-3])
def test_singular_orientation_at_either_end(client, theta: float) -> None:
    for which in ("start", "goal"):
        pose = dict(ARM_FAST[which]) | {"theta": theta}
        request = ARM_FAST | {which: pose, "chart_rotation": 0.0}  # the fixed chart
        response = client.post("/plan", json=request)
        assert response.status_code == 422
        assert response.json()["code"] == "singular_orientation"
        assert response.json()["argument"] == which


def test_orientation_just_inside_a_requested_margin(client) -> None:
    theta = math.pi / 2 - 2e-3
    request = ARM_FAST | {
        "start": {"x": 0.3, "y": 0.2, "theta": theta},
        "goal": {"x": 0.3, "y": 0.25, "theta": theta},
        "theta_margin": 1e-3,
        "holonomy": {"form": "42", "sign": "upper"},
    }
    response = client.post("/plan", json=request)
    assert response.status_code in (200, 422)
    if response.status_code == 422:  # only a workspace problem may refuse it
        assert response.json()["code"] in {"motion_unreachable", "arm_singular"}


def test_unreachable_arm_pose(client) -> None:
    response = client.post("/plan", json=ARM_FAST | {"goal": {"x": 9, "y": 9, "theta": 0}})
    assert response.status_code == 422
    assert (response.json()["code"], response.json()["argument"]) == ("unreachable_pose", "goal")


def test_elbow_conflict_and_arm_validation(client) -> None:
    q_up = [-1.1288530496498052, -2.3215465501935866, 3.450399599843392]
    response = client.post("/plan", json=ARM_FAST | {"start": {"q": q_up}, "elbow": "down"})
    assert response.status_code == 422 and response.json()["code"] == "invalid_input"
    bad_link = {"length": 1, "mass": 0, "com": 0.5, "inertia": 0.1}
    arm = {"links": [bad_link] * 3, "base": [0, 0]}
    response = client.post("/plan", json=ARM_FAST | {"arm": arm})
    assert response.status_code == 422 and response.json()["code"] == "request_invalid"


@pytest.mark.parametrize(
    ("plan_id", "status", "code"),
    [
        ("0" * 64, 404, "plan_not_found"),
        ("A" * 64, 422, "invalid_plan_id"),
        ("abc", 422, "invalid_plan_id"),
        ("..%2F..%2Fetc%2Fpasswd", 404, "not_found"),  # decoded to a path no route has
        ("%2E%2E", 422, "invalid_plan_id"),
        ("0" * 63 + "%00", 422, "invalid_plan_id"),
    ],
)
def test_plan_ids_are_checked(client, plan_id: str, status: int, code: str) -> None:
    for suffix in ("", "/log.mcap"):
        response = client.get(f"/plans/{plan_id}{suffix}")
        assert response.status_code == status, (plan_id, suffix)
        assert response.json()["code"] == code


def test_traversal_paths_never_leave_the_store(client) -> None:
    for path in ("/plans/../../etc/passwd", "/plans/%2e%2e/%2e%2e/etc/passwd/log.mcap"):
        response = client.get(path)
        assert response.status_code in (404, 422)
        assert "root:" not in response.text
        assert "code" in response.json()


def test_oversized_body_is_413_and_store_is_untouched(tmp_path) -> None:
    client = make_client(tmp_path / "store", max_body_bytes=2048)
    ok = client.post("/plan", json=CHAINED)
    big = (
        b'{"system":"chained_form","start":[0,0,0],"goal":[1,1,1],"duration":4,"x":"'
        + b"a" * 5000
        + b'"}'
    )
    response = post_raw(client, big)
    assert response.status_code == 413 and response.json()["code"] == "body_too_large"

    def chunks():
        yield big[:1000]
        yield big[1000:]

    streamed = client.post("/plan", content=chunks(), headers={"Content-Type": "application/json"})
    assert streamed.status_code == 413
    assert client.get(f"/plans/{ok.json()['id']}").content == ok.content


def test_unknown_route_and_method(client) -> None:
    assert client.get("/nope").json()["code"] == "not_found"
    response = client.get("/plan")
    assert response.status_code == 405 and response.json()["code"] == "method_not_allowed"


def test_settings_come_from_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("HOLOPLAN_MAX_DURATION", "10")
    monkeypatch.setenv("HOLOPLAN_LOG_CORS_ORIGINS", '["https://example.org"]')
    get_settings.cache_clear()
    try:
        s = get_settings()
        assert s.max_duration == 10.0 and s.log_cors_origins == ["https://example.org"]
    finally:
        get_settings.cache_clear()


def test_arm_validation_over_the_time_budget_is_503_and_not_stored(tmp_path) -> None:
    client = make_client(tmp_path / "store", request_timeout=1e-6)
    response = client.post("/plan", json=ARM_FAST)
    assert response.status_code == 503
    assert response.json()["code"] == "plan_timeout"
    assert response.headers["retry-after"] == "5"
    assert not list((tmp_path / "store").rglob("*.plan"))


def test_body_that_is_not_utf8_is_json_invalid(client) -> None:
    response = post_raw(client, b"\xff\x16")
    assert response.status_code == 422
    assert response.json()["code"] == "json_invalid"


def test_corrupt_log_is_written_again_not_served(tmp_path) -> None:
    """The log is written on its first GET; damaged on disk, it is detected, never served,
    and written again from the stored request (the same bytes)."""
    client = make_client(tmp_path / "store")
    body = client.post("/plan", json=CHAINED).json()
    assert not list((tmp_path / "store").rglob(f"{body['id']}.log.mcap"))  # not yet
    good = client.get(body["log_url"])
    assert good.status_code == 200 and good.content[:8] == b"\x89MCAP0\r\n"
    (log_path,) = (tmp_path / "store").rglob(f"{body['id']}.log.mcap")
    data = bytearray(log_path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    log_path.write_bytes(bytes(data))
    again = client.get(body["log_url"])
    assert again.status_code == 200 and again.content == good.content
    assert log_path.read_bytes() == good.content
    assert client.post("/plan", json=CHAINED).json() == body


def test_plan_timeout_is_declared_in_openapi(client) -> None:
    responses = client.get("/openapi.json").json()["paths"]["/plan"]["post"]["responses"]
    assert "503" in responses


ARM_SCHEMA = SECTION4 | {"sample_rate": 5.0}
BAD_LINK = {"length": 1, "mass": 1, "com": 0.5, "inertia": -1}


@pytest.mark.parametrize(
    ("base", "change", "argument"),
    [
        # start and goal are TaskPose | JointPose: pydantic tags errors with both members
        (ARM_SCHEMA, {"start": {"x": "0", "y": 0, "theta": 0}}, "start.x"),
        (ARM_SCHEMA, {"start": {"x": 0, "y": 0}}, "start.theta"),
        (ARM_SCHEMA, {"start": {"x": 0, "y": 0, "theta": 0, "z": 1}}, "start.z"),
        (ARM_SCHEMA, {"goal": {"x": 1, "y": True, "theta": 0}}, "goal.y"),
        (ARM_SCHEMA, {"start": {"q": [0, 0]}}, "start.q"),
        (ARM_SCHEMA, {"start": {"q": [0, "x", 0]}}, "start.q.1"),
        (ARM_SCHEMA, {"goal": {"q": [0, 0, None]}}, "goal.q.2"),
        (ARM_SCHEMA, {"goal": 5}, "goal"),
        (ARM_SCHEMA, {"goal": "home"}, "goal"),
        (ARM_SCHEMA, {"start": {}}, "start.q"),  # fewest missing fields
        # obstacles are a union tagged by "type"
        (
            ARM_SCHEMA,
            {
                "obstacles": [
                    {"type": "circle", "center": [1.6, 0.1], "radius": 0.08},
                    {"type": "polygon", "vertices": [[0, 0], [1, 0], [0, 1]]},
                    {"type": "circle", "center": [1.6, 0.1], "radius": -1},
                ]
            },
            "obstacles.2.radius",
        ),
        (
            ARM_SCHEMA,
            {"obstacles": [{"type": "circle", "center": [1.6], "radius": 1}]},
            "obstacles.0.center",
        ),
        (
            ARM_SCHEMA,
            {"obstacles": [{"type": "circle", "center": [0, 0], "radius": 1, "vertices": []}]},
            "obstacles.0.vertices",
        ),
        (
            ARM_SCHEMA,
            {"obstacles": [{"type": "polygon", "vertices": [[0, 0], [1, 0]]}]},
            "obstacles.0.vertices",
        ),
        (
            ARM_SCHEMA,
            {"obstacles": [{"type": "polygon", "vertices": [[0, 0], [1, 0], [0, "a"]]}]},
            "obstacles.0.vertices.2.1",
        ),
        (ARM_SCHEMA, {"obstacles": [{"type": "hexagon"}]}, "obstacles.0"),
        (ARM_SCHEMA, {"obstacles": [{"center": [0, 0], "radius": 1}]}, "obstacles.0"),
        (ARM_SCHEMA, {"obstacles": {"type": "circle"}}, "obstacles"),
        # nested models
        (ARM_SCHEMA, {"arm": {"links": [BAD_LINK] * 3}}, "arm.links.0.inertia"),
        (
            ARM_SCHEMA,
            {"arm": {"links": [BAD_LINK | {"inertia": 0.1}, BAD_LINK | {"mass": 0}, BAD_LINK]}},
            "arm.links.1.mass",
        ),
        (ARM_SCHEMA, {"arm": {"links": [BAD_LINK | {"inertia": 0.1}] * 2}}, "arm.links"),
        (ARM_SCHEMA, {"arm": {"base": [0, 1e5]}}, "arm.base.1"),
        (ARM_SCHEMA, {"arm": {"joints": 3}}, "arm.joints"),
        # holonomy, in either system
        (ARM_SCHEMA, {"holonomy": {"form": "46"}}, "holonomy.form"),
        (ARM_SCHEMA, {"holonomy": {"form": 48}}, "holonomy.form"),
        (ARM_SCHEMA, {"holonomy": "48"}, "holonomy"),
        (CHAINED, {"holonomy": {"form": "42", "sign": "both"}}, "holonomy.sign"),
        (CHAINED, {"holonomy": {"form": "42", "shape": "loop"}}, "holonomy.shape"),
        # other unions (Finite | Literal | None) and validators
        (ARM_SCHEMA, {"chart_rotation": "north"}, "chart_rotation"),
        (ARM_SCHEMA, {"elbow": "sideways"}, "elbow"),
        (ARM_SCHEMA, {"limits": {"tau1_max": -20}}, "limits.tau1_max"),
        (CHAINED, {"limits": {"tau1_max": 20}}, "limits.tau1_max"),
        (CHAINED, {"limits": {"u1_max": "fast"}}, "limits.u1_max"),
        (CHAINED, {"phase_order": ["xi1", "xi1", "xi3"]}, "phase_order"),
        (CHAINED, {"phase_order": ["xi1", "xi2", "xi4"]}, "phase_order.2"),
        (CHAINED, {"select": "cheapest"}, "select"),
        (CHAINED, {"refine": 1}, "refine"),
        # unknown top-level keys, in either system
        (CHAINED, {"sampel_rate": 10}, "sampel_rate"),
        (ARM_SCHEMA, {"obstacle": []}, "obstacle"),
        (CHAINED, {"TaskPose": 1}, "TaskPose"),  # a client's key is kept, whatever it says
        (CHAINED, {"start": {"x": 0, "y": 0, "theta": 0}}, "start"),
    ],
)
def test_argument_is_the_request_path(client, base, change, argument) -> None:
    response = client.post("/plan", json=base | change)
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["code"] == "request_invalid"
    assert body["argument"] == argument
    first = body["detail"][0]["loc"]
    assert first[0] == "body" and ".".join(str(p) for p in first[1:]) == argument
    _assert_no_tags(body["detail"], allowed={"TaskPose"} & set(change))


def _assert_no_tags(detail: list[dict], allowed: AbstractSet[str] = frozenset()) -> None:
    names = request_names()
    for error in detail:
        for part in error["loc"][1:]:
            if isinstance(part, int) or part in allowed:
                continue
            assert part in names.fields or error["type"] == "extra_forbidden", error
            assert part not in names.tags, error
            assert "[" not in part and "-" not in part, error


def test_schema_names_come_from_the_models() -> None:
    names = request_names()
    for model in ("TaskPose", "JointPose", "CircleObstacle", "PolygonObstacle", "LinkSpec"):
        assert model in names.tags
    for value in ("circle", "polygon", "chained_form", "manipulator"):
        assert value in names.tags
    for field in ("start", "goal", "x", "q", "radius", "vertices", "links", "inertia", "form"):
        assert field in names.fields
    assert not names.fields & names.tags


def test_body_that_is_not_json_names_no_argument(client) -> None:
    body = post_raw(client, b'{"system":"chained_form","start":[0,0').json()
    assert body["code"] == "json_invalid" and body["argument"] is None


def test_long_inputs_are_echoed_as_a_short_prefix(client) -> None:
    key = "k" * 5000
    response = client.post(
        "/plan", json=CHAINED | {"start": "s" * 5000, "select": "e" * 5000, key: 1}
    )
    assert response.status_code == 422
    body = response.json()
    assert len(response.content) < 4000, response.text[:500]
    for error in body["detail"]:
        for text in (error.get("input"), error.get("msg"), *error.get("ctx", {}).values()):
            if isinstance(text, str):
                assert len(text) <= MAX_ECHO + 40
        assert all(len(str(p)) <= MAX_ECHO + 40 for p in error["loc"])
    inputs = [e["input"] for e in body["detail"] if isinstance(e.get("input"), str)]
    assert "s" * MAX_ECHO + "...[4800 more characters]" in inputs
    assert body["argument"] is not None and len(body["argument"]) <= MAX_ECHO + 40
    # a tag a client sends is echoed (shortened) in the message of a bad obstacle
    tag = {"type": "t" * 3000, "center": [0, 0], "radius": 1}
    bad = client.post("/plan", json=ARM_SCHEMA | {"obstacles": [tag]}).json()
    assert bad["argument"] == "obstacles.0"
    assert len(bad["detail"][0]["msg"]) <= MAX_ECHO + 40
    assert all(len(str(v)) <= MAX_ECHO + 40 for v in bad["detail"][0].get("ctx", {}).values())


def test_structured_inputs_are_not_echoed(client) -> None:
    body = client.post("/plan", json=ARM_SCHEMA | {"goal": {"q": [0, 0]}}).json()
    assert body["argument"] == "goal.q"
    assert all(not isinstance(e.get("input"), dict | list) for e in body["detail"]), body["detail"]


def test_error_lists_are_capped(client) -> None:
    obstacles = [{"type": "circle", "center": [0, "x"], "radius": -1}] * 64
    response = client.post("/plan", json=ARM_SCHEMA | {"obstacles": obstacles})
    assert response.status_code == 422
    body = response.json()
    assert body["code"] == "request_invalid" and body["argument"] == "obstacles.0.center.1"
    detail = body["detail"]
    assert len(detail) == MAX_ERRORS + 1
    last = detail[-1]
    assert last["type"] == "too_many_errors"
    assert last["ctx"]["omitted"] == 2 * 64 - MAX_ERRORS
    assert str(last["ctx"]["omitted"]) in last["msg"]
    assert last["loc"] == ["body"]
    _assert_no_tags(detail[:-1])


def test_few_errors_are_not_capped(client) -> None:
    obstacles = [{"type": "circle", "center": [0, 0], "radius": -1}] * MAX_ERRORS
    detail = client.post("/plan", json=ARM_SCHEMA | {"obstacles": obstacles}).json()["detail"]
    assert len(detail) == MAX_ERRORS
    assert all(e["type"] == "greater_than" for e in detail)


def test_every_planner_error_class_has_its_own_code() -> None:
    classes = [
        cls
        for cls in vars(planner_errors).values()
        if isinstance(cls, type)
        and issubclass(cls, planner_errors.PlannerError)
        and cls is not planner_errors.PlannerError
    ]
    codes = {cls: planner_error_code(cls("x")) for cls in classes}
    assert "planning_failed" not in codes.values(), codes
    assert len(set(codes.values())) == len(codes), codes
    assert planner_error_code(planner_errors.PlannerError("x")) == "planning_failed"
