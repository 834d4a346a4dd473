"""POST /plan with friction and gravity: the arm's new fields, their echo, the model
correction in the response, and the refusals (422) of bad values and impossible tilts."""

from __future__ import annotations

import math
from typing import Any

from fastapi.testclient import TestClient

from tests.service.conftest import SECTION4

LINKS = [
    {"length": 1.0, "mass": 1.0, "com": 0.5, "inertia": 1 / 12},
    {"length": 1.0, "mass": 1.0, "com": 0.5, "inertia": 1 / 12},
    {"length": 0.6, "mass": 0.6, "com": 0.3, "inertia": 4.5e-3},
]


def tilt(degrees: float) -> list[float]:
    return [0.0, -9.81 * math.sin(math.radians(degrees))]


def request(**arm: Any) -> dict[str, Any]:
    return SECTION4 | {"arm": arm}


def test_friction_and_tilt_are_planned_exactly(client: TestClient) -> None:
    links = [link | {"damping": 0.01} for link in LINKS]
    response = client.post("/plan", json=request(links=links, gravity=tilt(5.0)))
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["arm"]["gravity"] == tilt(5.0)
    assert [link["damping"] for link in body["arm"]["links"]] == [0.01] * 3
    assert [link["friction"] for link in body["arm"]["links"]] == [0.0] * 3
    report = body["model_correction"]
    assert report["iterations"] > 0 and report["landing_after"] <= 1e-11
    assert report["torque_change"] > 0.1  # the holonomy plan's torques would not do
    full = body["validation"]["full_dynamics"]
    assert body["validation"]["passed"]
    assert full["final_error_chi"] <= 1e-8 and full["max_passive_residual"] <= 1e-12


def test_without_loads_there_is_no_correction(arm_run: Any) -> None:
    _, response = arm_run
    body = response.json()
    assert body["model_correction"] is None
    assert body["arm"]["gravity"] == [0.0, 0.0]
    assert all(link["damping"] == 0.0 and link["friction"] == 0.0 for link in body["arm"]["links"])


def test_an_impossible_tilt_is_a_clear_422(client: TestClient) -> None:
    response = client.post("/plan", json=request(gravity=tilt(80.0)))
    assert response.status_code == 422
    body = response.json()
    assert body["code"] == "correction_failed" and body["argument"] == "arm"
    assert "shorter duration" in body["detail"] and "less tilt" in body["detail"]


def test_bad_friction_and_gravity_are_refused(client: TestClient) -> None:
    cases = [
        (request(links=[LINKS[0] | {"damping": -0.1}, LINKS[1], LINKS[2]]), "arm.links.0.damping"),
        (request(links=[LINKS[0], LINKS[1], LINKS[2] | {"friction": -1}]), "arm.links.2.friction"),
        (request(gravity=[0.0, 1e3]), "arm.gravity.1"),
        (request(gravity=[0.0]), "arm.gravity"),
        (request(gravity=["0", 0.0]), "arm.gravity.0"),
    ]
    for body, argument in cases:
        response = client.post("/plan", json=body)
        assert response.status_code == 422, body
        assert response.json()["argument"] == argument, response.json()
