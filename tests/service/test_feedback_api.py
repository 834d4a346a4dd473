"""POST /plan with 'feedback' and 'robustness': the contract and its refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .conftest import CHAINED, SECTION4, make_client

ARM = SECTION4 | {"sample_rate": 10.0}


@pytest.fixture(scope="module")
def arm_body(tmp_path_factory: pytest.TempPathFactory) -> dict:
    with make_client(tmp_path_factory.mktemp("fb") / "s") as client:
        response = client.post(
            "/plan",
            json=ARM | {"feedback": {}, "robustness": {"samples": 8, "seed": 3, "mass": 0.02}},
        )
        assert response.status_code == 200, response.text[:500]
        return response.json()


def test_feedback_has_reference_gains_and_both_loops(arm_body: dict) -> None:
    fb = arm_body["feedback"]
    n = len(fb["t"])
    # the defaults: one step of delay, a 0.5 s hold
    assert fb["rate"] == 1000.0 and n == 3500 and fb["hold_steps"] == 500
    assert fb["delay_steps"] == 1 and fb["hold"] == pytest.approx(0.5, abs=1e-12)
    assert np.array(fb["state_ref"]).shape == (n, 6)
    assert np.array(fb["tau_ref"]).shape == (n, 2)
    assert np.array(fb["gains"]).shape == (n, 2, 8)
    closed, open_ = fb["closed_loop"], fb["open_loop"]
    assert np.array(closed["states"]).shape == (n + 1, 6)
    assert np.array(closed["torques"]).shape == (n, 2)
    assert closed["final_pose_error_max"] < 1e-5  # the nominal arm, closed loop
    assert closed["final_pose_error_max"] < open_["final_pose_error_max"]
    # the reference starts at the plan's start and the gains are not zero
    np.testing.assert_allclose(fb["state_ref"][0][:3], arm_body["trajectory"]["q"][0], atol=1e-12)
    assert np.abs(np.array(fb["gains"])).max() > 1.0
    # the delay margin (18 steps of 1 ms with the defaults, docs/features.md) and the hold
    assert fb["delay_margin"] == pytest.approx(0.018) and not fb["delay_margin_capped"]
    assert closed["hold_pose_error_max"] < 1e-5 and closed["hold_speed_max"] < 1e-5
    assert closed["final_pose_error"] != closed["hold_pose_error"]
    assert closed["saturated_fraction"] == 0.0  # no limits: nothing clipped
    assert closed["peak_demanded_torque"] == closed["peak_torques"]


def test_limits_clip_the_closed_loop(tmp_path: Path) -> None:
    """The torque-limited Section 4 plan (|tau2| <= 5 N m): every applied torque within
    it, closed loop and in the Monte Carlo, the demand above it reported."""
    body = ARM | {
        "duration": None,
        "limits": {"tau2_max": 5.0},
        "feedback": {"rate": 100, "delay_steps": 2, "hold": 0.2, "integral": True},
        "robustness": {
            "samples": 4,
            "seed": 1,
            "mass": 0.05,
            "damping": [0.0, 0.0, 0.005],
            "friction": 0.001,
            "gravity": 0.01,
        },
    }
    with make_client(tmp_path / "s") as client:
        response = client.post("/plan", json=body)
    assert response.status_code == 200, response.text[:500]
    plan = response.json()
    fb = plan["feedback"]
    assert fb["delay_steps"] == 2 and fb["hold_steps"] == 20
    assert fb["integral"] and np.array(fb["gains"]).shape[1:] == (2, 12)  # 6 + 2 d + c, beta
    observer, n = fb["observer"], len(fb["t"])
    assert np.array(observer["transition"]).shape == (n, 6, 6)
    assert np.array(observer["input_matrix"]).shape == (n, 6, 2)
    assert np.array(observer["disturbance_input"]).shape == (n, 6)
    assert np.array(observer["observer_gain"]).shape == (n, 6)
    assert np.array(observer["load_shape"]).shape == (n,)
    assert np.array(observer["observer_covariance"]).shape == (2, 2)
    closed = fb["closed_loop"]
    assert np.max(np.abs(np.array(closed["torques"])[:, 1])) <= 5.0
    assert closed["peak_demanded_torque"][1] >= closed["peak_torques"][1]
    assert 0.0 <= closed["saturated_fraction"] < 0.1
    assert plan["robustness"]["closed_loop"]["peak_torque2"]["max"] <= 5.0
    worst = plan["robustness"]["worst"]  # the unknown loads it drew
    assert worst["damping"][:2] == [0.0, 0.0] and 0.0 < worst["damping"][2] <= 0.005
    assert all(0.0 < f <= 0.001 for f in worst["friction"])
    assert 0.0 < np.hypot(*worst["gravity"]) <= 0.01


def test_robustness_reports_both_loops_and_the_worst_sample(arm_body: dict) -> None:
    mc = arm_body["robustness"]
    assert mc["samples"] == 8 and mc["seed"] == 3
    closed, open_ = mc["closed_loop"], mc["open_loop"]
    for run in (closed, open_):
        spread = run["final_pose_error"]
        assert spread["p50"] <= spread["p95"] <= spread["max"]
        for figure in ("final_pose_error", "final_speed", "peak_torque1", "peak_torque2"):
            assert run[figure]["n"] == 8
            assert run[figure]["p95_upper"] is None  # below 59 samples: no bound
    assert closed["final_pose_error"]["max"] < 1e-2 < open_["final_pose_error"]["p50"]
    worst = mc["worst"]
    assert 0 <= worst["index"] < 8 and max(abs(m) for m in worst["mass"]) <= 0.02
    assert worst["damping"] == worst["friction"] == [0.0] * 3 and worst["gravity"] == [0.0] * 2
    assert arm_body["feedback"]["integral"] is False and arm_body["feedback"]["observer"] is None


def test_64_samples_bound_the_p95_by_their_maximum(tmp_path: Path) -> None:
    """docs/features.md's chained Monte Carlo (64 samples, seed 0): n and p95_upper per
    statistic, the bound being X_(64), the max."""
    body = CHAINED | {
        "robustness": {"samples": 64, "seed": 0, "q0": 0.01, "input_gain": 0.02, "noise": 1e-4}
    }
    with make_client(tmp_path / "s") as client:
        response = client.post("/plan", json=body)
    assert response.status_code == 200, response.text[:300]
    mc = response.json()["robustness"]
    for run in (mc["closed_loop"], mc["open_loop"]):
        for figure in run.values():
            assert figure["n"] == 64 and figure["p95_upper"] == figure["max"]
            assert figure["p95"] <= figure["p95_upper"]


def test_the_monte_carlo_is_deterministic_for_a_seed(tmp_path: Path) -> None:
    body = CHAINED | {"robustness": {"samples": 4, "seed": 7, "q0": 0.01}}
    with make_client(tmp_path / "a") as a, make_client(tmp_path / "b") as b:
        assert a.post("/plan", json=body).content == b.post("/plan", json=body).content


def test_feedforward_sample_holds_the_plans_torque_at_each_step_start(tmp_path: Path) -> None:
    """``feedback.feedforward``: "average" (default) holds the step's mean torque,
    "sample" the torque at its start (planner.FeedbackOptions.feedforward)."""
    with make_client(tmp_path / "s") as client:
        bodies = {
            mode: client.post(
                "/plan", json=ARM | {"feedback": {"rate": 100, "feedforward": mode}}
            ).json()
            for mode in ("average", "sample")
        }
        default = client.post("/plan", json=ARM | {"feedback": {"rate": 100}}).json()
    assert default["feedback"]["tau_ref"] == bodies["average"]["feedback"]["tau_ref"]
    average = np.array(bodies["average"]["feedback"]["tau_ref"])
    sample = np.array(bodies["sample"]["feedback"]["tau_ref"])
    assert average.shape == sample.shape and not np.array_equal(average, sample)
    # sampled at t_k: the torque of the plan's first sample, which is at t = 0
    np.testing.assert_allclose(sample[0], bodies["sample"]["trajectory"]["tau"][0], atol=1e-12)
    assert bodies["sample"]["feedback"]["closed_loop"]["final_pose_error_max"] < 1e-3


@pytest.mark.parametrize(
    ("change", "argument"),
    [
        ({"feedback": {"q": [1, 1, 1, 1, 1, 0]}}, "feedback.q.5"),  # the schema: [1e-12, 1e12]
        ({"feedback": {"r": [-1, 1]}}, "feedback.r.0"),
        ({"feedback": {"rate": 20_000}}, "feedback.rate"),
        ({"feedback": {"rate": 1.0}}, "feedback.rate"),  # below the plan's resolution
        ({"feedback": {"delay_steps": 11}}, "feedback.delay_steps"),
        ({"feedback": {"delay_steps": 1.5}}, "feedback.delay_steps"),
        ({"feedback": {"hold": -0.5}}, "feedback.hold"),
        ({"feedback": {"hold": 11}}, "feedback.hold"),
        ({"robustness": {"samples": 10_000}}, "robustness.samples"),
        ({"robustness": {"samples": 4, "mass": -0.1}}, "robustness.mass"),
        ({"robustness": {"samples": 4, "damping": -0.1}}, "robustness.damping"),
        ({"robustness": {"samples": 4, "friction": [0.1, 0.1]}}, "robustness.friction"),
        ({"robustness": {"samples": 4, "gravity": -1.0}}, "robustness.gravity"),
        ({"feedback": {"integral": 1}}, "feedback.integral"),
        ({"feedback": {"feedforward": "mean"}}, "feedback.feedforward"),
    ],
)
def test_bad_feedback_input_is_a_422_naming_the_field(
    tmp_path: Path, change: dict, argument: str
) -> None:
    with make_client(tmp_path / "s") as client:
        response = client.post("/plan", json=CHAINED | change)
    assert response.status_code == 422, response.text[:300]
    body = response.json()
    assert body["argument"] == argument, body


_WEIGHT = st.one_of(
    st.integers(-12, 12).map(lambda k: 10.0**k),  # the accepted range, every decade
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([1e300, 1e-300, 1e-12, 1e12, 1e-13, 1.1e12, 5e-324, 0.0, -1.0]),
)


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    q=st.lists(_WEIGHT, min_size=6, max_size=6),
    r=st.lists(_WEIGHT, min_size=2, max_size=2),
    q_final=st.one_of(st.none(), st.lists(_WEIGHT, min_size=6, max_size=6)),
)
def test_any_weights_get_a_plan_or_a_422_naming_them(
    tmp_path_factory: pytest.TempPathFactory, q: list, r: list, q_final: list | None
) -> None:
    """The issue's 500 (q 1e300, r 1e-300: NaN gains, then the log writer's ValueError):
    any weights give a validated plan with finite gains, or a 422 on a weight field."""
    feedback = {"rate": 50.0, "q": q, "r": r} | ({"q_final": q_final} if q_final else {})
    body = CHAINED | {"duration": 1.0, "sample_rate": 20.0, "feedback": feedback}
    with make_client(tmp_path_factory.mktemp("w") / "s") as client:
        response = client.post("/plan", json=body)
        if response.status_code == 200:
            gains = np.array(response.json()["feedback"]["gains"], dtype=float)
            assert np.all(np.isfinite(gains))
            assert client.get(response.json()["log_url"]).status_code == 200
            return
    assert response.status_code == 422, response.text[:300]
    error = response.json()
    assert error["code"] in {"request_invalid", "invalid_input"}, error
    assert error["argument"].split(".")[:2][0] == "feedback", error
    assert error["argument"].split(".")[1] in {"q", "r", "q_final"}, error


def test_a_robustness_run_past_the_deadline_is_a_503_and_nothing_is_stored(tmp_path: Path) -> None:
    body = ARM | {"robustness": {"samples": 256, "mass": 0.02}}
    with make_client(tmp_path / "s", request_timeout=0.3) as client:
        response = client.post("/plan", json=body)
        assert response.status_code == 503 and response.json()["code"] == "plan_timeout"
    assert not list((tmp_path / "s").rglob("*.json"))


def test_the_log_plots_reference_against_closed_loop(tmp_path: Path) -> None:
    from .test_plan_logs import read_log

    body = ARM | {"feedback": {"rate": 500}, "robustness": {"samples": 4, "mass": 0.02}}
    with make_client(tmp_path / "s") as client:
        plan = client.post("/plan", json=body).json()
        log = client.get(plan["log_url"]).content
    _, messages, times, _, _ = read_log(log)
    fb = plan["feedback"]
    n = len(fb["t"])
    assert len(messages["/feedback"]) == n and len(messages["/closed_loop"]) == n + 1
    first = messages["/feedback"][0]
    assert first["q1_ref"] == fb["state_ref"][0][0] and first["k2_6"] == fb["gains"][0][1][5]
    last = messages["/closed_loop"][-1]
    assert last["q3"] == fb["closed_loop"]["states"][-1][2]
    assert "worst_q1" in last and "worst_tau2" in last
    assert times["/closed_loop"][-1] == round((plan["duration"] + fb["hold"]) * 1e9)
    # the tracking errors, against the response's states and reference
    ref = np.asarray(fb["state_ref"])[:, :3]
    for field, run in (("error", "closed_loop"), ("open_error", "open_loop")):
        states = np.asarray(fb[run]["states"])[:n, :3]
        logged = [m[field] for m in messages["/closed_loop"][:n]]
        np.testing.assert_array_equal(logged, np.max(np.abs(states - ref), axis=1))
    # the Monte Carlo's envelope: 400 windows of the control times, to the hold's end; the
    # worst closed-loop curve is the window maxima of the worst sample's logged states
    envelope = messages["/feedback/envelope"]
    assert len(envelope) == 400 and times["/feedback/envelope"][-1] == times["/closed_loop"][-1]
    for m in envelope:
        for loop in ("closed", "open"):
            assert 0.0 <= m[f"{loop}_p50"] <= m[f"{loop}_p95"]
        assert m["closed_p95"] < m["open_p95"]
    worst = np.array([[m[f"worst_q{i}"] for i in (1, 2, 3)] for m in messages["/closed_loop"]])
    error = np.max(np.abs(worst[:n] - ref), axis=1)
    starts = np.floor(np.arange(400) * ((n + 1) / 400)).astype(int)
    maxima = np.maximum.reduceat(error, starts)  # the last window also holds t_f: left out
    np.testing.assert_allclose([m["closed_worst"] for m in envelope[:-1]], maxima[:-1], rtol=1e-12)
