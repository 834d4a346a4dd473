"""planner.solve: defaults that work, refusals that say what to change."""

from __future__ import annotations

import re

import numpy as np
import pytest

from planner import (
    ARM_FORM_ORDER,
    DEFAULT_CHAINED_FORM,
    Arm,
    ArmProblem,
    Bounds,
    ChainedLimits,
    ChainedProblem,
    Circle,
    CollisionError,
    ConflictingOptionsError,
    DurationRequiredError,
    Holonomy,
    LimitsViolatedError,
    MotionUnreachableError,
    TaskPose,
    solve,
)
from planner.errors import TooManySamplesError

SECTION4 = {"start": TaskPose(0, 0, 0), "goal": TaskPose(1, 1, 0), "arm": Arm(), "duration": 3.0}
CHAINED = {"start": (0.0, 0.0, 0.0), "goal": (1.0, 1.0, 1.0), "duration": 4.0}


def test_chained_default_form_is_42() -> None:
    solution = solve(ChainedProblem(**CHAINED))
    assert solution.form.form == DEFAULT_CHAINED_FORM == "42"
    assert solution.form.rule == "default"
    assert solution.validate().passed


def test_section4_without_a_form_plans_with_the_first_feasible_form() -> None:
    with pytest.raises(MotionUnreachableError):  # the old default: (42), upper sign
        solve(ArmProblem(**SECTION4, holonomy=Holonomy(form="42", sign="upper")))
    solution = solve(ArmProblem(**SECTION4))
    choice = solution.form
    assert choice.rule == "first_feasible"
    assert (choice.form, choice.sign, choice.tried) == ("42", "lower", ("42 (upper)",))
    assert ARM_FORM_ORDER[0] == "42"
    validation = solution.validate()
    assert validation.passed
    assert validation.full_dynamics is not None
    assert validation.full_dynamics.final_error_chi < 1e-6


def test_an_arm_task_that_planned_with_42_plans_the_same() -> None:
    near = {"start": TaskPose(0, 0, 0), "goal": TaskPose(0.3, 0.2, 0.1), "arm": Arm()}
    given = solve(ArmProblem(**near, duration=2.0, holonomy=Holonomy(form="42")))
    default = solve(ArmProblem(**near, duration=2.0))
    assert default.form.form == "42" and default.form.tried == ()
    np.testing.assert_array_equal(default.trajectory.xi, given.trajectory.xi)


def test_unreachable_motion_is_found_when_planning_and_names_seconds() -> None:
    messages = []
    for rate in (1.0, 100.0):
        with pytest.raises(MotionUnreachableError) as err:
            solve(
                ArmProblem(**SECTION4, holonomy=Holonomy(form="42", sign="upper"), sample_rate=rate)
            )
        messages.append(str(err.value))
    assert messages[0] == messages[1]  # nothing in it moves with the sample rate
    text = messages[0]
    assert re.search(r"t = [0-9.]+ s", text), text
    assert "duration" in text and "select" in text, text
    assert not re.search(r"\bpose \d+", text), text


def test_select_and_a_form_conflict() -> None:
    with pytest.raises(ConflictingOptionsError, match=r"holonomy\.form") as err:
        solve(ChainedProblem(**CHAINED, select="effort", holonomy=Holonomy(form="43")))
    assert err.value.argument == "holonomy"


def test_no_duration_needs_limits() -> None:
    problem = ChainedProblem(start=(0, 0, 0), goal=(1, 1, 1), limits=ChainedLimits(u1_max=None))
    with pytest.raises(DurationRequiredError):
        solve(problem)


def test_broken_limits_are_refused_with_the_shortest_duration() -> None:
    limits = ChainedLimits(u1_max=3.0, u2_max=3.0)
    shortest = solve(ChainedProblem(start=(0, 0, 0), goal=(1, 1, 1), limits=limits)).duration
    with pytest.raises(LimitsViolatedError) as err:
        solve(ChainedProblem(**CHAINED, limits=limits))
    assert err.value.argument == "limits"
    assert f"{shortest:.6g} s" in str(err.value)
    report = solve(
        ChainedProblem(**CHAINED, limits=ChainedLimits(u1_max=3.0, u2_max=3.0, enforce=False))
    )
    assert report.limits is not None and not report.limits.satisfied
    assert report.limits.shortest_duration == pytest.approx(shortest, rel=1e-12)


def test_open_duration_with_too_many_samples_names_the_duration() -> None:
    problem = ChainedProblem(
        start=(0, 0, 0),
        goal=(1, 1, 1),
        limits=ChainedLimits(u1_max=3.0, u2_max=3.0),
        sample_rate=1000.0,
    )
    shortest = solve(
        ChainedProblem(
            start=(0, 0, 0), goal=(1, 1, 1), limits=ChainedLimits(u1_max=3.0, u2_max=3.0)
        )
    ).duration
    with pytest.raises(TooManySamplesError) as err:
        solve(problem, bounds=Bounds(max_samples=1000))
    text = str(err.value)
    assert f"{shortest:.6g} s (computed from the limits)" in text, text
    assert err.value.argument == "sample_rate"


def test_a_far_obstacle_does_not_change_the_plan() -> None:
    form = Holonomy(form="48")
    plain = solve(ArmProblem(**SECTION4, holonomy=form))
    far = solve(
        ArmProblem(**SECTION4, holonomy=form, obstacles=(Circle(center=(5.0, 5.0), radius=0.1),))
    )
    np.testing.assert_array_equal(far.trajectory.xi, plain.trajectory.xi)
    assert far.seed.ratio == plain.seed.ratio and far.seed.sign == plain.seed.sign
    assert far.selection is None
    assert far.clearance is not None and far.clearance.lower_bound > 0


def test_clearance_margin_is_required() -> None:
    form = Holonomy(form="48")
    disc = (Circle(center=(1.6, 0.1), radius=0.08),)
    found = solve(ArmProblem(**SECTION4, holonomy=form, obstacles=disc))
    assert found.clearance is not None
    best = found.clearance.lower_bound
    kept = solve(ArmProblem(**SECTION4, holonomy=form, obstacles=disc, clearance_margin=best / 2))
    assert kept.clearance is not None and kept.clearance.lower_bound >= best / 2
    with pytest.raises(CollisionError) as err:
        solve(ArmProblem(**SECTION4, holonomy=form, obstacles=disc, clearance_margin=1.0))
    assert err.value.argument == "clearance_margin"
    assert "m" in str(err.value) and "clearance_margin" in str(err.value)
    # a far obstacle within the margin of nothing: the seed is kept only with the margin met
    far = (Circle(center=(5.0, 5.0), radius=0.1),)
    kept_far = solve(ArmProblem(**SECTION4, holonomy=form, obstacles=far, clearance_margin=0.5))
    assert kept_far.selection is None


def test_torque_is_a_criterion_for_the_arm_only() -> None:
    with pytest.raises(ConflictingOptionsError) as err:
        solve(ChainedProblem(**CHAINED, select="torque"))
    assert err.value.argument == "select"
    with pytest.raises(ConflictingOptionsError):
        solve(ChainedProblem(**CHAINED, refine="torque"))
    by_torque = solve(ArmProblem(**SECTION4, select="torque"))
    by_effort = solve(ArmProblem(**SECTION4, select="effort"))
    assert by_torque.selection is not None and by_torque.selection.criterion == "torque"
    feasible = [c for c in by_torque.selection.candidates if c.feasible]
    assert all(c.torque_effort is not None for c in feasible)
    best = min(c.torque_effort for c in feasible if c.torque_effort is not None)
    assert by_torque.torque_effort == pytest.approx(best, rel=1e-9)
    assert (
        by_effort.torque_effort is not None and by_torque.torque_effort <= by_effort.torque_effort
    )


def test_refine_torque_lowers_the_torque_effort_and_still_lands() -> None:
    form = Holonomy(form="48", sign="upper")
    by_effort = solve(ArmProblem(**SECTION4, holonomy=form, refine=True))
    by_torque = solve(ArmProblem(**SECTION4, holonomy=form, refine="torque"))
    assert by_effort.torque_effort is not None and by_torque.torque_effort is not None
    assert by_torque.torque_effort < 0.5 * by_effort.torque_effort
    assert by_torque.validate().passed


@pytest.mark.parametrize("refine", [True, "effort"])
def test_a_seed_too_large_to_refine_is_an_input_overflow_not_a_crash(refine: object) -> None:
    # found by schemathesis: xi2 = 1.3e152 made the refinement's effort overflow (a 500)
    from planner.errors import AmplitudeOverflowError

    problem = ChainedProblem(
        start=(0.0, 1.3336993175481732e152, 0.0), goal=(0.0, 0.0, 0.0), duration=0.25, refine=refine
    )  # type: ignore[arg-type]
    with pytest.raises(AmplitudeOverflowError, match="per s\\^2"):
        solve(problem)
