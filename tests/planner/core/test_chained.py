"""The closed-form response against numerical integration, for arbitrary segments."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.core.chained import dynamics, propagate, propagate_period, response

coef = st.floats(-5, 5, allow_nan=False)
state = st.lists(st.floats(-3, 3, allow_nan=False), min_size=6, max_size=6)


@settings(max_examples=40, deadline=None)
@given(z0=state, a=st.tuples(coef, coef), b=st.tuples(coef, coef), omega=st.floats(0.5, 20))
def test_propagate_matches_integration_with_moving_start(integrate, z0, a, b, omega) -> None:
    period = 2 * np.pi / omega
    tau = np.array([0.0, 0.3 * period, period])
    n = tau.size
    xi, xi_dot, u = propagate(
        np.tile(z0[:3], (n, 1)),
        np.tile(z0[3:], (n, 1)),
        np.tile(a, (n, 1)),
        np.tile(b, (n, 1)),
        omega,
        tau,
    )
    for k in range(n):
        z = integrate(z0, [(tau[k], a, b)], omega) if tau[k] > 0 else np.array(z0)
        scale = 1 + np.max(np.abs(z))
        np.testing.assert_allclose(np.concatenate([xi[k], xi_dot[k]]), z, atol=1e-10 * scale)
    np.testing.assert_allclose(u[:, 0], a[0] * np.sin(omega * tau) + b[0] * np.cos(omega * tau))
    full = propagate_period(
        np.array([z0[:3]]), np.array([z0[3:]]), np.array([a]), np.array([b]), omega
    )
    np.testing.assert_allclose(
        np.concatenate([full[0][0], full[1][0]]),
        np.concatenate([xi[-1], xi_dot[-1]]),
        atol=1e-12 * scale,
    )


def test_dynamics_is_the_chained_form() -> None:
    z = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(dynamics(z, np.array([0.5, -1.0])), [4, 5, 6, 0.5, -1.0, 1.0])


@settings(max_examples=40, deadline=None)
@given(z0=state, a=st.tuples(coef, coef), b=st.tuples(coef, coef), omega=st.floats(0.5, 20))
def test_response_on_floats_is_propagate_on_arrays(z0, a, b, omega) -> None:
    """The one kernel serves single samples as Python floats (planner.arm.pointwise)."""
    tau = np.array([0.0, 0.37, 2.9])
    xi, xi_dot, u = propagate(
        np.tile(z0[:3], (3, 1)),
        np.tile(z0[3:], (3, 1)),
        np.tile(a, (3, 1)),
        np.tile(b, (3, 1)),
        omega,
        tau,
    )
    for k, t in enumerate(tau.tolist()):
        terms = response(tuple(z0), (*a, *b), omega, t, math.sin(omega * t), math.cos(omega * t))
        assert all(isinstance(v, float) for v in terms)
        expected = np.concatenate([xi[k], xi_dot[k], u[k]])
        np.testing.assert_allclose(
            terms, expected, rtol=0, atol=1e-13 * (1 + np.max(np.abs(expected)))
        )
