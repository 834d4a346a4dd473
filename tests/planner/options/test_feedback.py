"""Tracking LQR along a plan: discretisation, Riccati recursion, and closed-loop checks of
the full nonlinear dynamics (Section 4 and the chained form)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from planner import Arm, ArmProblem, Holonomy, Link, TaskPose, solve
from planner.core.chained import jacobians as chained_jacobians
from planner.core.deadline import Deadline
from planner.errors import DeadlineExceededError, InvalidInputError
from planner.options.feedback import (
    WEIGHT_RANGE,
    Feedback,
    FeedbackOptions,
    closed_loop_check,
    design_feedback,
    discretise,
    final_errors,
    warm_up,
)

NOMINAL = Arm()
L1, L2, L3 = NOMINAL.links


def _link(link: Link, **changes: float) -> Link:
    return dataclasses.replace(link, **changes)


PERTURBED = {
    # name: (true arm, closed-loop bound, open-loop theta error range (rad))
    "link3_mass_plus_1pc": (
        Arm(links=(L1, L2, _link(L3, mass=L3.mass * 1.01))),
        1e-3,
        (0.50, 0.58),
    ),
    "links12_mass_plus_5pc": (
        Arm(links=(_link(L1, mass=1.05), _link(L2, mass=1.05), L3)),
        1e-3,
        (1.5, 1.62),
    ),
    "links12_mass_inertia_plus_5pc": (
        Arm(
            links=(
                _link(L1, mass=1.05, inertia=L1.inertia * 1.05),
                _link(L2, mass=1.05, inertia=L2.inertia * 1.05),
                L3,
            )
        ),
        1e-3,
        (1.95, 2.1),
    ),
    "link3_com_plus_1mm": (
        Arm(links=(L1, L2, _link(L3, com=L3.com + 1e-3))),
        1e-3,
        (0.21, 0.26),
    ),
}


@pytest.fixture(scope="module")
def solution() -> Any:
    warm_up()
    return solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            arm=Arm(),
            duration=3.0,
            holonomy=Holonomy(form="48", sign="upper"),
        )
    )


LEGACY = FeedbackOptions(delay_steps=0, hold=0.0)
"""The design before the delay and the hold existed (what most tests here check)."""


@pytest.fixture(scope="module")
def feedback(solution: Any) -> Feedback:
    return design_feedback(solution.arm_plan, LEGACY)


@pytest.fixture(scope="module")
def chained_feedback(solution: Any) -> Feedback:
    return design_feedback(solution.plan, LEGACY)


def test_shapes_and_grid(feedback: Feedback) -> None:
    n = 3000
    assert feedback.steps == n and feedback.rate == 1000.0
    np.testing.assert_array_equal(feedback.t, np.arange(n) / 1000.0)
    assert feedback.state_ref.shape == (n, 6) and feedback.tau_ref.shape == (n, 2)
    assert feedback.gains.shape == (n, 2, 6) and feedback.cost_to_go.shape == (n + 1, 6, 6)
    assert feedback.duration == pytest.approx(3.0, abs=1e-12)
    np.testing.assert_allclose(feedback.state_ref[0], feedback.start_state, atol=1e-12)


def test_last_step_is_shorter_when_the_rate_does_not_divide(solution: Any) -> None:
    fb = design_feedback(solution.arm_plan, dataclasses.replace(LEGACY, rate=333.0))
    assert fb.steps == 999
    np.testing.assert_allclose(fb.t, np.arange(999) / 333.0)
    assert fb.dt[-1] == pytest.approx(3.0 - 998 / 333.0, abs=1e-12) and fb.dt[-1] < 1 / 333.0
    closed, _ = closed_loop_check(fb)
    assert closed.final_pose_error_max < 1e-4


@pytest.mark.parametrize("arm_kind", ["arm", "chained"])
def test_gains_satisfy_the_riccati_recursion(
    feedback: Feedback, chained_feedback: Feedback, arm_kind: str
) -> None:
    fb = feedback if arm_kind == "arm" else chained_feedback
    np.testing.assert_array_equal(fb.cost_to_go[-1], np.diag(fb.q_final))
    worst_p, worst_k = 0.0, 0.0
    for k in range(fb.steps):
        f, g, p_next = fb.transition[k], fb.input_matrix[k], fb.cost_to_go[k + 1]
        s = np.diag(fb.r * fb.dt[k]) + g.T @ p_next @ g
        gain = np.linalg.solve(s, g.T @ p_next @ f)
        p = np.diag(fb.q * fb.dt[k]) + f.T @ p_next @ f - f.T @ p_next @ g @ gain
        worst_k = max(worst_k, np.max(np.abs(gain - fb.gains[k])) / np.max(np.abs(gain)))
        worst_p = max(worst_p, np.max(np.abs(p - fb.cost_to_go[k])) / np.max(np.abs(p)))
    assert worst_k < 1e-9 and worst_p < 1e-9


@pytest.mark.parametrize("rate", [1000.0, 333.0])
def test_discretisation_error_against_32_substeps(solution: Any, rate: float) -> None:
    """One RK4 step per control step (per piece at 333 Hz, where the phase boundaries at
    1 s and 2 s fall inside steps) against 32: ~1e-11 relative at 1 kHz."""
    coarse = discretise(solution.arm_plan, rate)
    fine = discretise(solution.arm_plan, rate, substeps=32)
    for index in (5, 6):  # Phi, Gamma
        scale = np.max(np.abs(fine[index]), axis=(1, 2), keepdims=True)
        error = np.max(np.abs(coarse[index] - fine[index]) / scale)
        assert error < (1e-9 if rate == 1000.0 else 1e-6), error
    np.testing.assert_allclose(coarse[4], fine[4], rtol=0, atol=1e-9 * np.max(np.abs(fine[4])))


def test_numpy_and_numba_backends_agree(solution: Any, feedback: Feedback) -> None:
    reference = design_feedback(solution.arm_plan, LEGACY, backend="numpy")
    scale = np.max(np.abs(reference.gains))
    np.testing.assert_allclose(feedback.gains, reference.gains, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(feedback.transition, reference.transition, rtol=0, atol=1e-12)
    fast = closed_loop_check(feedback, arm=PERTURBED["link3_mass_plus_1pc"][0])
    slow = closed_loop_check(feedback, arm=PERTURBED["link3_mass_plus_1pc"][0], backend="numpy")
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.torques, b.torques, rtol=0, atol=1e-8)


def test_nominal_closed_loop_lands_within_1e_5(feedback: Feedback) -> None:
    closed, open_loop = closed_loop_check(feedback)
    assert closed.final_pose_error_max < 1e-5
    assert closed.final_speed_max < 1e-5
    assert closed.states.shape == (3001, 6) and closed.torques.shape == (3000, 2)
    # Average-torque hold alone: small but far above the closed loop.
    assert 1e-5 < open_loop.final_pose_error_max < 1e-3
    assert closed.peak_torques == pytest.approx([30.97, 11.50], abs=0.05)


def test_sampled_feedforward_open_loop_is_a_radian_off(solution: Any) -> None:
    """The issue's '~1 rad' of the exact model under a 1 ms hold of the sampled torque,
    which the feedback corrects."""
    fb = design_feedback(solution.arm_plan, FeedbackOptions(feedforward="sample"))
    closed, open_loop = closed_loop_check(fb)
    assert 0.9 < abs(open_loop.final_pose_error[2]) < 1.1
    assert closed.final_pose_error_max < 1e-5


@pytest.mark.parametrize("name", list(PERTURBED))
def test_perturbed_arms(feedback: Feedback, name: str) -> None:
    true_arm, bound, (low, high) = PERTURBED[name]
    closed, open_loop = closed_loop_check(feedback, arm=true_arm)
    assert closed.final_pose_error_max < bound
    assert low < abs(open_loop.final_pose_error[2]) < high
    assert open_loop.final_speed_max > 0.4


def test_integrator_step_halving(feedback: Feedback) -> None:
    """Fixed-step RK4, 0.5 ms substeps, against 0.25 ms: the final state moves < 1e-9."""
    arm = PERTURBED["link3_mass_plus_1pc"][0]
    default = closed_loop_check(feedback, arm=arm)
    halved = closed_loop_check(feedback, arm=arm, max_substep=2.5e-4)
    assert np.max(np.abs(default[0].states[-1] - halved[0].states[-1])) < 1e-9
    assert np.max(np.abs(default[1].states[-1] - halved[1].states[-1])) < 1e-7


def test_start_error_noise_and_delay(feedback: Feedback) -> None:
    closed, open_loop = closed_loop_check(
        feedback, state_error=[0.01, -0.01, 0.01, 0, 0, 0], noise=1e-5, delay_steps=2
    )
    assert closed.final_pose_error_max < 1e-3
    assert open_loop.final_pose_error_max > 0.05


def test_chained_jacobians_are_exact() -> None:
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=(5, 6)), rng.normal(size=(5, 2))
    a, b = chained_jacobians(x, u)

    def f(x: Any, u: Any) -> Any:
        return np.concatenate([x[3:], [u[0], u[1], x[1] * u[0]]])

    for n in range(5):
        for j in range(6):
            e = np.eye(6)[j]
            np.testing.assert_allclose((f(x[n] + e, u[n]) - f(x[n] - e, u[n])) / 2, a[n, :, j])
        for j in range(2):
            e = np.eye(2)[j]
            np.testing.assert_allclose((f(x[n], u[n] + e) - f(x[n], u[n] - e)) / 2, b[n, :, j])


def test_chained_closed_loop(chained_feedback: Feedback) -> None:
    nominal, _ = closed_loop_check(chained_feedback)
    assert nominal.final_pose_error_max < 1e-6
    closed, open_loop = closed_loop_check(
        chained_feedback,
        state_error=[0.01, -0.01, 0.01, 0.0, 0.0, 0.0],
        input_gain=[0.02, -0.02],
        noise=1e-4,
        seed=4,
    )
    assert closed.final_pose_error_max < 1e-3
    assert open_loop.final_pose_error_max > 1e-2


@pytest.mark.parametrize(
    ("options", "argument"),
    [
        ({"rate": 0.0}, "feedback.rate"),
        ({"rate": float("nan")}, "feedback.rate"),
        ({"q": [1, 1, 1, 1, 1, 0]}, "feedback.q"),
        ({"q": [1, 1, 1]}, "feedback.q"),
        ({"r": [1, -1]}, "feedback.r"),
        ({"q_final": [1, 1, 1, 1, 1, float("inf")]}, "feedback.q_final"),
        ({"feedforward": "mean"}, "feedback.feedforward"),
        ({"q": [1e300] * 6, "r": [1e-300] * 2}, "feedback.q"),  # the NaN gains
        ({"r": [1e300, 1.0]}, "feedback.r"),
        ({"q_final": [1e-13] * 6}, "feedback.q_final"),
    ],
)
def test_bad_options(options: dict[str, Any], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        FeedbackOptions(**options)
    assert info.value.argument == argument


@pytest.mark.parametrize("q", [1e-12, 1.0, 1e12])
@pytest.mark.parametrize("r", [1e-12, 1.0, 1e12])
def test_every_weight_in_range_gives_finite_gains(solution: Any, q: float, r: float) -> None:
    """The corners of WEIGHT_RANGE (the most extreme ratios accepted), on both systems."""
    low, high = WEIGHT_RANGE
    assert (low, high) == (1e-12, 1e12)
    options = FeedbackOptions(rate=200.0, q=[q] * 6, r=[r] * 2, q_final=[q] * 6)
    for plan in (solution.arm_plan, solution.plan):
        fb = design_feedback(plan, options)
        assert np.all(np.isfinite(fb.gains)) and np.all(np.isfinite(fb.cost_to_go))


def test_non_finite_gains_are_refused(solution: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """Should the recursion still overflow, nothing is returned: invalid_input on q."""
    from planner.options.feedback import design

    real = design.riccati

    def overflowing(*args: Any, **kwargs: Any) -> Any:
        gains, cost = real(*args, **kwargs)
        gains = gains.copy()
        gains[3, 0, 0] = np.nan
        return gains, cost

    monkeypatch.setattr(design, "riccati", overflowing)
    with pytest.raises(InvalidInputError) as info:
        design_feedback(solution.arm_plan, FeedbackOptions(rate=200.0))
    assert info.value.argument == "feedback.q"


def test_rate_limits(solution: Any) -> None:
    with pytest.raises(InvalidInputError) as info:
        design_feedback(solution.arm_plan, FeedbackOptions(rate=20_000.0))
    assert info.value.argument == "feedback.rate"
    with pytest.raises(InvalidInputError):
        design_feedback(solution.arm_plan, FeedbackOptions(rate=500.0), max_rate=400.0)
    with pytest.raises(InvalidInputError) as info:  # segments are 1 s: 2 Hz is the floor
        design_feedback(solution.arm_plan, FeedbackOptions(rate=1.5))
    assert info.value.argument == "feedback.rate"
    design_feedback(solution.arm_plan, FeedbackOptions(rate=2.0))


def test_deadline(solution: Any, feedback: Feedback) -> None:
    with pytest.raises(DeadlineExceededError, match="the feedback design"):
        design_feedback(solution.arm_plan, deadline=Deadline(-1.0))
    with pytest.raises(DeadlineExceededError, match="the feedback design"):
        closed_loop_check(feedback, deadline=Deadline(-1.0))


def test_chained_form_has_no_arm(chained_feedback: Feedback) -> None:
    with pytest.raises(InvalidInputError) as info:
        closed_loop_check(chained_feedback, arm=Arm())
    assert info.value.argument == "arm"


def test_a_diverged_run_reports_inf(feedback: Feedback, chained_feedback: Feedback) -> None:
    final = np.full((1, 6), np.nan)
    assert np.all(np.isinf(final_errors(feedback, final, [Arm()])))
    assert np.all(np.isinf(final_errors(chained_feedback, final, None)))
