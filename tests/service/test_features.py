"""Beyond the paper through POST /plan: select, smooth, limits, refine, charts, obstacles.

Every feature is checked by what the service itself reports (its validation must still
pass) and by recomputing the claim independently here.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pydantic import TypeAdapter

from service.contract import PlanResponse
from tests.service.conftest import CHAINED, SECTION4, mcap_doctor, pymcap_cli
from tests.service.test_plan_logs import read_log

RESPONSE = TypeAdapter(PlanResponse)


def _post(client, body, status=200):
    response = client.post("/plan", json=body)
    assert response.status_code == status, response.text[:500]
    data = response.json()
    if status == 200:
        RESPONSE.validate_python(data)  # the declared contract, every new field included
        assert data["validation"]["passed"], data["validation"]
    return data


def test_defaults_report_the_new_fields_without_changing_the_plan(client) -> None:
    data = _post(client, CHAINED)
    assert data["selection"] is None and data["limits"] is None and data["refinement"] is None
    assert data["schedule"]["form"] == "42" and data["schedule"]["chebyshev"] is None
    # (42) has a cosine in u2: it jumps at 2 s, 3 s and 4 s
    assert not data["smoothness"]["continuous"]
    assert [j["t"] for j in data["smoothness"]["input_jumps"]] == [2.0, 3.0, 4.0]


@pytest.mark.parametrize("criterion", ["effort", "peak"])
def test_select_finds_a_cheaper_plan_and_reports_every_candidate(client, criterion) -> None:
    default = _post(client, CHAINED)
    data = _post(client, CHAINED | {"select": criterion})
    sel = data["selection"]
    assert sel["criterion"] == criterion and len(sel["candidates"]) == 9 * 2 * 6
    key = (lambda c: c["effort"]) if criterion == "effort" else (lambda c: max(c["peak_u"]))
    chosen = sel["candidates"][sel["chosen"]]
    assert key(chosen) <= min(key(c) for c in sel["candidates"]) * (1 + 1e-9)  # ties: first
    assert data["effort"]["effort"] == chosen["effort"]
    assert key(chosen) < key(default["effort"] | {"peak_u": default["effort"]["peak_u"]})


def test_select_refuses_the_parameters_it_chooses(client) -> None:
    for field, value in (
        ("ratio", 2.0),
        ("holonomy", {"form": "43"}),
        ("phase_order", ["xi1", "xi2", "xi3"]),
    ):
        data = _post(client, CHAINED | {"select": "effort", field: value}, status=422)
        assert data["code"] == "conflicting_options" and data["argument"] == field


def test_smooth_plans_have_continuous_inputs(client) -> None:
    data = _post(client, CHAINED | {"smooth": True})
    assert data["schedule"]["form"] == "rectangle"
    assert data["smoothness"] == {"continuous": True, "input_jumps": []}
    u = np.array(data["trajectory"]["u"])
    assert np.all(u[0] == 0) and np.all(u[-1] == 0)
    assert np.max(np.abs(np.diff(u, axis=0))) < 0.2 * np.max(np.abs(u))  # no step at 100 Hz
    refused = _post(client, CHAINED | {"smooth": True, "holonomy": {"form": "42"}}, status=422)
    assert refused["code"] == "conflicting_options"
    both = _post(client, CHAINED | {"smooth": True, "select": "effort"})
    assert {c["form"] for c in both["selection"]["candidates"]} == {"rectangle"}


def test_limits_check_a_given_duration_and_choose_an_open_one(client) -> None:
    limits = {"u1_max": 3.0, "u2_max": 2.0}
    refused = _post(client, CHAINED | {"limits": limits}, status=422)
    assert refused["code"] == "limits_violated" and refused["argument"] == "limits"
    given = _post(client, CHAINED | {"limits": limits | {"enforce": False}})
    report = given["limits"]
    assert f"{report['shortest_duration']:.6g} s" in refused["detail"]
    assert "u1 peaks at" in refused["detail"] and "enforce" in refused["detail"]
    assert not report["satisfied"] and not report["duration_from_limits"]
    peaks = given["effort"]["peak_u"]
    assert [b["peak"] for b in report["bounds"]] == peaks
    assert report["bounds"][0]["utilization"] == pytest.approx(peaks[0] / 3.0)
    open_body = {k: v for k, v in CHAINED.items() if k != "duration"} | {"limits": limits}
    chosen = _post(client, open_body)
    assert chosen["limits"]["duration_from_limits"] and chosen["limits"]["satisfied"]
    assert chosen["duration"] == pytest.approx(report["shortest_duration"], rel=1e-12)
    assert max(
        p / m for p, m in zip(chosen["effort"]["peak_u"], (3.0, 2.0), strict=True)
    ) == pytest.approx(1.0)
    # the sampled inputs never exceed the bounds either
    u = np.abs(np.array(chosen["trajectory"]["u"]))
    assert np.all(u <= np.array([3.0, 2.0]) * (1 + 1e-12))


def test_open_duration_needs_limits_and_a_reachable_bound(client) -> None:
    body = {k: v for k, v in CHAINED.items() if k != "duration"}
    assert _post(client, body, status=422)["code"] == "duration_required"
    tiny = _post(client, body | {"limits": {"u1_max": 1e-9}}, status=422)
    assert tiny["code"] == "limits_unreachable" and tiny["argument"] == "limits"
    bad = _post(client, body | {"limits": {"u1_max": -1.0}}, status=422)
    assert bad["code"] == "request_invalid"


def test_arm_limits_set_the_duration_and_validation_still_lands(client) -> None:
    body = {k: v for k, v in SECTION4.items() if k != "duration"} | {
        "limits": {"tau1_max": 20.0, "tau2_max": 5.0, "q2_dot_max": 2.0}
    }
    data = _post(client, body)
    report = data["limits"]
    assert report["satisfied"] and report["duration_from_limits"]
    assert max(b["utilization"] for b in report["bounds"]) == pytest.approx(1.0, rel=1e-8)
    tau = np.abs(np.array(data["trajectory"]["tau"]))
    assert np.max(tau[:, 0]) <= 20.0 and np.max(tau[:, 1]) <= 5.0
    assert np.max(np.abs(np.array(data["trajectory"]["q_dot"])[:, 1])) <= 2.0


def test_headroom_keeps_the_arm_torques_below_their_share_and_lengthens_the_plan(client) -> None:
    limits = {"tau1_max": 20.0, "tau2_max": 5.0, "q2_dot_max": 2.0}
    body = {k: v for k, v in SECTION4.items() if k != "duration"}
    plain = _post(client, body | {"limits": limits})
    kept = _post(client, body | {"limits": limits | {"headroom": 0.2}})
    assert kept["duration"] == pytest.approx(plain["duration"] / math.sqrt(0.8), rel=1e-9)
    bounds = {b["name"]: b for b in kept["limits"]["bounds"]}
    assert bounds["tau2"]["headroom"] == 0.2 and bounds["tau2"]["allowed"] == pytest.approx(4.0)
    assert bounds["tau2"]["utilization"] == pytest.approx(1.0, rel=1e-8)
    assert bounds["q2_dot"]["headroom"] == 0.0 and bounds["q2_dot"]["allowed"] == 2.0
    assert {b["headroom"] for b in plain["limits"]["bounds"]} == {0.0}
    tau = np.abs(np.array(kept["trajectory"]["tau"]))
    assert np.max(tau[:, 0]) <= 0.8 * 20.0 and np.max(tau[:, 1]) <= 0.8 * 5.0


@pytest.mark.parametrize("headroom", [1.0, -0.1, "0.2", None])
def test_bad_headroom_is_a_422_naming_the_field(client, headroom) -> None:
    body = CHAINED | {"limits": {"u1_max": 3.0, "headroom": headroom, "enforce": False}}
    refused = _post(client, body, status=422)
    assert refused["code"] == "request_invalid" and refused["argument"] == "limits.headroom"


def test_rotated_chart_plans_80_to_100_degrees(client) -> None:
    body = SECTION4 | {
        "start": {"x": 0.5, "y": 0.3, "theta": math.radians(80)},
        "goal": {"x": 0.8, "y": 0.6, "theta": math.radians(100)},
    }
    fixed = _post(client, body | {"chart_rotation": 0.0}, status=422)
    assert fixed["code"] == "singular_orientation"
    data = _post(client, body)
    phi = data["chart_rotation"]
    assert phi != 0.0
    chi = np.array(data["trajectory"]["chi"])
    xi = np.array(data["trajectory"]["xi"])
    assert chi[-1, 2] == pytest.approx(math.radians(100), abs=1e-12)
    # xi is in the chart: xi1 + K = x', xi2 = tan(theta - phi), xi3 = y'
    c, s = math.cos(phi), math.sin(phi)
    np.testing.assert_allclose(xi[:, 2], -s * chi[:, 0] + c * chi[:, 1], atol=1e-12)
    np.testing.assert_allclose(xi[:, 1], np.tan(chi[:, 2] - phi), atol=1e-9)
    assert data["singularity"]["min_margin"] > 0.9  # fixed chart: 0.17 rad at the goal


OBSTACLE = {"type": "circle", "center": [1.6, 0.1], "radius": 0.08}
AROUND = SECTION4 | {"holonomy": {"form": "48"}}  # the sign is chosen with obstacles


def test_obstacles_choose_a_collision_free_ratio(client) -> None:
    data = _post(client, AROUND | {"obstacles": [OBSTACLE]})
    sel = data["selection"]
    assert sel["criterion"] == "clearance"
    default = [c for c in sel["candidates"] if c["ratio"] == 1.0 and c["sign"] == "upper"]
    assert default and not default[0]["feasible"]  # the paper's choice hits the obstacle
    chosen = sel["candidates"][sel["chosen"]]
    assert chosen["feasible"] and chosen["clearance"] > 0
    assert data["clearance"]["distance"] > 0.0
    # independent check on the returned joint samples: distance from every link to the disc
    q = np.array(data["trajectory"]["q"])
    base = np.array([0.2, 0.6])
    lengths = (1.0, 1.0, 0.6)
    angle = np.cumsum(q, axis=1)
    points = [np.broadcast_to(base, (len(q), 2))]
    for k, length in enumerate(lengths):
        points.append(points[-1] + length * np.stack([np.cos(angle[:, k]), np.sin(angle[:, k])], 1))
    centre = np.array(OBSTACLE["center"])
    s = np.linspace(0, 1, 201)[:, None, None]
    for a, b in itertools.pairwise(points):
        along = a[None] + s * (b - a)[None]
        d = np.linalg.norm(along - centre, axis=2).min() - OBSTACLE["radius"]
        assert d >= data["clearance"]["distance"] - 1e-3


def test_obstacles_that_block_everything_or_the_start_are_refused(client) -> None:
    start = _post(
        client,
        AROUND | {"obstacles": [{"type": "circle", "center": [0, 0], "radius": 0.1}]},
        status=422,
    )
    assert start["code"] == "collision" and start["argument"] == "start"
    wall = {"type": "polygon", "vertices": [[0.5, -0.02], [0.54, -0.02], [0.54, 0.02], [0.5, 0.02]]}
    blocked = _post(client, AROUND | {"obstacles": [wall]}, status=422)
    assert (blocked["code"], blocked["argument"]) == ("collision", "obstacles")
    bad = _post(
        client,
        AROUND | {"obstacles": [{"type": "polygon", "vertices": [[0, 0], [1, 0], [2, 0]]}]},
        status=422,
    )
    assert bad["code"] == "invalid_input"


def test_the_log_records_the_choices_and_draws_the_obstacles(client, tmp_path) -> None:
    data = _post(client, AROUND | {"obstacles": [OBSTACLE]})
    log = client.get(data["log_url"]).content
    _, messages, _, metadata, _ = read_log(log)
    plan = metadata["plan"]
    assert plan["obstacles"] == "1" and plan["select"] == "clearance"
    assert float(plan["clearance"]) == data["clearance"]["distance"]
    assert plan["chart_rotation"] == "0.0" and plan["continuous_inputs"] == "false"
    for scene in messages["/scene"]:
        arm, obstacles = scene["entities"]
        assert arm["id"] == "arm" and obstacles["id"] == "obstacles"
        (outline,) = obstacles["lines"]
        xy = np.array([[p["x"], p["y"]] for p in outline["points"]])
        np.testing.assert_allclose(np.hypot(*(xy - OBSTACLE["center"]).T), OBSTACLE["radius"])
    tool = pymcap_cli()
    if tool is not None:
        path = tmp_path / "plan.mcap"
        path.write_bytes(log)
        report = mcap_doctor(tool, path)
        assert report["returncode"] == 0, report["findings"]
        assert report["summary"]["errors"] == 0 and report["summary"]["warnings"] == 0


def test_obstacles_refuse_an_explicit_ratio_or_sign(client) -> None:
    for extra, argument in (
        ({"ratio": 2.0}, "ratio"),
        ({"holonomy": {"form": "48", "sign": "upper"}}, "holonomy"),
    ):
        data = _post(client, AROUND | {"obstacles": [OBSTACLE]} | extra, status=422)
        assert (data["code"], data["argument"]) == ("conflicting_options", argument)


def test_review_findings_on_option_handling(client) -> None:
    # smooth with a holonomy object that names only the sign: the smooth form is used
    data = _post(client, CHAINED | {"smooth": True, "holonomy": {"sign": "lower"}})
    assert data["schedule"]["form"] == "rectangle" and data["schedule"]["sign"] == "lower"
    # an open duration with no bound at all has nothing to be derived from
    body = {k: v for k, v in CHAINED.items() if k != "duration"}
    assert _post(client, body | {"limits": {}}, status=422)["code"] == "duration_required"
    # booleans are strict, like numbers
    for field in ("smooth", "refine"):
        assert _post(client, CHAINED | {field: 1}, status=422)["code"] == "request_invalid"


@pytest.mark.parametrize(
    ("goal", "limits"),
    [
        ({"x": 0.5, "y": 1.2, "theta": 0.3}, {"tau1_max": 20.0}),
        ({"x": 1, "y": 1, "theta": 0}, {"q1_dot_max": 1.5}),
    ],
)
def test_select_with_an_open_duration_keeps_its_choice(client, goal, limits) -> None:
    # Regression: candidates tied to the last bit used to be ranked on rounding, which
    # changes with the duration, so the final plan was not the one the duration was for.
    body = {k: v for k, v in SECTION4.items() if k not in ("duration", "holonomy")}
    data = _post(client, body | {"goal": goal, "select": "effort", "limits": limits})
    report = data["limits"]
    assert report["satisfied"] and report["duration_from_limits"]
    assert max(b["utilization"] for b in report["bounds"]) == pytest.approx(1.0, rel=1e-8)


def test_clearance_is_certified_between_samples(client) -> None:
    data = _post(client, AROUND | {"obstacles": [OBSTACLE]})
    c = data["clearance"]
    assert 0.0 < c["lower_bound"] < c["distance"]
    tiny = {"type": "circle", "center": [1.1075696646693256, 0.8807441963282727], "radius": 0.003}
    refused = _post(client, AROUND | {"sample_rate": 20.0, "obstacles": [tiny]}, status=422)
    assert (refused["code"], refused["argument"]) == ("collision", "obstacles")
