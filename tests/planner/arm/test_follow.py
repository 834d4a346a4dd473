"""The compiled followability check finds what evaluating the motion finds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import Arm, TaskPose
from planner.arm.arm_plan import (
    FOLLOW_CHECK_SAMPLES,
    Q1_TRACK_SAMPLES,
    ArmPlan,
    arm_endpoints,
    assemble,
    chained_endpoints,
)
from planner.arm.follow import FOLLOWS, SINGULAR, follow_failure
from planner.core.holonomy import HOLONOMY_FORMS, SIGNS
from planner.core.plan import plan
from planner.core.sampling import grid_with_boundaries
from planner.errors import MotionUnreachableError, PlannerError

ORDERS = list(itertools.permutations(["xi1", "xi2", "xi3"]))


def _by_evaluate(arm_plan: ArmPlan, samples: int) -> PlannerError | None:
    """What the vectorised path says: the q1 track, then evaluate on the check's grid."""
    try:
        arm_plan.evaluate(grid_with_boundaries(arm_plan.chained, samples))
    except PlannerError as exc:
        return exc
    return None


def _by_check(arm_plan: ArmPlan, samples: int) -> PlannerError | None:
    try:
        arm_plan.check_followable(samples)
    except PlannerError as exc:
        return exc
    return None


def _time(error: PlannerError) -> float:
    """The time (s) an error names: ``t = <repr> s``."""
    return float(str(error).split("t = ", 1)[1].split(" s", 1)[0])


def _agree(arm_plan: ArmPlan, samples: int = FOLLOW_CHECK_SAMPLES) -> type | None:
    expected = _by_evaluate(arm_plan, samples)
    found = _by_check(arm_plan, samples)
    assert type(found) is type(expected), (found, expected)
    if expected is not None:
        assert found is not None
        assert _time(found) == _time(expected)
    return None if expected is None else type(expected)


coordinate = st.floats(-1.5, 1.5)
angle = st.floats(-1.2, 1.2)


@settings(max_examples=150, deadline=None)
@given(
    start=st.tuples(coordinate, coordinate, angle),
    goal=st.tuples(coordinate, coordinate, angle),
    form=st.sampled_from(sorted(HOLONOMY_FORMS)),
    sign=st.sampled_from(SIGNS),
    order=st.sampled_from(ORDERS),
    ratio=st.floats(0.2, 5.0),
    elbow=st.sampled_from(["up", "down"]),
    phi=st.sampled_from([0.0, 0.3, -0.7]),
)
def test_compiled_check_agrees_with_evaluate(
    start, goal, form, sign, order, ratio, elbow, phi
) -> None:
    try:
        ends = arm_endpoints(Arm(), TaskPose(*start), TaskPose(*goal), elbow=elbow)
        xi0, xi1 = chained_endpoints(ends, phi)
        arm_plan = assemble(
            ends, phi, plan(xi0, xi1, 3.0, form=form, sign=sign, ratio=ratio, phase_order=order)
        )
    except PlannerError:
        return  # an end out of reach or off the chart: no motion to check
    _agree(arm_plan)


@pytest.mark.parametrize("samples", [2, 17, FOLLOW_CHECK_SAMPLES])
def test_each_outcome_is_found_at_the_same_time(samples: int) -> None:
    """A motion the arm follows, one leaving the workspace, one through a singularity."""
    arm = Arm()
    seen = set()
    cases = [
        (TaskPose(0, 0, 0), TaskPose(1, 1, 0), "48"),  # Section 4: followable
        (TaskPose(0, 0, 0), TaskPose(1.6, 1.6, 0), "42"),  # leaves the workspace
        (TaskPose(0, 0, 0), TaskPose(0.3, -1.0, 0.5), "43"),
    ]
    for start, goal, form in cases:
        ends = arm_endpoints(arm, start, goal)
        xi0, xi1 = chained_endpoints(ends, 0.0)
        seen.add(_agree(assemble(ends, 0.0, plan(xi0, xi1, 3.0, form=form)), samples))
    assert None in seen and MotionUnreachableError in seen


def test_a_singular_start_is_the_smallest_margin() -> None:
    """The scan takes |sin q2| at t = 0 from the start's own q2 (as evaluate puts
    start_q there): a start at q2 ~ 0 is the singular time, with its margin."""
    ends = arm_endpoints(Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0))
    xi0, xi1 = chained_endpoints(ends, 0.0)
    chained = plan(xi0, xi1, 3.0, form="48")
    constants = Arm().constants
    grid = grid_with_boundaries(chained, 9)
    fine = grid_with_boundaries(chained, 65)
    outcome, t, margin = follow_failure(chained, constants, -1.0, 0.0, 1e-12, 0.0, grid, fine)
    assert (outcome, t) == (SINGULAR, 0.0) and margin == pytest.approx(1e-12)
    assert follow_failure(chained, constants, -1.0, 0.0, -0.5, 0.0, grid, fine)[0] == FOLLOWS
    none = np.empty(0)
    assert follow_failure(chained, constants, -1.0, 0.0, -0.5, 0.0, grid, none)[0] == FOLLOWS


def test_the_check_on_given_times_agrees_with_evaluate_there() -> None:
    """``times`` (the obstacle search's screening grids) and ``track=False``."""
    arm = Arm()
    for goal, form in ((TaskPose(1, 1, 0), "48"), (TaskPose(1.6, 1.6, 0), "42")):
        ends = arm_endpoints(arm, TaskPose(0, 0, 0), goal)
        xi0, xi1 = chained_endpoints(ends, 0.0)
        arm_plan = assemble(ends, 0.0, plan(xi0, xi1, 3.0, form=form))
        times = np.union1d(np.linspace(0.0, 3.0, 129)[::4], arm_plan.chained.boundaries)
        try:
            arm_plan.evaluate(times)
            expected = None
        except PlannerError as exc:
            expected = exc
        try:
            arm_plan.check_followable(times=times)
            found = None
        except PlannerError as exc:
            found = exc
        assert type(found) is type(expected)
        if expected is None:
            arm_plan.check_followable(times=times, track=False)
            q = arm_plan.link_angles(times)
            reference = arm_plan.evaluate(times).q
            # the same links: angles equal up to multiples of 2 pi
            np.testing.assert_allclose(np.sin(q), np.sin(reference), atol=1e-12)
            np.testing.assert_allclose(np.cos(q), np.cos(reference), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    start=st.tuples(coordinate, coordinate, angle),
    goal=st.tuples(coordinate, coordinate, angle),
    form=st.sampled_from(sorted(HOLONOMY_FORMS)),
    elbow=st.sampled_from(["up", "down"]),
    phi=st.sampled_from([0.0, 0.3]),
)
def test_compiled_q1_track_is_the_vectorised_inverse_kinematics(
    start, goal, form, elbow, phi
) -> None:
    try:
        ends = arm_endpoints(Arm(), TaskPose(*start), TaskPose(*goal), elbow=elbow)
        xi0, xi1 = chained_endpoints(ends, phi)
        arm_plan = assemble(ends, phi, plan(xi0, xi1, 3.0, form=form))
    except PlannerError:
        return
    t = grid_with_boundaries(arm_plan.chained, Q1_TRACK_SAMPLES)
    try:
        reference = arm_plan._motion_ik(t, arm_plan._task(t)[0])[:, 0]
        expected = None
    except PlannerError as exc:
        expected = exc
    try:
        track_t, track_q1 = arm_plan.q1_track
        found = None
    except PlannerError as exc:
        found = exc
    assert type(found) is type(expected)
    if expected is not None:
        assert found is not None and _time(found) == _time(expected)
        return
    np.testing.assert_array_equal(track_t, t)
    start_q1 = arm_plan.start_q[0] - arm_plan.q_offset[0]
    reference[0] += 2.0 * np.pi * round((start_q1 - reference[0]) / (2.0 * np.pi))
    np.testing.assert_allclose(track_q1, np.unwrap(reference), rtol=0, atol=1e-12)
