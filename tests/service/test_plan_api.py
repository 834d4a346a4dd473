"""POST /plan and the stored plans, through HTTP."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from service.contract import ChainedPlanResponse, ManipulatorPlanResponse

from .conftest import CHAINED, SECTION4, make_client


def rebuild_inputs(body: dict, t: np.ndarray) -> np.ndarray:
    """What a client in any language does with the schedule: u(t) from sin/cos terms."""
    omega = body["schedule"]["omega"]
    u = np.zeros((t.size, 2))
    for phase in body["schedule"]["phases"]:
        inside = (t >= phase["t_start"]) & (t < phase["t_end"])
        tau = t[inside] - phase["t_start"]
        for i, key in enumerate(("u1", "u2")):
            term = phase[key]
            u[inside, i] = term["sin"] * np.sin(omega * tau) + term["cos"] * np.cos(omega * tau)
    return u


def test_chained_plan_matches_the_contract_and_lands(client) -> None:
    response = client.post("/plan", json=CHAINED)
    assert response.status_code == 200
    body = response.json()
    ChainedPlanResponse.model_validate(body)
    assert body["system"] == "chained_form" and body["period"] == 1.0
    assert [p["name"] for p in body["schedule"]["phases"]] == [
        "move_xi1",
        "move_xi2",
        "holonomy_1",
        "holonomy_2",
    ]
    assert body["validation"]["passed"] and body["validation"]["final_error"] < 1e-9
    np.testing.assert_allclose(body["final_state"]["xi"], [1, 1, 1], atol=1e-12)
    traj = body["trajectory"]
    t = np.array(traj["t"])
    assert len(t) == 401 and t[0] == 0.0 and t[-1] == 4.0
    interior = t < 4.0
    np.testing.assert_allclose(
        rebuild_inputs(body, t)[interior], np.array(traj["u"])[interior], atol=1e-12
    )
    assert body["log_url"] == f"/plans/{body['id']}/log.mcap"
    assert body["singularity"]["ok"]


def test_stored_plan_is_served_byte_for_byte(client) -> None:
    first = client.post("/plan", json=CHAINED)
    again = client.post("/plan", json=CHAINED)
    stored = client.get(f"/plans/{first.json()['id']}")
    assert first.content == again.content == stored.content
    assert stored.headers["content-type"] == "application/json"


def test_same_request_after_defaults_gives_same_id_body_and_log(tmp_path) -> None:
    explicit = CHAINED | {
        "start": [0.0, 0.0, 0.0],
        "holonomy": {"form": None, "sign": None},
        "ratio": None,
        "phase_order": None,
        "sample_rate": 100.0,
        "validation": {"rtol": 1e-12, "atol": 1e-12},
    }
    with make_client(tmp_path / "a") as a, make_client(tmp_path / "b") as b:
        ra, rb = a.post("/plan", json=CHAINED), b.post("/plan", json=explicit)
        assert ra.content == rb.content
        pid = ra.json()["id"]
        assert a.get(f"/plans/{pid}/log.mcap").content == b.get(f"/plans/{pid}/log.mcap").content
    other = make_client(tmp_path / "c").post("/plan", json=CHAINED | {"ratio": 2.0})
    assert other.json()["id"] != pid
    # the default's values, given: the same plan, reported as given rather than default
    given = (
        make_client(tmp_path / "d")
        .post(
            "/plan",
            json=CHAINED
            | {
                "holonomy": {"form": "42", "sign": "upper"},
                "ratio": 1.0,
                "phase_order": ["xi1", "xi2", "xi3"],
            },
        )
        .json()
    )
    default = ra.json()
    assert given["trajectory"] == default["trajectory"] and given["schedule"] == default["schedule"]
    assert (given["form_choice"]["rule"], default["form_choice"]["rule"]) == ("given", "default")


def test_arm_plan_reproduces_section4(arm_run) -> None:
    _, response = arm_run
    body = response.json()
    ManipulatorPlanResponse.model_validate(body)
    full = body["validation"]["full_dynamics"]
    assert full["success"] and body["validation"]["passed"]
    for key in ("final_error_chi", "final_error_chi_dot", "final_error_q", "final_error_q_dot"):
        assert full[key] < 1e-7, key
    assert full["max_passive_residual"] < 1e-10
    np.testing.assert_allclose(body["final_state"]["chi"], [1, 1, 0], atol=1e-12)
    np.testing.assert_allclose(body["final_state"]["xi"], [0.675, 0, 1], atol=1e-12)
    traj = body["trajectory"]
    n = len(traj["t"])
    for key, width in (("chi", 3), ("q", 3), ("q_dot", 3), ("tau", 2), ("xi", 3), ("u", 2)):
        assert np.array(traj[key]).shape == (n, width), key
    sing = body["singularity"]
    assert sing["ok"] and sing["reachable"]
    assert sing["min_arm_margin"] == pytest.approx(0.5724, abs=1e-3)
    assert 0 < sing["min_margin"] < math.pi / 2 and sing["max_sec_theta"] > 1
    # u1 jumps where holonomy_1 starts with a cosine and where it ends.
    assert [j["t"] for j in sing["input_jumps"]] == [1.0, 2.0]
    assert body["elbow"] == "up"


def test_arm_plan_with_joint_start(client) -> None:
    q0 = [-1.1288530496498052, -2.3215465501935866, 3.450399599843392]
    request = SECTION4 | {"start": {"q": q0}, "goal": {"x": 0.3, "y": 0.2, "theta": 0.1}}
    body = client.post("/plan", json=request).json()
    assert body["trajectory"]["q"][0] == q0
    assert body["validation"]["passed"]


def test_log_download_headers_range_and_cors(client) -> None:
    pid = client.post("/plan", json=CHAINED).json()["id"]
    url = f"/plans/{pid}/log.mcap"
    full = client.get(url, headers={"Origin": "https://app.foxglove.dev"})
    assert full.status_code == 200
    assert full.headers["content-type"] == "application/x-mcap"
    assert full.headers["accept-ranges"] == "bytes"
    assert full.headers["access-control-allow-origin"] == "https://app.foxglove.dev"
    assert "Accept-Ranges" in full.headers["access-control-expose-headers"]
    assert ".mcap" in full.headers["content-disposition"]
    assert full.content[:8] == b"\x89MCAP0\r\n"
    part = client.get(url, headers={"Range": "bytes=8-15"})
    assert part.status_code == 206 and part.content == full.content[8:16]
    assert part.headers["content-range"] == f"bytes 8-15/{len(full.content)}"
    tail = client.get(url, headers={"Range": "bytes=-8"})
    assert tail.content == full.content[-8:]
    bad = client.get(url, headers={"Range": f"bytes={len(full.content)}-"})
    assert bad.status_code == 416 and bad.json()["code"] == "range_not_satisfiable"
    # The API itself is closed to other origins by default.
    api = client.post("/plan", json=CHAINED, headers={"Origin": "https://app.foxglove.dev"})
    assert "access-control-allow-origin" not in api.headers


def test_healthz_and_openapi(client) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    spec = client.get("/openapi.json").json()
    assert "/plan" in spec["paths"] and "/plans/{plan_id}/log.mcap" in spec["paths"]
    post = spec["paths"]["/plan"]["post"]
    assert set(post["responses"]) == {"200", "413", "422", "503"}  # no 404: the route exists
    text = json.dumps(spec)
    assert "examples" in text
    page = client.get("/docs")
    assert page.status_code == 200 and "/static/docs/swagger-ui-bundle.js" in page.text
    assert "cdn" not in page.text.lower()
    assert client.get("/static/docs/swagger-ui-bundle.js").status_code == 200
