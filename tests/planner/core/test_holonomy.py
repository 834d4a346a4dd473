"""Every holonomy form's gain, checked against numerical integration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.core.holonomy import (
    HOLONOMY_FORMS,
    PAPER_FORMS,
    SIGNS,
    SMOOTH_FORMS,
    check_sign,
    holonomy_form,
)
from planner.errors import UnknownFormError

FORMS = sorted(HOLONOMY_FORMS)


def test_table_holds_every_form_of_the_paper_and_the_smooth_loops() -> None:
    assert set(FORMS) == {"42", "43", "44", "45", "47", "48", "49", "50", "rectangle"}
    assert PAPER_FORMS == ("42", "43", "44", "45", "47", "48", "49", "50")
    assert SMOOTH_FORMS == ("rectangle",)
    assert not any(HOLONOMY_FORMS[n].smooth for n in PAPER_FORMS)


@pytest.mark.parametrize("name", ["rectangle"])
def test_smooth_loops_start_and_end_every_period_at_zero_input(name) -> None:
    form = HOLONOMY_FORMS[name]
    omega = 2 * math.pi / 0.7
    for sin_c, cos_c in form.coefficients(0.3, -0.2, omega, "upper"):
        assert cos_c == (0.0, 0.0)  # u(tau) = A sin(omega tau): 0 at tau = 0 and at T
        assert any(sin_c)


@pytest.mark.parametrize("name", FORMS)
@pytest.mark.parametrize("sign", SIGNS)
@pytest.mark.parametrize("xi20", [0.0, 0.7, -2.3])
@pytest.mark.parametrize("period", [1.0, 0.37])
def test_gain_matches_simulation(integrate, name, sign, xi20, period) -> None:
    form = HOLONOMY_FORMS[name]
    a, b, omega = 0.13, 0.21, 2 * math.pi / period
    pieces = [(period, sin_c, cos_c) for sin_c, cos_c in form.coefficients(a, b, omega, sign)]
    z = integrate([0.4, xi20, -0.2, 0, 0, 0], pieces, omega)
    # xi1, xi2 and every velocity come back; xi3 moves by gain*a*b, whatever xi20 and T.
    np.testing.assert_allclose(z[[0, 1, 3, 4, 5]], [0.4, xi20, 0, 0, 0], atol=1e-10)
    assert z[2] - (-0.2) == pytest.approx(form.gain * a * b, abs=1e-10)


@pytest.mark.parametrize("name", FORMS)
def test_pair_is_at_rest_between_its_two_periods(integrate, name) -> None:
    form = HOLONOMY_FORMS[name]
    omega = 2 * math.pi
    sin_c, cos_c = form.coefficients(0.3, 0.2, omega, "upper")[0]
    z = integrate([0, 0.5, 0, 0, 0, 0], [(1.0, sin_c, cos_c)], omega)
    np.testing.assert_allclose(z[3:], 0.0, atol=1e-10)


def test_paper_eq40_magnitude(integrate) -> None:
    """(40) with a = b = 0.1, T = 1: Delta xi3(2) = 3 pi a b = 9.42477796e-2 (paper: 9.4e-2)."""
    omega = 2 * math.pi
    pieces = [(1.0, s, c) for s, c in HOLONOMY_FORMS["42"].coefficients(0.1, 0.1, omega, "upper")]
    z = integrate([0] * 6, pieces, omega)
    assert z[2] == pytest.approx(9.42477796e-2, abs=1e-9)
    np.testing.assert_allclose(z[[0, 1, 3, 4, 5]], 0.0, atol=1e-12)


def test_paper_eq14_then_eq46_magnitude(integrate) -> None:
    """(14) then (46), i.e. form (47): (3/2) pi a b = 4.71238898e-2 for a = b = 0.1."""
    omega = 2 * math.pi
    pieces = [(1.0, (0.1 * omega**2, 0), (0, 0.1 * omega**2)), (1.0, (-0.1 * omega**2, 0), (0, 0))]
    z = integrate([0] * 6, pieces, omega)
    assert z[2] == pytest.approx(4.71238898e-2, abs=1e-9)
    assert HOLONOMY_FORMS["47"].coefficients(0.1, 0.1, omega, "upper") == tuple(
        (p[1], p[2]) for p in pieces
    )


def test_positive_and_negative_forms_as_the_paper_says() -> None:
    positive = {n for n in PAPER_FORMS if HOLONOMY_FORMS[n].gain > 0}
    assert positive == {"42", "43", "47", "48"}


def test_section4_gain_implied_by_ab_two_over_nine_pi() -> None:
    assert HOLONOMY_FORMS["48"].gain * 2 / (9 * math.pi) == pytest.approx(1.0, abs=1e-15)


def test_unknown_form_and_sign_are_named() -> None:
    with pytest.raises(UnknownFormError, match="form must be one of") as exc:
        holonomy_form("46")
    assert exc.value.argument == "form"
    with pytest.raises(UnknownFormError, match="sign") as exc2:
        check_sign("up")
    assert exc2.value.argument == "sign"
