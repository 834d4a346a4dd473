"""Monte Carlo robustness: the Section 4 plan with its LQR against open loop, the chained
form, determinism, the worst sample, speed, bad input."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import Arm, ArmProblem, ChainedProblem, Holonomy, TaskPose, solve
from planner.core.deadline import Deadline
from planner.errors import DeadlineExceededError, InvalidInputError
from planner.options import robustness
from planner.options.feedback import Feedback, closed_loop_check, design_feedback, warm_up
from planner.options.robustness import RobustnessOptions, RobustnessReport, run_robustness

SECTION4_MC = RobustnessOptions(
    samples=64, seed=1, mass=0.02, inertia=0.02, com_offset=1e-3, q0=0.01
)
"""2 % mass and inertia, 1 mm (absolute) centre of mass, 0.01 rad start angles."""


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


@pytest.fixture(scope="module")
def feedback(solution: Any) -> Feedback:
    return design_feedback(solution.arm_plan)


@pytest.fixture(scope="module")
def report(feedback: Feedback) -> RobustnessReport:
    run_robustness(feedback, RobustnessOptions(samples=1))  # compiled before timing
    return run_robustness(feedback, SECTION4_MC)


def test_section4_monte_carlo(report: RobustnessReport) -> None:
    closed, open_loop = report.closed_loop, report.open_loop
    assert report.samples == 64
    assert closed.final_pose_error.p95 <= 5e-3
    assert closed.final_pose_error.p50 <= closed.final_pose_error.p95 <= closed.final_pose_error.max
    assert closed.final_speed.max < 5e-3
    assert open_loop.final_pose_error.p50 > 0.1  # the feedforward alone is lost
    assert open_loop.peak_torque1.max == pytest.approx(30.97, abs=0.05)
    assert closed.peak_torque1.max < 40.0


def test_worst_sample_reproduces(feedback: Feedback, report: RobustnessReport) -> None:
    worst = report.worst
    assert worst.index == int(np.argmax(report.closed_pose_errors))
    assert worst.arm is not None
    closed, open_loop = closed_loop_check(
        feedback, arm=worst.arm, state_error=np.concatenate([worst.q0, worst.q_dot0])
    )
    assert closed.final_pose_error_max == pytest.approx(report.closed_loop.final_pose_error.max)
    assert open_loop.final_pose_error_max == pytest.approx(report.open_pose_errors[worst.index])
    assert np.all(np.abs(worst.mass) <= 0.02) and np.all(np.abs(worst.com_offset) <= 1e-3)
    np.testing.assert_array_equal(worst.length, 0.0)


def _window_maxima(feedback: Feedback, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brute force: the max-norm position error at each of the N + 1 control times, and
    its maximum over each run of ceil/floor-equal windows, with the window's last time."""
    n = feedback.steps
    reference = np.vstack([feedback.state_ref, feedback.final_state])
    times = np.append(feedback.t, feedback.horizon)  # the end of the hold
    error = [max(abs(states[k, i] - reference[k, i]) for i in range(3)) for k in range(n + 1)]
    m = min(robustness.ENVELOPE_POINTS, n + 1)
    edges = [int(np.floor(j * (n + 1) / m)) for j in range(m + 1)]
    maxima = np.array([max(error[edges[j] : edges[j + 1]]) for j in range(m)])
    return np.array([times[edges[j + 1] - 1] for j in range(m)]), maxima


def test_envelope_reproduces_its_worst_samples(
    feedback: Feedback, report: RobustnessReport
) -> None:
    """The envelope's times, percentiles and both worst curves, against the worst samples
    simulated again and window maxima taken by hand."""
    envelope = report.envelope
    assert envelope.t.shape == (robustness.ENVELOPE_POINTS,)
    assert envelope.t[-1] == feedback.horizon and np.all(np.diff(envelope.t) > 0)
    assert report.closed_tracking_errors.shape == (64, robustness.ENVELOPE_POINTS)
    assert envelope.closed_loop.worst_index == report.worst.index
    assert envelope.open_loop.worst_index == int(np.argmax(report.open_pose_errors))
    for loop, errors in (
        (envelope.closed_loop, report.closed_tracking_errors),
        (envelope.open_loop, report.open_tracking_errors),
    ):
        p50, p95 = np.percentile(errors, [50, 95], axis=0)
        np.testing.assert_array_equal(loop.p50, p50)
        np.testing.assert_array_equal(loop.p95, p95)
        assert np.all(loop.p50 <= loop.p95)
    worst = report.worst
    assert worst.arm is not None
    closed, _ = closed_loop_check(
        feedback, arm=worst.arm, state_error=np.concatenate([worst.q0, worst.q_dot0])
    )
    times, maxima = _window_maxima(feedback, closed.states)
    np.testing.assert_array_equal(times, envelope.t)
    np.testing.assert_allclose(envelope.closed_loop.worst, maxima, rtol=1e-9, atol=1e-15)
    # the open loop's worst sample from its own draws (drawn in the documented order)
    s = envelope.open_loop.worst_index
    rng = np.random.default_rng(SECTION4_MC.seed)
    widths = {"input_gain": 2}
    draws = {
        name: getattr(SECTION4_MC, name) * rng.uniform(-1.0, 1.0, (64, widths.get(name, 3)))
        for name in ("mass", "inertia", "com", "com_offset", "length", "q0", "q_dot0", "input_gain")
    }
    true_arm = robustness._perturbed_arm(feedback.arm, draws, s)  # type: ignore[arg-type]
    _, open_run = closed_loop_check(
        feedback, arm=true_arm, state_error=np.concatenate([draws["q0"][s], draws["q_dot0"][s]])
    )
    _, maxima = _window_maxima(feedback, open_run.states)
    np.testing.assert_allclose(envelope.open_loop.worst, maxima, rtol=1e-9, atol=1e-15)
    assert envelope.open_loop.worst[-1] > 1e3 * envelope.closed_loop.worst[-1]


def test_envelope_windows_cover_every_time() -> None:
    for steps in (1, 5, 399, 400, 3000, 5437):
        starts = robustness.envelope_windows(steps)
        assert starts[0] == 0 and starts.size == min(robustness.ENVELOPE_POINTS, steps + 1)
        sizes = np.diff(np.append(starts, steps + 1))
        assert sizes.min() >= 1 and sizes.max() - sizes.min() <= 1


def test_deterministic_for_a_seed(feedback: Feedback, report: RobustnessReport) -> None:
    again = run_robustness(feedback, SECTION4_MC)
    np.testing.assert_array_equal(again.closed_pose_errors, report.closed_pose_errors)
    other = run_robustness(
        feedback, RobustnessOptions(samples=64, seed=2, mass=0.02, inertia=0.02, q0=0.01)
    )
    assert not np.array_equal(other.closed_pose_errors, report.closed_pose_errors)


def test_speed(feedback: Feedback) -> None:
    """64 samples, closed and open loop, 3 s at 1 kHz: <= 1 s here (2 s of slack for a
    loaded machine)."""
    start = time.perf_counter()
    run_robustness(feedback, SECTION4_MC)
    assert time.perf_counter() - start < 3.0


def test_numpy_reference_agrees(feedback: Feedback) -> None:
    options = RobustnessOptions(
        samples=3,
        seed=5,
        mass=0.02,
        inertia=0.02,
        com=0.01,
        length=0.01,
        q_dot0=0.01,
        input_gain=0.01,
        noise=1e-5,
        delay_steps=1,
    )
    fast = run_robustness(feedback, options)
    slow = run_robustness(feedback, options, backend="numpy")
    np.testing.assert_allclose(fast.closed_pose_errors, slow.closed_pose_errors, atol=1e-11)
    np.testing.assert_allclose(fast.open_pose_errors, slow.open_pose_errors, atol=1e-8)


@pytest.mark.parametrize("batch_bytes", [1, 5 * 8 * 28 * 1000])
def test_batches_change_no_number(
    feedback: Feedback, monkeypatch: pytest.MonkeyPatch, batch_bytes: int
) -> None:
    """One sample per batch, a few per batch, all in one: the same report to the bit (the
    noise drawn batch by batch is the one draw of (samples, steps, 6))."""
    options = RobustnessOptions(samples=9, seed=5, mass=0.05, q0=0.01, noise=1e-3, delay_steps=1)
    whole = run_robustness(feedback, options)
    assert robustness.batch_samples(feedback.steps) >= options.samples
    monkeypatch.setattr(robustness, "BATCH_BYTES", batch_bytes)
    assert robustness.batch_samples(feedback.steps) < options.samples
    batched = run_robustness(feedback, options)
    np.testing.assert_array_equal(batched.closed_pose_errors, whole.closed_pose_errors)
    np.testing.assert_array_equal(batched.open_pose_errors, whole.open_pose_errors)
    assert batched.closed_loop == whole.closed_loop
    assert batched.open_loop == whole.open_loop
    assert batched.worst.index == whole.worst.index
    np.testing.assert_array_equal(batched.closed_tracking_errors, whole.closed_tracking_errors)
    np.testing.assert_array_equal(batched.open_tracking_errors, whole.open_tracking_errors)


def test_a_batch_is_bounded() -> None:
    """The batch's trajectories fit BATCH_BYTES, whatever the steps (at least a sample)."""
    for steps in (10, 1000, 50_000, 10**6):
        b = robustness.batch_samples(steps)
        assert b >= 1
        if b > 1:
            assert b * 2 * robustness.BYTES_PER_SAMPLE_STEP * (steps + 1) <= robustness.BATCH_BYTES


def test_noise_and_delay_stay_bounded(feedback: Feedback) -> None:
    result = run_robustness(
        feedback, RobustnessOptions(samples=8, seed=3, noise=1e-5, delay_steps=2, q0=0.005)
    )
    assert result.closed_loop.final_pose_error.max < 1e-3


def test_chained_form(solution: Any) -> None:
    fb = design_feedback(solution.plan)
    result = run_robustness(
        fb, RobustnessOptions(samples=32, seed=0, q0=0.01, q_dot0=0.01, input_gain=0.02, noise=1e-4)
    )
    assert result.closed_loop.final_pose_error.p95 < 1e-3
    assert result.open_loop.final_pose_error.p50 > 1e-2
    assert result.worst.arm is None
    with pytest.raises(InvalidInputError) as info:
        run_robustness(fb, RobustnessOptions(samples=4, mass=0.01))
    assert info.value.argument == "robustness.mass"


@pytest.mark.parametrize(
    ("options", "argument"),
    [
        ({"samples": -1}, "robustness.samples"),
        ({"samples": 1.5}, "robustness.samples"),
        ({"seed": -3}, "robustness.seed"),
        ({"mass": -0.01}, "robustness.mass"),
        ({"inertia": 1.0}, "robustness.inertia"),
        ({"com": float("nan")}, "robustness.com"),
        ({"length": -1e-3}, "robustness.length"),
        ({"q0": -0.1}, "robustness.q0"),
        ({"q_dot0": float("inf")}, "robustness.q_dot0"),
        ({"noise": -1.0}, "robustness.noise"),
        ({"delay_steps": -1}, "robustness.delay_steps"),
    ],
)
def test_bad_options(options: dict[str, Any], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        RobustnessOptions(**options)
    assert info.value.argument == argument


def test_bad_runs(feedback: Feedback) -> None:
    for options, kwargs in (
        (RobustnessOptions(samples=0), {}),
        (RobustnessOptions(samples=65), {"max_samples": 64}),
        (RobustnessOptions(samples=2, length=2.0), {}),
        (RobustnessOptions(samples=2, delay_steps=5000), {}),
    ):
        with pytest.raises(InvalidInputError) as info:
            run_robustness(feedback, options, **kwargs)
        assert (info.value.argument or "").startswith("robustness.")


def test_deadline(feedback: Feedback) -> None:
    with pytest.raises(DeadlineExceededError, match="the robustness analysis"):
        run_robustness(feedback, RobustnessOptions(samples=2), deadline=Deadline(-1.0))


FEATURES = Path(__file__).resolve().parents[3] / "docs" / "features.md"


def _documented() -> str:
    """docs/features.md with its line breaks and runs of spaces as single spaces."""
    return " ".join(FEATURES.read_text(encoding="utf-8").split())


def _sci(value: float, digits: int = 2) -> str:
    """As docs/features.md writes it: 1.5e-4 (two significant digits by default)."""
    mantissa, exponent = f"{value:.{digits - 1}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def test_statistics_report_their_count_and_upper_bound(report: RobustnessReport) -> None:
    for stats in (report.closed_loop, report.open_loop):
        for figure in (stats.final_pose_error, stats.final_speed, stats.peak_torque1):
            assert figure.n == 64
            assert figure.p95_upper == figure.max  # j = 64 for 64 samples
            assert figure.p95 <= figure.p95_upper


def test_documented_section4_figures(report: RobustnessReport) -> None:
    """docs/features.md §7's Section 4 Monte Carlo (64 samples, seed 1) is what the code
    computes."""
    closed, open_loop = report.closed_loop.final_pose_error, report.open_loop.final_pose_error
    docs = _documented()
    assert '"samples": 64, "seed": 1, "mass": 0.02, "inertia": 0.02, "com_offset": 0.001' in docs
    assert (
        f"over the 64 samples is p50 {_sci(closed.p50)}, p95 {_sci(closed.p95)}, "
        f"max {_sci(closed.max)}" in docs
    )
    assert f"same samples: p50 {open_loop.p50:.2f}, p95 {open_loop.p95:.2f}" in docs
    row = (
        f"| 1 | 64 | {_sci(closed.p50, 3)} | {_sci(closed.p95, 3)} | "
        f"{_sci(float(np.percentile(report.closed_pose_errors, 99)), 3)} | "
        f"{_sci(closed.max, 3)} | {_sci(closed.p95_upper or 0.0, 3)} (X_(64)) |"
    )
    assert row in docs


def test_documented_1024_sample_tail(feedback: Feedback, report: RobustnessReport) -> None:
    """The tail table's seed-1 row at 1,024 samples; the 64-sample max is below the
    1,024-sample max (by 19 %) and above its p95 and p95_upper."""
    options = dataclasses.replace(SECTION4_MC, samples=1024)
    run = run_robustness(feedback, options)
    big = run.closed_loop.final_pose_error
    assert big.n == 1024 and big.p95_upper is not None
    assert big.p95_upper == float(np.sort(run.closed_pose_errors)[984])
    small = report.closed_loop.final_pose_error
    assert big.p95 <= big.p95_upper <= small.max < big.max
    assert 1.0 - small.max / big.max == pytest.approx(0.19, abs=0.005)
    assert f"{_sci(big.max, 3)} | {_sci(big.p95_upper, 3)} (X_(985)) |" in _documented()


CHAINED_SECTION4 = ChainedProblem(
    start=[-0.325, 0, 0],
    goal=[0.675, 0, 1],
    duration=3.0,
    holonomy=Holonomy(form="48", sign="upper"),
)
"""The Section 4 motion's chained plan as a chained-form request (docs/features.md §7)."""


def test_documented_chained_figures() -> None:
    """docs/features.md §7's chained-form single run (noise seed 0) and its Monte Carlo
    (64 samples, seed 0)."""
    fb = design_feedback(solve(CHAINED_SECTION4).plan)
    closed, open_loop = closed_loop_check(
        fb,
        state_error=[0.01, -0.01, 0.01, 0, 0, 0],
        input_gain=[0.02, -0.02],
        noise=1e-4,
        seed=0,
    )
    docs = _documented()
    assert (
        '"goal": [0.675, 0, 1], "duration": 3, "holonomy": {"form": "48", "sign": "upper"}' in docs
    )
    assert (
        f"of {_sci(closed.final_pose_error_max)} closed loop against "
        f"{open_loop.final_pose_error_max:.3f} open loop" in docs
    )
    mc = run_robustness(
        fb, RobustnessOptions(samples=64, seed=0, q0=0.01, input_gain=0.02, noise=1e-4)
    )
    c, o = mc.closed_loop.final_pose_error, mc.open_loop.final_pose_error
    assert (
        f"over the 64 samples of p50 {_sci(c.p50)}, p95 {_sci(c.p95)}, max {_sci(c.max)} "
        f"(open loop: p50 {_sci(o.p50)}, p95 {_sci(o.p95)})" in docs
    )


def test_fewer_than_59_samples_have_no_upper_bound(feedback: Feedback) -> None:
    result = run_robustness(feedback, RobustnessOptions(samples=8, seed=3, q0=0.005))
    assert result.closed_loop.final_pose_error.n == 8
    assert result.closed_loop.final_pose_error.p95_upper is None


def test_documented_envelope_figures(feedback: Feedback, report: RobustnessReport) -> None:
    """docs/features.md, 'The closed loop in the figure and the log' (seed 1, 64 samples):
    at the end time t_f (its window) and at the end of the 0.5 s hold."""
    envelope = report.envelope
    closed, open_loop = envelope.closed_loop, envelope.open_loop
    at_end = int(np.searchsorted(envelope.t, feedback.duration))  # the window holding t_f
    assert closed.p95[0] == pytest.approx(9.7e-3, rel=0.01)
    assert closed.p50[at_end] == pytest.approx(7.9e-5, rel=0.01)
    assert closed.p95[at_end] == pytest.approx(1.88e-4, rel=0.01)
    assert closed.p50[-1] == pytest.approx(2.8e-4, rel=0.01)
    assert closed.p95[-1] == pytest.approx(6.1e-4, rel=0.01)
    assert open_loop.p50[at_end] == pytest.approx(8.36, rel=0.01)
    assert open_loop.p95[at_end] == pytest.approx(17.8, rel=0.01)
    assert open_loop.worst_index == 22
    assert open_loop.worst[at_end] == pytest.approx(3.22, rel=0.01)
    nominal, open_run = closed_loop_check(feedback)
    reference = np.vstack([feedback.state_ref, feedback.final_state])[:, :3]
    error = np.max(np.abs(nominal.states[:, :3] - reference), axis=1)
    assert np.max(error) == pytest.approx(1.88e-6, rel=0.01)
    assert error[feedback.plan_steps] == pytest.approx(2.18e-7, rel=0.01)
    assert error[-1] == pytest.approx(8.1e-8, rel=0.01)
    k = feedback.plan_steps
    assert np.max(np.abs(open_run.states[k, :3] - reference[k])) == pytest.approx(1.9e-4, rel=0.01)
    position = np.sqrt(np.sum(feedback.gains[:, :, :3] ** 2, axis=(1, 2)))
    rate = np.sqrt(np.sum(feedback.gains[:, :, 3:6] ** 2, axis=(1, 2)))
    pending = np.sqrt(np.sum(feedback.gains[:, :, 6:] ** 2, axis=(1, 2)))
    assert position.max() == pytest.approx(1.19e3, rel=0.01)
    assert rate.max() == pytest.approx(595.0, rel=0.01)
    assert pending.max() == pytest.approx(0.993, rel=0.01)
    assert position[-1] == 0.0  # the last d = 1 gains: nothing applied after the hold


_OLD_DRAWS = ("mass", "inertia", "com", "com_offset", "length", "q0", "q_dot0", "input_gain")


def test_unknown_loads_are_drawn_after_the_others() -> None:
    """The loads' draws follow every earlier one: with them the earlier draws are the same
    to the bit, and without them (magnitude 0) the generator is where it was before they
    existed (the noise that follows is unchanged)."""
    base = RobustnessOptions(samples=16, seed=3, mass=0.02, q0=0.01, input_gain=0.01)
    loaded = dataclasses.replace(base, damping=(0.0, 0.0, 0.005), friction=0.01, gravity=0.5)
    plain_rng, loaded_rng = np.random.default_rng(3), np.random.default_rng(3)
    plain = robustness.draw_perturbations(base, 16, plain_rng)
    drawn = robustness.draw_perturbations(loaded, 16, loaded_rng)
    for name in _OLD_DRAWS:
        np.testing.assert_array_equal(drawn[name], plain[name])
    reference = np.random.default_rng(3)
    for width in (3, 3, 3, 3, 3, 3, 3, 2):
        reference.uniform(-1.0, 1.0, (16, width))
    np.testing.assert_array_equal(plain_rng.standard_normal(8), reference.standard_normal(8))
    for name in ("damping", "friction", "gravity"):
        np.testing.assert_array_equal(plain[name], 0.0)
    np.testing.assert_array_equal(drawn["damping"][:, :2], 0.0)
    assert np.all((drawn["damping"][:, 2] >= 0.0) & (drawn["damping"][:, 2] <= 0.005))
    assert np.all((drawn["friction"] >= 0.0) & (drawn["friction"] <= 0.01))
    assert np.all(np.hypot(*drawn["gravity"].T) <= 0.5)
    assert np.max(np.hypot(*drawn["gravity"].T)) > 0.3


def test_unknown_friction_and_tilt_act_on_the_true_arms(feedback: Feedback) -> None:
    """The worst sample's drawn loads are on its true arm (added to the nominal's), and
    its closed loop reproduces; unknown friction on joint 3 costs accuracy."""
    options = RobustnessOptions(samples=4, seed=2, damping=(0.0, 0.0, 0.005), gravity=0.02)
    report = run_robustness(feedback, options)
    worst = report.worst
    assert worst.arm is not None
    assert [link.damping for link in worst.arm.links] == [0.0, 0.0, worst.damping[2]]
    assert 0.0 < worst.damping[2] <= 0.005
    assert worst.arm.gravity == (worst.gravity[0], worst.gravity[1])
    np.testing.assert_array_equal(worst.friction, 0.0)
    closed, _ = closed_loop_check(feedback, arm=worst.arm)
    assert closed.final_pose_error_max == pytest.approx(report.closed_loop.final_pose_error.max)
    assert report.closed_loop.final_pose_error.max > 1e-4  # the nominal lands within 1e-7


@pytest.mark.parametrize(
    ("options", "argument"),
    [
        ({"damping": -0.01}, "robustness.damping"),
        ({"damping": (0.0, 0.01)}, "robustness.damping"),
        ({"friction": (0.0, 0.0, float("nan"))}, "robustness.friction"),
        ({"friction": True}, "robustness.friction"),
        ({"gravity": -1.0}, "robustness.gravity"),
    ],
)
def test_bad_load_magnitudes(options: dict[str, Any], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        RobustnessOptions(**options)
    assert info.value.argument == argument


def test_the_chained_form_has_no_loads(solution: Any) -> None:
    fb = design_feedback(solution.plan)
    with pytest.raises(InvalidInputError) as info:
        run_robustness(fb, RobustnessOptions(samples=1, damping=(0.0, 0.0, 0.01)))
    assert info.value.argument == "robustness.damping"
