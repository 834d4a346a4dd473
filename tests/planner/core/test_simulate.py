"""The validation integrator reports honestly, including when a plan is wrong."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner import InvalidInputError, plan, simulate
from planner.options.refine import refine


def test_reports_work_and_tolerances() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    tight = simulate(p, p.sample_times(10))
    loose = simulate(p, p.sample_times(10), rtol=1e-6, atol=1e-6)
    assert tight.success and loose.success
    assert (tight.rtol, tight.atol, loose.rtol) == (1e-12, 1e-12, 1e-6)
    assert tight.nfev > loose.nfev > 0
    assert tight.final_error < 1e-11 < loose.final_error
    assert tight.state.shape == (tight.t.size, 6)


def test_detects_a_plan_that_does_not_land() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    seg = p.segments[-1]
    broken_seg = dataclasses.replace(seg, u_sin=(seg.u_sin[0] * 1.01, seg.u_sin[1]))
    broken = dataclasses.replace(p, segments=(*p.segments[:-1], broken_seg))
    result = simulate(broken, broken.sample_times(10))
    assert result.final_error > 1e-3


def test_simulation_does_not_use_the_closed_form_states() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    lying = dataclasses.replace(p, segment_states=p.segment_states + 0.5)
    result = simulate(lying, lying.sample_times(10))
    assert result.final_error < 1e-11  # the inputs still land
    assert result.max_deviation > 0.4  # but the claimed states are caught


@pytest.mark.parametrize("bad", [0.0, 1e-16, 1.0, float("nan")])
def test_tolerances_are_checked(bad: float) -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    with pytest.raises(InvalidInputError) as exc:
        simulate(p, rtol=bad)
    assert exc.value.argument == "rtol"


def test_default_times_are_the_boundaries() -> None:
    p = plan([0, 0, 0], [1, 1, 1], 4.0)
    np.testing.assert_array_equal(simulate(p).t, p.boundaries)


def test_comparison_times_off_the_boundaries_do_not_change_the_result() -> None:
    # Regression: each segment used to restart from the state at its last comparison
    # time instead of at its end, so times that skip a boundary broke the validation.
    p = plan([0.2, 0.3, -0.1], [0.9, -0.4, 0.5], 4.0)
    on = simulate(p, p.sample_times(10))
    off = simulate(p, [0.1, 1.7, 2.9])
    assert off.success
    assert off.final_error < 1e-11
    assert off.max_deviation < 1e-10
    assert abs(off.final_error - on.final_error) < 1e-12


# -- refined plans: one polynomial piece over the whole motion -----------------------------


def test_validates_a_refined_plan() -> None:
    r = refine(plan([0.2, 0.3, -0.1], [0.9, -0.4, 0.5], 4.0))
    result = simulate(r, r.sample_times(10))
    assert result.success and result.message == "ok"
    assert result.final_error < 1e-11
    assert result.max_deviation < 1e-10
    np.testing.assert_array_equal(simulate(r).t, [0.0, 4.0])
    off = simulate(r, [0.1, 1.7, 2.9])
    assert abs(off.final_error - result.final_error) < 1e-12


def test_detects_a_refined_plan_that_does_not_land() -> None:
    r = refine(plan([0, 0, 0], [1, 1, 1], 4.0))
    coefficients = r.input_coefficients.copy()
    coefficients[0, 3] *= 1.01
    broken = dataclasses.replace(r, input_coefficients=coefficients)
    assert simulate(broken, broken.sample_times(10)).final_error > 1e-4


def test_refined_simulation_does_not_use_the_closed_form_states() -> None:
    r = refine(plan([0, 0, 0], [1, 1, 1], 4.0))
    positions = r.position_coefficients.copy()
    positions[:, 0] += 0.5
    lying = dataclasses.replace(r, position_coefficients=positions)
    result = simulate(lying, lying.sample_times(10))
    assert result.final_error < 1e-11
    assert result.max_deviation > 0.4
