"""Tracking LQR along a plan: discretisation, Riccati recursion, and closed-loop checks of
the full nonlinear dynamics (Section 4 and the chained form)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from planner import (
    Arm,
    ArmLimits,
    ArmProblem,
    Holonomy,
    Link,
    RobustnessOptions,
    TaskPose,
    estimate_cost,
    solve,
)
from planner.core.chained import jacobians as chained_jacobians
from planner.core.deadline import Deadline
from planner.errors import DeadlineExceededError, InvalidInputError
from planner.options.feedback import (
    ARM_Q_FINAL_INTEGRAL,
    CHAINED_Q_FINAL,
    MARGIN_TOLERANCE,
    WEIGHT_RANGE,
    Feedback,
    FeedbackOptions,
    closed_loop_check,
    delay_margin,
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


LEGACY = FeedbackOptions(
    delay_steps=0,
    hold=0.0,
    q=(1e6, 1e6, 1e6, 1e3, 1e3, 1e3),
    q_final=(1e6, 1e6, 1e6, 1e4, 1e4, 1e4),
)
"""The design before the delay, the hold and the margin's weights (what most tests here
check; the chained form's defaults are these weights)."""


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
    fb = design_feedback(solution.arm_plan, dataclasses.replace(LEGACY, feedforward="sample"))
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
        ({"delay_steps": -1}, "feedback.delay_steps"),
        ({"delay_steps": 11}, "feedback.delay_steps"),
        ({"delay_steps": 1.0}, "feedback.delay_steps"),
        ({"delay_steps": True}, "feedback.delay_steps"),
        ({"hold": -0.1}, "feedback.hold"),
        ({"hold": float("nan")}, "feedback.hold"),
        ({"hold": 10.5}, "feedback.hold"),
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


# --- delay, hold, saturation ----------------------------------------------------------------

HEAVY3 = PERTURBED["link3_mass_plus_1pc"][0]


def test_without_delay_and_hold_the_design_is_the_one_before_them(feedback: Feedback) -> None:
    """Gains and the nominal end state of the design before the delay existed (printed by
    its code at commit c942b1a; the same to the bit on the machine that made them)."""
    assert feedback.gains.shape == (3000, 2, 6) and feedback.cost_to_go.shape == (3001, 6, 6)
    gains_0 = [
        [900.0210058256937, -318.56581162770806, 278.5973802756417],
        [28.845991148249407, -94.9725249572235, 51.72015726711131],
        [-135.5674113756728, 329.7702173001273, 850.8721111777203],
        [-28.243519164921203, -48.42443317001329, 63.54531159269901],
    ]
    np.testing.assert_allclose(feedback.gains[0].reshape(4, 3), gains_0, rtol=1e-12)
    last = [-16.324790144890272, 12.16357910804498, -3.7883702410677604]
    np.testing.assert_allclose(feedback.gains[2999, 1, :3], last, rtol=1e-12)
    closed, _ = closed_loop_check(feedback)
    end = [1.9549770068556824, -2.5101681608489939, 0.55519134475598708]
    np.testing.assert_allclose(closed.states[-1, :3], end, rtol=1e-13)


def _augmented(fb: Feedback, k: int) -> tuple[Any, Any]:
    """F, G of the delayed system at step k, built from the shift-register picture."""
    d = fb.delay_steps
    n = 6 + 2 * d
    f = np.zeros((n, n))
    g = np.zeros((n, 2))
    f[:6, :6] = fb.transition[k]
    f[:6, 6:8] = fb.input_matrix[k]  # du_k-d acts on this step
    f[6 : n - 2, 8:n] = np.eye(n - 8)  # du_k-d+1 .. du_k-1 move up one slot
    g[n - 2 :] = np.eye(2)  # du_k enters last
    return f, g


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_the_delayed_gains_satisfy_the_augmented_recursion(solution: Any, backend: str) -> None:
    fb = design_feedback(
        solution.arm_plan, FeedbackOptions(rate=100.0, delay_steps=2, hold=0.2), backend=backend
    )
    n, big_n = 10, fb.steps
    assert fb.plan_steps == 300 and fb.hold_steps == 20 and big_n == 320
    assert fb.gains.shape == (big_n, 2, n) and fb.cost_to_go.shape == (big_n + 1, n, n)
    weights = np.concatenate([fb.q, np.zeros(4)])
    final = np.zeros((n, n))
    final[:6, :6] = np.diag(fb.q_final)
    np.testing.assert_array_equal(fb.cost_to_go[-1], final)
    worst_k, worst_p = 0.0, 0.0
    for k in range(big_n):
        f, g = _augmented(fb, k)
        p_next = fb.cost_to_go[k + 1]
        s = np.diag(fb.r * fb.dt[k]) + g.T @ p_next @ g
        gain = np.linalg.solve(s, g.T @ p_next @ f)
        p = np.diag(weights * fb.dt[k]) + f.T @ p_next @ (f - g @ gain)
        if k == fb.plan_steps:  # the end time is weighted too, before the hold
            p[:6, :6] += np.diag(fb.q_final)
        # the last d steps' corrections land after the horizon: gain 0
        scale = max(np.max(np.abs(gain)), 1.0)
        worst_k = max(worst_k, np.max(np.abs(gain - fb.gains[k])) / scale)
        worst_p = max(worst_p, np.max(np.abs(p - fb.cost_to_go[k])) / np.max(np.abs(p)))
    assert worst_k < 1e-9 and worst_p < 1e-9
    np.testing.assert_array_equal(fb.gains[-2:], 0.0)


def test_one_step_of_delay_at_100_hz(solution: Any) -> None:
    """The issue: at 100 Hz one step of delay (10 ms) diverges with the design that
    ignores it; the design for it lands."""
    weights = dataclasses.replace(LEGACY, rate=100.0)  # the issue's: gains up to 2.5e3 here
    aware = design_feedback(solution.arm_plan, dataclasses.replace(weights, delay_steps=1))
    closed, _ = closed_loop_check(aware)
    assert closed.final_pose_error_max < MARGIN_TOLERANCE
    assert closed.hold_pose_error_max < MARGIN_TOLERANCE
    naive = design_feedback(solution.arm_plan, weights)
    delayed, _ = closed_loop_check(naive, delay_steps=1)
    assert not delayed.final_pose_error_max < 1e-2  # diverged (inf) or far off
    undelayed, _ = closed_loop_check(naive)
    assert undelayed.final_pose_error_max < MARGIN_TOLERANCE


@pytest.mark.parametrize("extra", [0, 1])
def test_the_loop_applies_the_documented_law(solution: Any, extra: int) -> None:
    """The torques of the simulation, recomputed from its states by the module's law:
    du_k = -K_k (dx_j, du_k-d, .., du_k-1) (j = k - extra), tau_k = tau_ref_k + du_k-d."""
    fb = design_feedback(solution.arm_plan, FeedbackOptions(rate=100.0, delay_steps=2, hold=0.1))
    closed, _ = closed_loop_check(
        fb, state_error=[0.01, -0.01, 0.0, 0.0, 0.02, 0.0], delay_steps=extra
    )
    d = 2
    du = np.zeros((fb.steps + d, 2))  # du[m + d] is du_m; zero before the start
    for k in range(fb.steps):
        j = max(k - extra, 0)
        z = np.concatenate([closed.states[j] - fb.state_ref[j], du[k : k + d].ravel()])
        du[k + d] = -fb.gains[k] @ z
        expected = fb.tau_ref[k] + du[k]
        np.testing.assert_allclose(closed.torques[k], expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(closed.torques[:d], fb.tau_ref[:d])  # feedforward alone


def test_backends_agree_with_delay_and_limits(solution: Any) -> None:
    fb = design_feedback(
        solution.arm_plan,
        FeedbackOptions(rate=100.0, delay_steps=3, hold=0.1),
        input_limits=(None, 11.0),
        backend="numpy",
    )
    run = {"arm": HEAVY3, "noise": 1e-4, "delay_steps": 1, "max_substep": 2.5e-3}
    fast = closed_loop_check(fb, **run)
    slow = closed_loop_check(fb, **run, backend="numpy")
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.peak_demanded_torque, b.peak_demanded_torque, rtol=1e-9)
        assert a.saturated_fraction == b.saturated_fraction
    assert fast[0].saturated_fraction > 0.0


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_the_delay_margin_is_the_threshold(solution: Any, rate: float) -> None:
    """At the margin the nominal loop lands, one step more it misses; at 1 kHz with one
    step of design delay it is a few steps."""
    fb = design_feedback(solution.arm_plan, FeedbackOptions(rate=rate))
    margin = delay_margin(fb)
    assert margin.steps is not None and not margin.capped
    assert margin.seconds == pytest.approx(margin.steps / rate)
    if rate == 1000.0:
        assert margin.steps >= 3

    def miss(extra: int) -> float:
        closed, _ = closed_loop_check(fb, delay_steps=extra)
        return max(closed.final_pose_error_max, closed.hold_pose_error_max)

    assert miss(margin.steps) <= MARGIN_TOLERANCE < miss(margin.steps + 1)
    assert margin.runs <= 10


def test_the_hold_keeps_the_goal(solution: Any) -> None:
    fb = design_feedback(solution.arm_plan, FeedbackOptions(hold=0.5))
    assert fb.steps == 3500 and fb.hold == pytest.approx(0.5)
    np.testing.assert_array_equal(fb.state_ref[3000:], np.tile(fb.final_state, (500, 1)))
    np.testing.assert_array_equal(fb.tau_ref[3000:], 0.0)
    closed, open_loop = closed_loop_check(fb, arm=HEAVY3)
    assert closed.states.shape == (3501, 6)
    assert closed.final_pose_error_max < 1e-3 and closed.hold_pose_error_max < 1e-3
    assert closed.hold_speed_max < 1e-3
    assert open_loop.hold_speed_max > 0.4  # without the controller it keeps turning
    np.testing.assert_array_equal(closed.final_speeds, closed.states[3000, 3:])
    np.testing.assert_array_equal(closed.hold_speeds, closed.states[-1, 3:])
    no_hold = design_feedback(solution.arm_plan, FeedbackOptions(hold=0.0))
    short, _ = closed_loop_check(no_hold)
    assert short.hold_pose_error_max == short.final_pose_error_max


@pytest.fixture(scope="module")
def limited() -> Any:
    """The torque-limited Section 4 plan of the issue: |tau2| <= 5 N m, 4.549 s."""
    return solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            arm=Arm(),
            holonomy=Holonomy(form="48", sign="upper"),
            limits=ArmLimits(tau2_max=5.0),
            feedback=FeedbackOptions(rate=250.0),
            robustness=RobustnessOptions(samples=2, mass=0.05, seed=1),
        )
    )


def test_saturation_clips_at_the_limits(limited: Any) -> None:
    assert limited.plan.duration == pytest.approx(4.549, abs=1e-3)
    fb = limited.tracking.feedback
    np.testing.assert_array_equal(fb.input_limits, [np.inf, 5.0])
    closed, _ = closed_loop_check(fb, arm=HEAVY3)
    assert np.max(np.abs(closed.torques[:, 1])) <= 5.0
    assert closed.saturated_fraction > 0.0
    assert closed.peak_demanded_torque[1] > 5.0 == closed.peak_torques[1]
    clipped = np.count_nonzero(np.abs(closed.torques[:, 1]) == 5.0)
    assert closed.saturated_fraction == pytest.approx(clipped / fb.steps)
    free = design_feedback(limited.arm_plan, FeedbackOptions(rate=250.0))
    unclipped, _ = closed_loop_check(free, arm=HEAVY3)
    assert unclipped.saturated_fraction == 0.0
    np.testing.assert_array_equal(unclipped.peak_demanded_torque, unclipped.peak_torques)
    assert unclipped.peak_torques[1] > 5.0
    worst = limited.tracking.worst_closed_loop  # the Monte Carlo's sample, clipped too
    assert np.max(np.abs(worst.torques[:, 1])) <= 5.0
    assert limited.tracking.robustness.closed_loop.peak_torque2.max <= 5.0


def test_the_estimate_counts_the_hold_the_delay_and_the_margin(solution: Any) -> None:
    base = ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        arm=Arm(),
        duration=3.0,
        holonomy=Holonomy(form="48", sign="upper"),
    )
    costs = {
        (d, hold): estimate_cost(
            dataclasses.replace(base, feedback=FeedbackOptions(delay_steps=d, hold=hold))
        )
        for d, hold in ((0, 0.0), (1, 0.0), (10, 0.0), (1, 2.0))
    }
    assert "delay" not in costs[0, 0.0].factors
    assert costs[1, 0.0].factors["delay"] < costs[10, 0.0].factors["delay"]
    assert costs[10, 0.0].memory["delay"] > costs[1, 0.0].memory["delay"]
    assert costs[1, 2.0].factors["feedback"] == pytest.approx(
        costs[1, 0.0].factors["feedback"] * 5 / 3
    )
    assert costs[0, 0.0].factors["delay_margin"] > costs[0, 0.0].factors["feedback"]


def test_the_estimate_bounds_the_delay_aware_work() -> None:
    """The estimate is an upper figure of the CPU time: the plan, the design for 10 steps
    of delay with a 1 s hold, its checks and the delay-margin search."""
    import time

    from planner import sample_count

    problem = ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        arm=Arm(),
        duration=3.0,
        holonomy=Holonomy(form="48", sign="upper"),
        feedback=FeedbackOptions(delay_steps=10, hold=1.0),
    )
    estimate = estimate_cost(problem, samples=sample_count(3.0, problem.sample_rate))
    start = time.thread_time()
    solution = solve(problem)
    elapsed = time.thread_time() - start
    assert solution.tracking.feedback.gains.shape == (4000, 2, 26)
    assert elapsed < estimate.total / 1e6, (elapsed, estimate.factors)


def test_under_gravity_the_margin_is_judged_at_the_end_time() -> None:
    """With a 5 degree tilt the goal is no equilibrium of the passive link: the hold lets
    it fall (reported), and the delay margin is found at the end time alone."""
    import math

    from planner import ArmProblem, Holonomy, TaskPose, solve

    g = 9.81 * math.sin(math.radians(5.0))
    solution = solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            duration=3.0,
            holonomy=Holonomy(form="48", sign="upper"),
            arm=Arm(gravity=(0.0, -g)),
            feedback=FeedbackOptions(),
        )
    )
    tracking = solution.tracking
    assert tracking is not None
    assert tracking.closed_loop.final_pose_error_max < 1e-6
    assert tracking.closed_loop.hold_pose_error_max > 1e-2  # it falls during the hold
    assert tracking.delay_margin.steps is not None and tracking.delay_margin.steps >= 3


# --- the disturbance observer (feedback.integral) -------------------------------------------


def _friction3(damping: float) -> Arm:
    return Arm(links=(L1, L2, _link(L3, damping=damping)))


def _observer_torques(fb: Feedback, states: Any, torques: Any, extra: int = 0) -> Any:
    """The documented law (design module, "Disturbance observer"), in plain numpy from
    the run's states: (c, beta) by recursive least squares on the torque the last step's
    rate prediction error implies, du_k = -K_k (dx, pending, c, beta), tau_k = tau_ref_k
    + du_k-d. The correction applied on step k - 1 is read from the
    run's torques (what the drive applied): recomputed from this function's own, any
    rounding would grow through the observer's loop, which the plant closes in the run
    (a change of a_k-1 moves x_k by the same Gamma a_k-1)."""
    d = fb.delay_steps
    du = np.zeros((fb.steps + d, 2))  # du[m + d] is du_m
    run_torques = torques
    torques = np.empty((fb.steps, 2))
    theta, cov = np.zeros(2), fb.observer_covariance.copy()
    last_dx, last_applied = np.zeros(6), np.zeros(2)
    for k in range(fb.steps):
        j = max(k - extra, 0)
        dx = states[j] - fb.state_ref[j]
        if k > 0:
            h = np.array([1.0, fb.load_shape[k - 1]])
            predicted = (
                fb.transition[k - 1] @ last_dx
                + fb.input_matrix[k - 1] @ last_applied
                + fb.disturbance_input[k - 1] * (h @ theta)
            )
            y = fb.observer_gain[k - 1] @ (dx - predicted)
            gain = cov @ h / (1.0 + h @ cov @ h)
            theta = theta + gain * y
            cov = cov - np.outer(gain, cov @ h)
        z = np.concatenate([dx, du[k : k + d].ravel(), theta])
        du[k + d] = -fb.gains[k] @ z
        applied = du[k]  # du_k-d (d = 0: du_k)
        torques[k] = fb.tau_ref[k] + applied
        last_dx, last_applied = dx, run_torques[k] - fb.tau_ref[k]
    return torques


@pytest.mark.parametrize(("delay", "extra"), [(0, 0), (2, 0), (1, 1)])
def test_the_observer_loop_applies_the_documented_law(
    solution: Any, delay: int, extra: int
) -> None:
    fb = design_feedback(
        solution.arm_plan, FeedbackOptions(rate=100.0, delay_steps=delay, hold=0.1, integral=True)
    )
    assert fb.integral and fb.gains.shape == (fb.steps, 2, 8 + 2 * delay)
    assert fb.disturbance_input.shape == fb.observer_gain.shape == (fb.steps, 6)
    assert fb.load_shape.shape == (fb.steps,) and fb.observer_covariance.shape == (2, 2)
    closed, _ = closed_loop_check(
        fb,
        arm=_friction3(0.005),
        state_error=[0.01, -0.01, 0.0, 0.0, 0.02, 0.0],
        delay_steps=extra,
    )
    expected = _observer_torques(fb, closed.states, closed.torques, extra)
    np.testing.assert_allclose(closed.torques, expected, rtol=1e-12, atol=1e-9)
    assert np.max(np.abs(fb.gains[:, :, -2:])) > 1.0  # the estimate is used


def test_the_observer_gains_satisfy_the_augmented_recursion(solution: Any) -> None:
    """K_k of the design on z = (dx, du_k-1, c, beta), c and beta constant, entering by
    E_k and v_k E_k."""
    fb = design_feedback(
        solution.arm_plan, FeedbackOptions(rate=100.0, hold=0.1, integral=True), backend="numpy"
    )
    n = 10
    worst = 0.0
    for k in range(fb.steps):
        f = np.zeros((n, n))
        g = np.zeros((n, 2))
        f[:6, :6] = fb.transition[k]
        f[:6, 6:8] = fb.input_matrix[k]
        f[:6, 8] = fb.disturbance_input[k]
        f[:6, 9] = fb.load_shape[k] * fb.disturbance_input[k]
        f[8:, 8:] = np.eye(2)
        g[6:8] = np.eye(2)
        p_next = fb.cost_to_go[k + 1]
        s = np.diag(fb.r * fb.dt[k]) + g.T @ p_next @ g
        gain = np.linalg.solve(s, g.T @ p_next @ f)
        worst = max(worst, np.max(np.abs(gain - fb.gains[k])) / max(np.max(np.abs(gain)), 1.0))
    assert worst < 1e-9
    compiled = design_feedback(
        solution.arm_plan, FeedbackOptions(rate=100.0, hold=0.1, integral=True)
    )
    np.testing.assert_allclose(compiled.gains, fb.gains, rtol=1e-9, atol=1e-9)


def test_the_disturbance_input_is_a_torque_on_joint_3(solution: Any) -> None:
    """E_k against the discretised input matrix: the same construction on joints 1-2
    (dt^2 / 2 M^-1 e_i, dt M^-1 e_i) matches Gamma_k to 0.3 %."""
    from planner.arm.dynamics import mass_matrix_terms

    fb = design_feedback(solution.arm_plan, FeedbackOptions(integral=True, hold=0.0))
    for k in (10, 1500, 2500):
        q = 0.5 * (fb.state_ref[k, :3] + fb.state_ref[k + 1, :3])
        m11, m12, m13, m22, m23, m33 = mass_matrix_terms(
            NOMINAL.constants, np.cos(q[1]), np.cos(q[2]), np.cos(q[1] + q[2])
        )
        inverse = np.linalg.inv(np.array([[m11, m12, m13], [m12, m22, m23], [m13, m23, m33]]))
        dt = fb.dt[k]
        shape = np.vstack([0.5 * dt**2 * inverse, dt * inverse])
        scale = np.max(np.abs(fb.input_matrix[k]))
        assert np.max(np.abs(shape[:, :2] - fb.input_matrix[k])) < 3e-3 * scale
        np.testing.assert_allclose(fb.disturbance_input[k], shape[:, 2], rtol=2e-3, atol=1e-9)


def test_backends_agree_with_the_observer(solution: Any) -> None:
    fb = design_feedback(
        solution.arm_plan,
        FeedbackOptions(rate=100.0, delay_steps=2, hold=0.1, integral=True),
        input_limits=(None, 11.0),
    )
    run = {"arm": _friction3(0.005), "noise": 1e-4, "max_substep": 2.5e-3}
    fast = closed_loop_check(fb, **run)
    slow = closed_loop_check(fb, **run, backend="numpy")
    assert fast[0].final_pose_error_max < 0.1  # clipped, yet no wind-up
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a.states, b.states, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(a.torques, b.torques, rtol=1e-9, atol=1e-8)
    assert fast[0].saturated_fraction == slow[0].saturated_fraction


def test_the_observer_rejects_unknown_friction_on_the_passive_joint(solution: Any) -> None:
    """The issue's target: Section 4 at 1 kHz, default design (one step of delay, 0.5 s
    hold), unknown damping 0.005 N m s/rad on joint 3 (docs/features.md section 9): with
    the observer the miss is <= 1e-3 at the end time and at the end of the hold (4.2e-4,
    2.7e-4), without it 1.2e-3 and 1.4e-2; the nominal arm still lands."""
    misses = {}
    for integral in (False, True):
        fb = design_feedback(solution.arm_plan, FeedbackOptions(integral=integral))
        closed, _ = closed_loop_check(fb, arm=_friction3(0.005))
        misses[integral] = (closed.final_pose_error_max, closed.hold_pose_error_max)
        nominal, _ = closed_loop_check(fb)
        assert nominal.final_pose_error_max < 1e-5 and nominal.hold_pose_error_max < 1e-5
    assert misses[False][0] > 1e-3 and misses[False][1] > 1e-2
    assert misses[True][0] <= 1e-3 and misses[True][1] <= 1e-3


def test_the_observer_learns_the_friction(solution: Any) -> None:
    """The estimate of (c, beta) at the end of the plan, read from the documented law:
    beta -4.6e-3 (the damping 0.005), c 1.4e-4."""
    fb = design_feedback(solution.arm_plan, FeedbackOptions(integral=True, hold=0.0))
    closed, _ = closed_loop_check(fb, arm=_friction3(0.005))
    theta, cov = np.zeros(2), fb.observer_covariance.copy()
    for k in range(1, fb.steps):
        h = np.array([1.0, fb.load_shape[k - 1]])
        applied = closed.torques[k - 1] - fb.tau_ref[k - 1]
        dx, last = (closed.states[i] - fb.state_ref[i] for i in (k, k - 1))
        predicted = (
            fb.transition[k - 1] @ last
            + fb.input_matrix[k - 1] @ applied
            + fb.disturbance_input[k - 1] * (h @ theta)
        )
        gain = cov @ h / (1.0 + h @ cov @ h)
        theta = theta + gain * (fb.observer_gain[k - 1] @ (dx - predicted))
        cov = cov - np.outer(gain, cov @ h)
    assert theta[1] == pytest.approx(-0.005, rel=0.1) and abs(theta[0]) < 3e-4


def test_the_observer_on_the_chained_form(solution: Any) -> None:
    """The chained form's observer (a load on xi3'', v_k the reference's xi3'): its
    usual final weights, two more gain columns, the nominal loop lands and the backends
    agree."""
    fb = design_feedback(solution.plan, FeedbackOptions(rate=200.0, integral=True))
    assert fb.gains.shape == (fb.steps, 2, 10)
    np.testing.assert_array_equal(fb.q_final, CHAINED_Q_FINAL)
    np.testing.assert_array_equal(fb.disturbance_input[:, 3:5], 0.0)  # b = e3
    run = {"state_error": [0.01, 0.0, 0.0, 0.0, 0.0, 0.0]}
    fast, _ = closed_loop_check(fb, **run)
    slow, _ = closed_loop_check(fb, **run, backend="numpy")
    assert fast.final_pose_error_max < 1e-4 and fast.hold_pose_error_max < 1e-4
    np.testing.assert_allclose(fast.states, slow.states, rtol=1e-9, atol=1e-9)


def test_the_arms_observer_defaults_to_the_larger_final_weights(solution: Any) -> None:
    on = design_feedback(solution.arm_plan, FeedbackOptions(rate=100.0, integral=True))
    np.testing.assert_array_equal(on.q_final, ARM_Q_FINAL_INTEGRAL)
    given = FeedbackOptions(rate=100.0, integral=True, q_final=(1.0,) * 6)
    np.testing.assert_array_equal(design_feedback(solution.arm_plan, given).q_final, 1.0)


def test_integral_must_be_a_bool() -> None:
    with pytest.raises(InvalidInputError) as info:
        FeedbackOptions(integral=1)  # type: ignore[arg-type]
    assert info.value.argument == "feedback.integral"


def test_the_observer_has_its_cost_and_memory(solution: Any) -> None:
    base = ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        arm=Arm(),
        duration=3.0,
        holonomy=Holonomy(form="48", sign="upper"),
    )
    off = estimate_cost(dataclasses.replace(base, feedback=FeedbackOptions()))
    on = estimate_cost(dataclasses.replace(base, feedback=FeedbackOptions(integral=True)))
    sampled = estimate_cost(
        dataclasses.replace(
            base,
            feedback=FeedbackOptions(integral=True),
            robustness=RobustnessOptions(samples=64),
        )
    )
    assert "integral" not in off.factors and "integral" not in off.memory
    assert on.fields["integral"] == "feedback.integral"
    assert on.factors["integral"] == pytest.approx(3500 * 5.0)  # 3.6 us per step measured
    assert on.memory["integral"] == pytest.approx(3500 * 640.0)
    assert sampled.factors["integral"] == pytest.approx(3500 * (5.0 + 64 * 1.0))
