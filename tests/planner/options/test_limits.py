"""Limits: the time-scaling structure gives the shortest duration in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from planner import plan
from planner.arm.arm_plan import TaskPose, plan_arm
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.errors import InvalidInputError
from planner.options.limits import arm_limits, chained_limits

ARM = Arm()


def section4(duration: float):
    return plan_arm(
        ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), duration, form="48", ratio=2 * math.pi
    )


@pytest.mark.parametrize("duration", [0.7, 3.0, 11.0])
def test_torques_scale_with_one_over_t_squared_and_speeds_with_one_over_t(duration) -> None:
    # The structural claim the closed form rests on: no gravity, c quadratic in q'.
    ref, other = section4(3.0), section4(duration)
    s = np.linspace(0.0, 1.0, 97)
    a, b = ref.evaluate(3.0 * s), other.evaluate(duration * s)
    k = 3.0 / duration
    np.testing.assert_allclose(b.q, a.q, atol=1e-12)
    np.testing.assert_allclose(b.q_dot, k * a.q_dot, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(b.tau, k**2 * a.tau, rtol=1e-10, atol=1e-10 * k**2)


@settings(max_examples=40, deadline=None)
@given(
    start=st.tuples(*[st.floats(-3, 3)] * 3),
    goal=st.tuples(*[st.floats(-3, 3)] * 3),
    u1_max=st.floats(0.1, 100),
    u2_max=st.floats(0.1, 100) | st.none(),
    duration=st.floats(0.5, 20),
)
def test_chained_shortest_duration_is_exactly_where_the_binding_bound_is_met(
    start, goal, u1_max, u2_max, duration
) -> None:
    if max(abs(np.subtract(goal, start))) < 1e-3:
        return
    bounds = (u1_max, u2_max)
    report = chained_limits(plan(start, goal, duration), bounds)
    shortest = report.shortest_duration
    if shortest == 0.0:  # the bounded inputs are not used at all (e.g. only xi2 moves)
        assert all(b.peak == 0.0 for b in report.bounds)
        return
    again = chained_limits(plan(start, goal, shortest), bounds)
    assert again.satisfied
    assert max(b.utilization for b in again.bounds) == pytest.approx(1.0, rel=1e-9)
    # and it is the shortest: an independent root search on the binding bound agrees
    name = again.binding

    def excess(t: float) -> float:
        (b,) = [b for b in chained_limits(plan(start, goal, t), bounds).bounds if b.name == name]
        return b.utilization - 1.0

    if excess(shortest * 0.5) > 0:
        root = brentq(excess, shortest * 0.5, shortest * 2.0, xtol=1e-14, rtol=1e-13)
        assert root == pytest.approx(shortest, rel=1e-9)
    assert (
        report.satisfied == (duration >= shortest * (1 - 1e-9))
        or abs(duration / shortest - 1) < 1e-9
    )


def test_arm_shortest_duration_meets_every_bound_and_still_lands() -> None:
    tau_max, speed_max = (20.0, 5.0), (2.0, 2.0, 3.0)
    report = arm_limits(section4(3.0), tau_max, speed_max)
    assert not report.satisfied
    shortest = report.shortest_duration
    fast = section4(shortest)
    again = arm_limits(fast, tau_max, speed_max)
    assert again.satisfied
    assert again.binding == report.binding
    assert max(b.utilization for b in again.bounds) == pytest.approx(1.0, rel=1e-8)
    # the peaks are suprema, not sample maxima: no dense sample exceeds them
    dense = fast.evaluate(np.linspace(0, shortest, 20001))
    peaks = {b.name: b.peak for b in again.bounds}
    assert np.max(np.abs(dense.tau[:, 0])) <= peaks["tau1"] * (1 + 1e-12)
    assert np.max(np.abs(dense.q_dot[:, 1])) <= peaks["q2_dot"] * (1 + 1e-12)
    result = simulate_arm(fast, fast.chained.sample_times(20))
    assert result.success and result.final_error_chi < 1e-8


def test_bad_limits_are_refused_and_none_means_unbounded() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    with pytest.raises(InvalidInputError) as exc:
        chained_limits(p, (0.0, None))
    assert exc.value.argument == "limits.u1_max"
    with pytest.raises(InvalidInputError):
        chained_limits(p, (math.nan, None))
    empty = chained_limits(p, (None, None))
    assert empty.bounds == () and empty.satisfied and empty.shortest_duration == 0.0
