"""GET /plans/{id}/arm.urdf, /arm.mjcf and /trajectory.csv: the files a robot stack takes,
checked by replaying the exported torques on the exported model in MuJoCo."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pinocchio
import pytest
from fastapi.testclient import TestClient

from planner import Arm
from planner.arm.dynamics import mass_matrix
from service.artefacts.trajectory import CHAINED_COLUMNS, MANIPULATOR_COLUMNS, gain_columns

from .conftest import CHAINED, SECTION4, make_client

SUBSTEPS = 16
"""MuJoCo steps per control step of the replay."""
FEEDBACK = SECTION4 | {"sample_rate": 10.0, "feedback": {"rate": 200}}
"""The Section 4 plan with feedback at 200 Hz (one step of delay, a 0.5 s hold)."""
LOADED = FEEDBACK | {
    "arm": {
        "gravity": [0.0, -9.81 * math.sin(math.radians(5.0))],
        "links": [
            {"length": 1.0, "mass": 1.0, "com": 0.5, "inertia": 1 / 12, "damping": 0.01},
            {"length": 1.0, "mass": 1.0, "com": 0.5, "inertia": 1 / 12, "damping": 0.01},
            {"length": 0.6, "mass": 0.6, "com": 0.3, "inertia": 4.5e-3, "damping": 0.01},
        ],
    }
}
"""The same on a plane tilted by 5 degrees, with joint damping (the plan corrected)."""


@pytest.fixture(scope="module")
def plans(tmp_path_factory: pytest.TempPathFactory) -> tuple[TestClient, dict[str, Any]]:
    client = make_client(tmp_path_factory.mktemp("exports") / "store")
    bodies = {}
    cases = (("arm", SECTION4), ("feedback", FEEDBACK), ("loaded", LOADED), ("chained", CHAINED))
    for name, request in cases:
        response = client.post("/plan", json=request)
        assert response.status_code == 200, response.text[:300]
        bodies[name] = response.json()
    return client, bodies


def _table(client: TestClient, pid: str) -> tuple[list[str], np.ndarray]:
    response = client.get(f"/plans/{pid}/trajectory.csv")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(response.text)))
    return rows[0], np.array(rows[1:], dtype=float)


def test_csv_of_the_samples_is_the_responses(plans: tuple[TestClient, dict[str, Any]]) -> None:
    client, bodies = plans
    for name, columns in (("arm", MANIPULATOR_COLUMNS), ("chained", CHAINED_COLUMNS)):
        body = bodies[name]
        header, table = _table(client, body["id"])
        path = body["trajectory"]
        assert tuple(header) == columns
        if name == "arm":
            expected = np.column_stack([path["t"], path["q"], path["q_dot"], path["tau"]])
        else:
            expected = np.column_stack([path["t"], path["xi"], path["xi_dot"], path["u"]])
        np.testing.assert_array_equal(table, expected)  # repr: bit for bit


def test_csv_with_feedback_is_the_control_steps(plans: tuple[TestClient, dict[str, Any]]) -> None:
    client, bodies = plans
    fb = bodies["feedback"]["feedback"]
    header, table = _table(client, bodies["feedback"]["id"])
    assert tuple(header) == (*MANIPULATOR_COLUMNS, "dt_s", *gain_columns("manipulator", 1))
    assert len(header) == 9 + 1 + 2 * 8 and header[-1] == "K2_du2_lag1_1"
    np.testing.assert_array_equal(table[:, 0], fb["t"])
    np.testing.assert_array_equal(table[:, 1:7], fb["state_ref"])
    np.testing.assert_array_equal(table[:, 7:9], fb["tau_ref"])
    np.testing.assert_array_equal(table[:, 10:].reshape(-1, 2, 8), fb["gains"])
    assert table[:, 9].sum() == pytest.approx(3.0 + fb["hold"], abs=1e-12)
    assert np.all(table[-fb["hold_steps"] :, 7:9] == 0.0)  # nothing fed forward on the hold


def _tool_pose(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    mujoco.mj_kinematics(model, data)
    theta = float(np.sum(data.qpos))
    return np.array([*data.site("tool").xpos[:2], theta])


@pytest.mark.parametrize("case", ["feedback", "loaded"])
def test_open_loop_torques_replayed_in_mujoco_land_where_the_response_says(
    plans: tuple[TestClient, dict[str, Any]], case: str
) -> None:
    """The CSV's feedforward held for each control step on the MJCF in MuJoCo (RK4, its
    own gravity and damping): it lands at t_f and after the hold where the planner's own
    open-loop check says."""
    client, bodies = plans
    body = bodies[case]
    model = mujoco.MjModel.from_xml_string(client.get(f"/plans/{body['id']}/arm.mjcf").text)
    data = mujoco.MjData(model)
    _, table = _table(client, body["id"])
    data.qpos[:], data.qvel[:] = table[0, 1:4], table[0, 4:7]
    goal = np.array([1.0, 1.0, 0.0])
    plan_steps = len(table) - body["feedback"]["hold_steps"]
    at_end = None
    for k, row in enumerate(table):
        data.ctrl[:] = row[7:9]
        model.opt.timestep = row[9] / SUBSTEPS
        for _ in range(SUBSTEPS):
            mujoco.mj_step(model, data)
        if k + 1 == plan_steps:
            at_end = _tool_pose(model, data) - goal
    after_hold = _tool_pose(model, data) - goal
    report = body["feedback"]["open_loop"]
    assert at_end is not None
    print(
        f"[mujoco] open loop at t_f {np.abs(at_end).max():.3e}, after hold "
        f"{np.abs(after_hold).max():.3e}; planner {report['final_pose_error_max']:.3e}, "
        f"differences {np.abs(at_end - report['final_pose_error']).max():.1e}, "
        f"{np.abs(after_hold - report['hold_pose_error']).max():.1e}"
    )
    np.testing.assert_allclose(at_end, report["final_pose_error"], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(after_hold, report["hold_pose_error"], rtol=1e-7, atol=1e-9)
    state = np.concatenate([data.qpos, data.qvel])
    np.testing.assert_allclose(state, report["states"][-1], rtol=1e-7, atol=1e-8)


def test_urdf_of_the_plans_arm_loads_in_pinocchio(plans: tuple[TestClient, dict[str, Any]]) -> None:
    client, bodies = plans
    response = client.get(f"/plans/{bodies['arm']['id']}/arm.urdf")
    assert response.status_code == 200 and response.headers["content-type"] == "application/xml"
    assert "attachment" in response.headers["content-disposition"]
    model = pinocchio.buildModelFromXML(response.text)
    data = model.createData()
    q = np.array([0.3, -1.2, 2.1])
    m = pinocchio.crba(model, data, q)
    m = np.triu(m) + np.triu(m, 1).T
    np.testing.assert_allclose(m, mass_matrix(Arm(), q), rtol=0, atol=1e-12)
    assert bodies["arm"]["arm"]["percussion"] == pytest.approx(Arm().percussion, abs=1e-15)
    assert math.isclose(Arm().percussion, 0.325)
    assert "inertia in kg m^2 about the centre of mass" in bodies["arm"]["arm"]["conventions"]


def test_a_chained_plan_has_no_arm(plans: tuple[TestClient, dict[str, Any]]) -> None:
    client, bodies = plans
    for name in ("arm.urdf", "arm.mjcf"):
        response = client.get(f"/plans/{bodies['chained']['id']}/{name}")
        assert response.status_code == 404
        assert (response.json()["code"], response.json()["argument"]) == (
            "not_an_arm_plan",
            "plan_id",
        )


def test_csv_with_the_observer_names_its_gain_columns(tmp_path: Path) -> None:
    """With ``feedback.integral`` the gains end with the columns on c and beta: the
    header names all 2 (8 + 2 d) of them and the rows carry them."""
    request = SECTION4 | {"feedback": {"rate": 100, "hold": 0.1, "integral": True}}
    with make_client(tmp_path / "store") as client:
        response = client.post("/plan", json=request)
        assert response.status_code == 200, response.text[:300]
        body = response.json()
        header, table = _table(client, body["id"])
    assert tuple(header) == (
        *MANIPULATOR_COLUMNS,
        "dt_s",
        *gain_columns("manipulator", 1, integral=True),
    )
    assert len(header) == 9 + 1 + 2 * 10 and header[-2:] == ["K2_c_1", "K2_beta_rad_per_s"]
    np.testing.assert_array_equal(table[:, 10:].reshape(-1, 2, 10), body["feedback"]["gains"])
