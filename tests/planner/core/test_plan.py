"""The planner lands exactly on the goal: the paper's examples and random problems."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from planner import (
    HOLONOMY_FORMS,
    DurationError,
    InvalidInputError,
    PhaseOrderError,
    UnknownFormError,
    plan,
    simulate,
)
from planner.core.chained import propagate_period
from planner.core.holonomy import SIGNS
from planner.errors import AmplitudeOverflowError, TimeOutOfRangeError
from planner.options.checks import input_jumps

ORDERS = list(itertools.permutations(["xi1", "xi2", "xi3"]))
TOL = 1e-9


def assert_lands(p, rtol=1e-12, atol=1e-12, rate=50.0) -> None:
    """Closed form and DOP853 agree with the goal and with each other, scaled by the move."""
    scale = max(1.0, float(np.max(np.abs(p.goal - p.start))), float(np.max(np.abs(p.start))))
    np.testing.assert_allclose(p.final_state[:3], p.goal, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(p.final_state[3:], 0.0, rtol=0, atol=1e-12 * scale)
    result = simulate(p, p.sample_times(rate), rtol=rtol, atol=atol)
    assert result.success, result.message
    assert result.final_error <= TOL * scale
    assert result.max_deviation <= TOL * scale


def test_section33_example_reproduces_paper_amplitudes_and_lands() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    assert p.period == 1.0
    assert p.amplitudes.a_xi1 == pytest.approx(1 / (2 * math.pi), rel=1e-15)  # (64)
    assert p.amplitudes.b_xi2 == pytest.approx(1 / (2 * math.pi), rel=1e-15)
    assert p.amplitudes.a_holonomy == pytest.approx(1 / math.sqrt(3 * math.pi), rel=1e-15)  # (65)
    assert p.amplitudes.b_holonomy == pytest.approx(1 / math.sqrt(3 * math.pi), rel=1e-15)
    w2 = (2 * math.pi) ** 2
    a3 = 1 / math.sqrt(3 * math.pi)
    expected = [  # the schedule (51)
        ("move_xi1", 0, 1, (w2 / (2 * math.pi), 0), (0, 0)),
        ("move_xi2", 1, 2, (0, w2 / (2 * math.pi)), (0, 0)),
        ("holonomy_1", 2, 3, (a3 * w2, 0), (0, a3 * w2)),
        ("holonomy_2", 3, 4, (-a3 * w2, 0), (0, -a3 * w2)),
    ]
    for seg, (name, t0, t1, sin_c, cos_c) in zip(p.segments, expected, strict=True):
        assert (seg.name, seg.t_start, seg.t_end) == (name, t0, t1)
        np.testing.assert_allclose(seg.u_sin, sin_c, rtol=1e-15)
        np.testing.assert_allclose(seg.u_cos, cos_c, rtol=1e-15)
    result = simulate(p, p.sample_times(100))
    np.testing.assert_allclose(result.final_state, [1, 1, 1, 0, 0, 0], atol=TOL)
    # Intermediate states (52)-(59), which hold because the example starts at xi2 = 0.
    np.testing.assert_allclose(
        p.evaluate([1.0, 2.0]).state, [[1, 0, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0]], atol=1e-12
    )


@pytest.mark.parametrize(
    ("a_p", "b_p"),
    [
        (2 / 3, 1 / (3 * math.pi)),
        (math.sqrt(2) / (3 * math.sqrt(math.pi)), math.sqrt(2) / (3 * math.sqrt(math.pi))),
        (1 / (3 * math.pi), 2 / 3),
    ],
)
def test_section4_plan_in_chained_coordinates(a_p: float, b_p: float) -> None:
    p = plan([-0.325, 0, 0], [0.675, 0, 1], 3.0, form="48", ratio=a_p / b_p)
    assert [s.name for s in p.segments] == ["move_xi1", "holonomy_1", "holonomy_2"]
    assert p.amplitudes.a_xi1 == pytest.approx(1 / (2 * math.pi), rel=1e-15)
    assert p.amplitudes.a_holonomy == pytest.approx(a_p, rel=1e-14)
    assert p.amplitudes.b_holonomy == pytest.approx(b_p, rel=1e-14)
    assert a_p * b_p == pytest.approx(2 / (9 * math.pi), rel=1e-14)
    w2 = (2 * math.pi) ** 2  # T = 1 s
    np.testing.assert_allclose(p.segments[1].u_cos, (a_p * w2, 0), rtol=1e-14)
    np.testing.assert_allclose(p.segments[1].u_sin, (0, -b_p * w2), rtol=1e-14)
    np.testing.assert_allclose(p.segments[2].u_sin, (0, b_p * w2), rtol=1e-14)
    result = simulate(p, p.sample_times(100))
    np.testing.assert_allclose(result.final_state, [0.675, 0, 1, 0, 0, 0], atol=TOL)
    assert result.max_deviation <= TOL


@pytest.mark.parametrize("form", sorted(HOLONOMY_FORMS))
@pytest.mark.parametrize("sign", SIGNS)
@pytest.mark.parametrize("order", ORDERS)
def test_every_form_sign_and_order_lands_from_nonzero_xi2(form, sign, order) -> None:
    p = plan([0.2, 0.3, -0.1], [0.9, -0.4, 0.5], 4.0, form=form, sign=sign, phase_order=order)
    assert [s.phase for s in p.segments] == [
        ph for ph in order for _ in range(len(p.form.periods) if ph == "xi3" else 1)
    ]
    assert_lands(p)
    if p.form.smooth:  # sines only everywhere: the inputs never jump, at 0, T or between
        assert input_jumps(p) == []


def test_xi1_phase_runs_at_the_xi2_of_its_place_in_the_order() -> None:
    """Moving xi1 by d1 at xi2 = c shifts xi3 by c*d1; the holonomy absorbs the rest."""
    first = plan([0, 2, 0], [1, 3, 0], 3.0, phase_order=("xi1", "xi2", "xi3"))
    last = plan([0, 2, 0], [1, 3, 0], 3.0, phase_order=("xi2", "xi1", "xi3"))
    assert first.amplitudes.holonomy_displacement == pytest.approx(-2.0)
    assert last.amplitudes.holonomy_displacement == pytest.approx(-3.0)
    # What the paper's xi2 = 0 reasoning would claim after P1: xi3 unchanged. It is not.
    assert first.evaluate(1.0).xi[0, 2] == pytest.approx(2.0, abs=1e-12)
    assert_lands(first)
    assert_lands(last)


def test_phases_with_nothing_to_do_are_dropped_and_time_shared() -> None:
    p = plan([0, 0, 0], [0, 0, 1], 4.0)
    assert [s.name for s in p.segments] == ["holonomy_1", "holonomy_2"]
    assert p.period == 2.0 and p.omega == pytest.approx(math.pi)
    p = plan([0, 0, 0], [1, 0, 0], 2.0)
    assert [s.name for s in p.segments] == ["move_xi1"]
    assert p.period == 2.0
    # xi1 at xi2 = 1 moves xi3 by exactly what the goal asks: no holonomy phase needed.
    p = plan([0, 1, 0], [2, 1, 2], 1.0)
    assert [s.name for s in p.segments] == ["move_xi1"]
    assert_lands(p)


def test_no_motion_holds_the_start() -> None:
    p = plan([1, 2, 3], [1, 2, 3], 2.0)
    assert p.segments == ()
    traj = p.evaluate([0.0, 1.0, 2.0])
    np.testing.assert_array_equal(traj.xi, [[1, 2, 3]] * 3)
    np.testing.assert_array_equal(traj.u, 0.0)
    assert simulate(p).final_error == 0.0


def test_displacements_do_not_depend_on_duration_amplitudes_scale_with_omega_squared() -> None:
    slow = plan([0, 0, 0], [1, 1, 1], 4.0)
    fast = plan([0, 0, 0], [1, 1, 1], 2.0)
    assert slow.amplitudes == fast.amplitudes
    for s_seg, f_seg in zip(slow.segments, fast.segments, strict=True):
        np.testing.assert_allclose(np.array(f_seg.u_sin), 4 * np.array(s_seg.u_sin), rtol=1e-14)
    assert_lands(fast)


@pytest.mark.parametrize("ratio", [0.01, 0.5, 1.0, 7.0, 300.0])
def test_ratio_sets_a_over_b_and_b_carries_the_sign(ratio: float) -> None:
    up = plan([0, 0, 0], [0, 0, 2], 2.0, ratio=ratio)
    down = plan([0, 0, 0], [0, 0, -2], 2.0, ratio=ratio)
    for p, sign in ((up, 1), (down, -1)):
        a, b = p.amplitudes.a_holonomy, p.amplitudes.b_holonomy
        assert a > 0 and math.copysign(1, b) == sign
        assert a / abs(b) == pytest.approx(ratio, rel=1e-14)
        assert p.form.gain * a * b == pytest.approx(2 * sign, rel=1e-14)
        assert_lands(p)


def test_evaluate_is_right_continuous_and_exact_at_the_end() -> None:
    p = plan([0, 0, 0], [0, 0, 1], 2.0, form="48")
    # u1 jumps at t = 1 (cosine of holonomy_1 ends at +a w^2, holonomy_2 has u1 = 0).
    assert p.evaluate(1.0).u[0, 0] == 0.0
    assert p.evaluate(np.nextafter(1.0, 0)).u[0, 0] == pytest.approx(p.segments[0].u_cos[0])
    end = p.evaluate(2.0)
    np.testing.assert_array_equal(end.state[0], p.final_state)
    # The closed form is evaluated, not replaced by the goal: equal up to rounding.
    np.testing.assert_allclose(end.xi[0], [0, 0, 1], rtol=0, atol=4 * np.finfo(float).eps)
    np.testing.assert_array_equal(end.xi_dot[0, :2], [0, 0])


def test_effort_and_peak_are_exact() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    numeric = sum(
        quad(lambda t: float(np.sum(p.evaluate(t).u ** 2)), s.t_start, s.t_end, epsabs=0)[0]
        for s in p.segments
    )
    assert p.effort == pytest.approx(numeric, rel=1e-12)
    t = np.linspace(0, 4, 400001)
    u = p.evaluate(t).u
    np.testing.assert_allclose(p.peak_input, np.max(np.abs(u), axis=0), rtol=1e-8)


small = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(small, small, small)


@settings(max_examples=60, deadline=None)
@given(
    start=vec3,
    goal=vec3,
    duration=st.floats(0.5, 20),
    form=st.sampled_from(sorted(HOLONOMY_FORMS)),
    sign=st.sampled_from(SIGNS),
    order=st.sampled_from(ORDERS),
    ratio=st.floats(0.1, 10),
)
def test_random_problems_land(start, goal, duration, form, sign, order, ratio) -> None:
    p = plan(start, goal, duration, form=form, sign=sign, phase_order=order, ratio=ratio)
    assert_lands(p, rate=20.0)
    assert p.boundaries[0] == 0.0 and p.boundaries[-1] == duration


@pytest.mark.parametrize(
    ("kwargs", "error", "argument"),
    [
        ({"start": [0, 0]}, InvalidInputError, "start"),
        ({"goal": [0, float("nan"), 0]}, InvalidInputError, "goal"),
        ({"goal": "abc"}, InvalidInputError, "goal"),
        ({"duration": 0.0}, DurationError, "duration"),
        ({"duration": -1.0}, DurationError, "duration"),
        ({"duration": float("inf")}, DurationError, "duration"),
        ({"ratio": 0.0}, InvalidInputError, "ratio"),
        ({"form": "46"}, UnknownFormError, "form"),
        ({"sign": "+"}, UnknownFormError, "sign"),
        ({"phase_order": ["xi1", "xi2"]}, PhaseOrderError, "phase_order"),
        ({"phase_order": ["xi1", "xi1", "xi3"]}, PhaseOrderError, "phase_order"),
        ({"phase_order": "xi1xi2xi3"}, PhaseOrderError, "phase_order"),
        ({"goal": [1e308, 0, 0], "start": [-1e308, 0, 0]}, AmplitudeOverflowError, "goal"),
        ({"goal": [1e200, 0, 0], "duration": 1e-110}, AmplitudeOverflowError, "duration"),
        ({"goal": [10**400, 0, 0]}, InvalidInputError, "goal"),
        ({"goal": [1e150, 1e150, 0], "duration": 1e-100}, AmplitudeOverflowError, "duration"),
        ({"goal": [1.0, 1e300, 1.0], "duration": 1e-5}, AmplitudeOverflowError, "duration"),
    ],
)
def test_bad_arguments_raise_and_name_the_argument(kwargs, error, argument) -> None:
    args = {"start": [0, 0, 0], "goal": [1, 1, 1], "duration": 1.0} | kwargs
    with pytest.raises(error) as exc:
        plan(args.pop("start"), args.pop("goal"), args.pop("duration"), **args)
    assert exc.value.argument == argument


@settings(max_examples=60, deadline=None)
@given(
    start=vec3,
    goal=vec3,
    duration=st.floats(0.01, 100),
    form=st.sampled_from(sorted(HOLONOMY_FORMS)),
    sign=st.sampled_from(SIGNS),
    order=st.sampled_from(ORDERS),
    ratio=st.floats(0.01, 100),
)
def test_boundary_states_on_floats_are_the_vectorised_closed_form(
    start, goal, duration, form, sign, order, ratio
) -> None:
    """plan() propagates on Python floats; the array path gives the same digits."""
    p = plan(start, goal, duration, form=form, sign=sign, phase_order=order, ratio=ratio)
    for k, seg in enumerate(p.segments):
        z = p.segment_states[k : k + 1]
        xi, xi_dot, _ = propagate_period(
            z[:, :3], z[:, 3:], np.array([seg.u_sin]), np.array([seg.u_cos]), p.omega
        )
        assert np.array_equal(np.concatenate([xi[0], xi_dot[0]]), p.segment_states[k + 1])


def test_evaluation_outside_the_plan_is_refused() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    with pytest.raises(TimeOutOfRangeError):
        p.evaluate([-1e-9])
    with pytest.raises(TimeOutOfRangeError):
        p.evaluate(4.000001)
    with pytest.raises(InvalidInputError):
        p.evaluate([[0.0]])
