"""Limits: the time-scaling structure gives the shortest duration in closed form."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from planner import (
    ArmLimits,
    ArmProblem,
    ChainedLimits,
    ChainedProblem,
    FeedbackOptions,
    Holonomy,
    plan,
    solve,
)
from planner.arm.arm_plan import TaskPose, plan_arm
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.errors import InvalidInputError, LimitsUnreachableError, LimitsViolatedError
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


SECTION4_LIMITS = {"tau1_max": 20.0, "tau2_max": 5.0, "q2_dot_max": 2.0}
"""docs/features.md §1: plans in 4.549 s, tau2 binding."""


def _section4_limited(headroom: float, **options: Any) -> Any:
    return solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            holonomy=Holonomy(form="48"),
            limits=ArmLimits(**SECTION4_LIMITS, headroom=headroom),
            **options,
        )
    )


def test_a_subnormal_limit_with_headroom_is_unreachable_not_a_division_by_zero() -> None:
    """5e-324 x (1 - 0.5) underflows to 0 (schemathesis found the ZeroDivisionError):
    the shortest duration is infinite, refused as unreachable, naming the limits."""
    with pytest.raises(LimitsUnreachableError, match="no finite time") as info:
        solve(
            ArmProblem(
                start=TaskPose(0, 0, 0),
                goal=TaskPose(1, 1, 0),
                holonomy=Holonomy(form="48"),
                limits=ArmLimits(tau1_max=5e-324, headroom=0.5),
            )
        )
    assert info.value.argument == "limits"
    limits = arm_limits(
        plan_arm(Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48"),
        (5e-324, None),
        headroom=0.5,
    )
    assert math.isinf(limits.shortest_duration)


@pytest.mark.parametrize("value", [-0.1, 1.0, 1.5, math.nan, math.inf, True, "0.2", None])
def test_bad_headroom_is_refused(value: Any) -> None:
    with pytest.raises(InvalidInputError, match="headroom") as info:
        ArmLimits(tau2_max=5.0, headroom=value)
    assert info.value.argument == "limits.headroom"
    with pytest.raises(InvalidInputError) as info:
        ChainedLimits(u1_max=3.0, headroom=value)
    assert info.value.argument == "limits.headroom"
    with pytest.raises(InvalidInputError) as info:
        chained_limits(plan((0, 0, 0), (1, 1, 1), 4.0), (3.0, None), headroom=value)
    assert info.value.argument == "limits.headroom"


def test_headroom_keeps_the_feedforward_below_its_share_of_each_torque_limit() -> None:
    """h = 0.2 on the torque-limited Section 4 plan: tau2 binds at 0.8 x 5 N m, the
    duration grows by 1/sqrt(0.8) (4.549 s -> 5.086 s), and the feedforward of the
    tracking controller (the step-averaged planned torque), as well as the planned torque
    on an independent dense grid, stays within (1 - h) x each limit; the speed bound is
    not reduced."""
    base = _section4_limited(0.0)
    h = 0.2
    solution = _section4_limited(h, feedback=FeedbackOptions())
    assert base.duration == pytest.approx(4.549, abs=5e-4)
    assert solution.duration > base.duration
    assert solution.duration == pytest.approx(base.duration / math.sqrt(1 - h), rel=1e-9)
    report = {b.name: b for b in solution.limits.bounds}
    assert solution.limits.binding == "tau2" and solution.limits.satisfied
    assert report["tau2"].allowed == pytest.approx(4.0, rel=1e-15)
    assert report["q2_dot"].allowed == 2.0 and report["q2_dot"].headroom == 0.0
    torque_limits = np.array([SECTION4_LIMITS["tau1_max"], SECTION4_LIMITS["tau2_max"]])
    feedforward = np.max(np.abs(solution.tracking.feedback.tau_ref), axis=0)
    assert np.all(feedforward <= (1 - h) * torque_limits)
    assert feedforward[1] == pytest.approx((1 - h) * 5.0, rel=1e-4)  # and it is used
    dense = np.linspace(0.0, solution.duration, 20_001)
    planned = np.max(np.abs(solution.arm_plan.evaluate(dense).tau[:, :2]), axis=0)
    assert np.all(planned <= (1 - h) * torque_limits * (1 + 1e-9))


def test_headroom_on_the_chained_inputs() -> None:
    """h = 0.36 with |u| <= 3: the inputs peak at 0.64 x 3 and the duration is 1/0.8 times
    the plain one (8.2815 s)."""
    limits = {"u1_max": 3.0, "u2_max": 3.0}
    problem = ChainedProblem(start=[0, 0, 0], goal=[1, 1, 1], limits=ChainedLimits(**limits))
    base = solve(problem)
    kept = solve(
        ChainedProblem(
            start=[0, 0, 0], goal=[1, 1, 1], limits=ChainedLimits(**limits, headroom=0.36)
        )
    )
    assert kept.duration == pytest.approx(base.duration / 0.8, rel=1e-9)
    assert np.all(np.asarray(kept.plan.peak_input) <= 0.64 * 3.0)
    assert np.max(kept.plan.peak_input) == pytest.approx(0.64 * 3.0, rel=1e-9)


def test_zero_headroom_is_the_plain_limit_to_the_bit() -> None:
    """h = 0 gives the figures of the plain limits, exactly (as before headroom existed:
    4.549130127838771 s)."""
    solution = _section4_limited(0.0)
    assert solution.duration == 4.549130127838771
    tau2 = next(b for b in solution.limits.bounds if b.name == "tau2")
    assert tau2.allowed == tau2.limit == 5.0 and tau2.headroom == 0.0
    assert tau2.utilization == tau2.peak / tau2.limit


def test_a_given_duration_inside_the_limit_but_not_its_headroom_is_refused() -> None:
    """At 4.6 s tau2 peaks at 4.89 N m: within 5, not within 0.8 x 5."""
    problem = ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        holonomy=Holonomy(form="48"),
        duration=4.6,
        limits=ArmLimits(**SECTION4_LIMITS, headroom=0.2),
    )
    with pytest.raises(LimitsViolatedError, match=r"tau2 .*limit 5, 4 with headroom 0\.2"):
        solve(problem)
    plain = solve(dataclasses.replace(problem, limits=ArmLimits(**SECTION4_LIMITS)))
    assert plain.limits.satisfied
