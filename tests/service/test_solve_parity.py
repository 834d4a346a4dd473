"""planner.solve, called as a Python user would, gives what POST /plan gives.

Every request of README.md and docs/features.md is written twice: as JSON for the
service and as a hand-built :class:`planner.Problem`. The numbers must agree field by
field (the service maps, it does not compute).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from planner import (
    Arm,
    ArmLimits,
    ArmProblem,
    ArmSolution,
    ChainedLimits,
    ChainedProblem,
    Circle,
    Holonomy,
    Problem,
    TaskPose,
    solve,
)

TASK0 = {"x": 0, "y": 0, "theta": 0}
TASK1 = {"x": 1, "y": 1, "theta": 0}
DISC = Circle(center=(1.6, 0.1), radius=0.08)
DISC_JSON = {"type": "circle", "center": [1.6, 0.1], "radius": 0.08}
ARM = {"start": TaskPose(0, 0, 0), "goal": TaskPose(1, 1, 0), "arm": Arm()}
CHAINED = {"start": (0, 0, 0), "goal": (1, 1, 1)}
CHAINED_JSON = {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1]}
ARM_JSON = {"system": "manipulator", "start": TASK0, "goal": TASK1}

CASES: dict[str, tuple[dict[str, Any], Problem]] = {
    "readme_chained": (CHAINED_JSON | {"duration": 4.0}, ChainedProblem(**CHAINED, duration=4.0)),
    "readme_arm_48": (
        ARM_JSON | {"duration": 3.0, "holonomy": {"form": "48", "sign": "upper"}},
        ArmProblem(**ARM, duration=3.0, holonomy=Holonomy(form="48", sign="upper")),
    ),
    "readme_arm_limits_obstacle": (
        ARM_JSON
        | {
            "holonomy": {"form": "48"},
            "limits": {"tau1_max": 20, "tau2_max": 5},
            "obstacles": [DISC_JSON],
        },
        ArmProblem(
            **ARM,
            holonomy=Holonomy(form="48"),
            limits=ArmLimits(tau1_max=20, tau2_max=5),
            obstacles=(DISC,),
        ),
    ),
    "features_chained_limits": (
        CHAINED_JSON | {"limits": {"u1_max": 3.0, "u2_max": 3.0}},
        ChainedProblem(**CHAINED, limits=ChainedLimits(u1_max=3.0, u2_max=3.0)),
    ),
    "features_arm_limits": (
        ARM_JSON
        | {"holonomy": {"form": "48"}, "limits": {"tau1_max": 20, "tau2_max": 5, "q2_dot_max": 2}},
        ArmProblem(
            **ARM,
            holonomy=Holonomy(form="48"),
            limits=ArmLimits(tau1_max=20, tau2_max=5, q2_dot_max=2),
        ),
    ),
    "features_select": (
        CHAINED_JSON | {"duration": 4.0, "select": "effort"},
        ChainedProblem(**CHAINED, duration=4.0, select="effort"),
    ),
    "features_smooth": (
        CHAINED_JSON | {"duration": 4.0, "smooth": True},
        ChainedProblem(**CHAINED, duration=4.0, smooth=True),
    ),
    "features_refine": (
        CHAINED_JSON | {"duration": 4.0, "refine": True},
        ChainedProblem(**CHAINED, duration=4.0, refine=True),
    ),
    "features_refine_smooth": (
        CHAINED_JSON | {"duration": 4.0, "refine": True, "smooth": True},
        ChainedProblem(**CHAINED, duration=4.0, refine=True, smooth=True),
    ),
    "features_chart": (
        {
            "system": "manipulator",
            "holonomy": {"form": "48"},
            "duration": 3.0,
            "start": {"x": 0.5, "y": 0.3, "theta": 1.3963},
            "goal": {"x": 0.8, "y": 0.6, "theta": 1.7453},
        },
        ArmProblem(
            start=TaskPose(0.5, 0.3, 1.3963),
            goal=TaskPose(0.8, 0.6, 1.7453),
            arm=Arm(),
            holonomy=Holonomy(form="48"),
            duration=3.0,
        ),
    ),
    "features_obstacle": (
        ARM_JSON | {"duration": 3.0, "holonomy": {"form": "48"}, "obstacles": [DISC_JSON]},
        ArmProblem(**ARM, duration=3.0, holonomy=Holonomy(form="48"), obstacles=(DISC,)),
    ),
    "section4_without_form": (
        ARM_JSON | {"duration": 3.0},
        ArmProblem(**ARM, duration=3.0),
    ),
}


def _same(a: Any, b: Any, where: str) -> None:
    np.testing.assert_allclose(
        np.asarray(a, float), np.asarray(b, float), rtol=1e-12, atol=1e-14, err_msg=where
    )


@pytest.mark.parametrize("name", sorted(CASES))
def test_solve_matches_post_plan(client, name: str) -> None:
    request, problem = CASES[name]
    body = client.post("/plan", json=request).json()
    assert "code" not in body, body
    solution = solve(problem)
    validation = solution.validate()
    final = solution.plan
    _same(body["duration"], final.duration, "duration")
    _same(body["effort"]["effort"], final.effort, "effort")
    _same(body["effort"]["peak_u"], final.peak_input, "peak_u")
    _same(body["trajectory"]["t"], solution.times, "t")
    _same(body["trajectory"]["xi"], solution.trajectory.xi, "xi")
    _same(body["trajectory"]["u"], solution.trajectory.u, "u")
    _same(body["final_state"]["xi"], final.final_state[:3], "final xi")
    schedule = body["schedule"]
    assert (schedule["form"], schedule["sign"]) == (solution.seed.form.name, solution.seed.sign)
    assert body["form_choice"]["form"] == solution.form.form
    assert body["form_choice"]["rule"] == solution.form.rule
    _same(schedule["ratio"], solution.seed.ratio, "ratio")
    assert body["validation"]["passed"] is validation.passed is True
    _same(body["validation"]["final_error"], validation.chained.final_error, "final_error")
    if solution.selection is None:
        assert body["selection"] is None
    else:
        assert body["selection"]["chosen"] == solution.selection.chosen
        assert len(body["selection"]["candidates"]) == len(solution.selection.candidates)
    if solution.limits is None:
        assert body["limits"] is None
    else:
        _same(body["limits"]["shortest_duration"], solution.limits.shortest_duration, "T*")
        assert body["limits"]["satisfied"] is solution.limits.satisfied is True
    if not isinstance(solution, ArmSolution) or solution.clearance is None:
        assert body.get("clearance") is None
    else:
        _same(body["clearance"]["distance"], solution.clearance.distance, "clearance")
        _same(body["clearance"]["lower_bound"], solution.clearance.lower_bound, "bound")
    if isinstance(solution, ArmSolution):
        full = solution.validate().full_dynamics
        _same(body["trajectory"]["q"], solution.trajectory.q, "q")
        _same(body["trajectory"]["tau"], solution.trajectory.tau[:, :2], "tau")
        _same(body["chart_rotation"], solution.arm_plan.chart_rotation, "phi")
        _same(body["validation"]["full_dynamics"]["final_error_chi"], full.final_error_chi, "chi")


def test_features_numbers_hold() -> None:
    """The figures docs/features.md quotes."""
    shortest = solve(CASES["features_chained_limits"][1])
    assert shortest.duration == pytest.approx(8.2815, abs=5e-5)
    arm = solve(CASES["features_arm_limits"][1])
    assert arm.duration == pytest.approx(4.549, abs=5e-4)
    assert arm.limits is not None and arm.limits.binding == "tau2"
    avoid = solve(CASES["features_obstacle"][1])
    assert avoid.clearance is not None
    assert avoid.clearance.distance == pytest.approx(0.260, abs=5e-4)
    assert avoid.seed.sign == "lower"
