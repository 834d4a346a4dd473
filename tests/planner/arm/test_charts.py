"""Rotated charts: (67) is invariant under rotating the task frame, so a rotated chart
plans orientations the fixed chart cannot, and the full dynamics still land."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.arm.arm_plan import JointPose, TaskPose, plan_arm
from planner.arm.charts import from_chart, rate_from_chart, to_chart
from planner.arm.kinematics import task_pose
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.errors import SingularOrientationError

ARM = Arm()


@settings(max_examples=50, deadline=None)
@given(
    chi=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3, 3)),
    phi=st.floats(-4, 4),
)
def test_to_and_from_chart_are_inverse_rotations(chi, phi) -> None:
    pose = np.array(chi)
    chart = to_chart(pose, phi)
    assert -math.pi <= chart[2] < math.pi
    back = from_chart(chart, phi)
    assert np.allclose(back[:2], pose[:2], atol=1e-12)
    turns = (back[2] - pose[2]) / (2 * math.pi)
    assert abs(turns - round(turns)) < 1e-12
    # the convention: x' = cos x + sin y, y' = -sin x + cos y
    c, s = math.cos(phi), math.sin(phi)
    assert chart[0] == pytest.approx(c * chi[0] + s * chi[1], abs=1e-12)
    assert chart[1] == pytest.approx(-s * chi[0] + c * chi[1], abs=1e-12)
    assert np.allclose(rate_from_chart(np.array([1.0, 0.0, 0.3]), phi), [c, s, 0.3])


def _lands(p, tol=1e-8) -> None:
    result = simulate_arm(p, p.chained.sample_times(20))
    assert result.success, result.message
    assert result.final_error_chi < tol
    assert result.final_error_chi_dot < tol
    assert result.max_deviation_chi < tol
    assert result.max_passive_residual < 1e-9


def test_80_to_100_degrees_plans_in_a_rotated_chart_and_lands() -> None:
    start = TaskPose(0.5, 0.3, math.radians(80))
    goal = TaskPose(0.8, 0.6, math.radians(100))
    with pytest.raises(SingularOrientationError):
        plan_arm(ARM, start, goal, 3.0, chart_rotation=0.0)
    p = plan_arm(ARM, start, goal, 3.0)  # default: rotate because the fixed chart cannot
    assert p.chart_rotation != 0.0
    traj = p.evaluate(np.linspace(0, 3, 301))
    assert np.allclose(traj.chi[0], start.as_array(), atol=1e-12)
    assert np.allclose(traj.chi[-1], goal.as_array(), atol=1e-12)
    margin = math.pi / 2 - np.max(np.abs(np.arctan(traj.xi[:, 1])))
    assert margin > 1.0  # the chart is centred on the motion: far from its singularity
    _lands(p)


def test_auto_rotation_is_no_worse_than_any_fixed_one() -> None:
    start, goal = TaskPose(0.5, 0.3, 0.9), TaskPose(0.8, 0.6, 1.3)
    auto = plan_arm(ARM, start, goal, 3.0, chart_rotation="auto")

    def margin(p) -> float:
        xi = p.evaluate(np.linspace(0, 3, 513)).xi
        return math.pi / 2 - float(np.max(np.abs(np.arctan(xi[:, 1]))))

    best = margin(auto)
    for phi in np.linspace(0.0, 2.2, 8):
        try:
            other = plan_arm(ARM, start, goal, 3.0, chart_rotation=float(phi))
            assert margin(other) <= best + 1e-3
        except (SingularOrientationError, ValueError):
            continue
    _lands(auto)


def test_default_keeps_the_fixed_chart_when_it_works() -> None:
    p = plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48")
    assert p.chart_rotation == 0.0


@pytest.mark.parametrize("phi", [0.3, 0.8])
def test_any_fixed_rotation_lands_and_reports_chart_coordinates(phi) -> None:
    q0 = (0.4, -2.0, 1.9)
    chi0 = task_pose(ARM, np.array(q0))
    goal = TaskPose(chi0[0] + 0.2, chi0[1] - 0.1, float(chi0[2]) + 0.3)
    p = plan_arm(ARM, JointPose(q0), goal, 2.5, chart_rotation=phi)
    assert p.chart_rotation == phi
    xi0 = p.chained.start
    chart = to_chart(chi0, phi)
    assert xi0 == pytest.approx([chart[0] - ARM.percussion, math.tan(chart[2]), chart[1]])
    assert np.array_equal(p.evaluate(0.0).q[0], np.array(q0))
    _lands(p)


@pytest.mark.parametrize("turns", [0, 1, -2])
def test_a_chart_2pi_away_is_the_same_chart(turns: int) -> None:
    # Review finding: phi + 2 pi used to shift theta (and q3) by 2 pi.
    start, goal = TaskPose(0.5, 0.3, 1.3963), TaskPose(0.8, 0.6, 1.7453)
    ref = plan_arm(ARM, start, goal, 3.0, form="48", chart_rotation=1.0)
    other = plan_arm(ARM, start, goal, 3.0, form="48", chart_rotation=1.0 + 2 * math.pi * turns)
    t = np.linspace(0, 3, 31)
    np.testing.assert_allclose(other.evaluate(t).q, ref.evaluate(t).q, atol=1e-12)
    assert other.evaluate(0.0).chi[0, 2] == pytest.approx(start.theta, abs=1e-15)


def test_auto_chart_keeps_a_task_start_orientation_as_given() -> None:
    p = plan_arm(ARM, TaskPose(0.3, 0.5, 3.0), TaskPose(0.4, 0.6, 3.1), 3.0, form="48")
    assert p.chart_rotation != 0.0
    assert p.evaluate(0.0).chi[0, 2] == pytest.approx(3.0, abs=1e-15)
