"""Tests of the transforms (68) and (69) between the arm's task space and the chained form."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from planner.arm.manipulator import Arm
from planner.arm.transform import (
    alpha_from_u,
    chained_from_task,
    task_acceleration,
    task_acceleration_terms,
    task_from_chained,
    task_state_terms,
    u_from_alpha,
)
from planner.errors import InvalidInputError, SingularOrientationError

Vector = NDArray[np.float64]

K = Arm().percussion
TOL = 1e-12
FD_STEP = 1e-3

# Orientations kept 0.05 rad inside the singular +-pi/2: there sec(theta) <= 20.
thetas = st.floats(-math.pi / 2 + 0.05, math.pi / 2 - 0.05)
reals = st.floats(-3.0, 3.0)
task_poses = st.tuples(reals, reals, thetas).map(np.array)
vectors3 = st.tuples(reals, reals, reals).map(np.array)
vectors2 = st.tuples(reals, reals).map(np.array)
chained_states = st.tuples(reals, st.floats(-20.0, 20.0), reals).map(np.array)


def derivative(f: Callable[[float], Vector], h: float = FD_STEP) -> Vector:
    """Fourth-order central difference of ``f`` at 0."""
    return (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)


def test_paper_start_and_goal() -> None:
    # Section 4: chi0 = (0, 0, 0) and chi* = (1 m, 1 m, 0) with K = 0.325 m (the paper
    # rounds to -0.33 and 0.67).
    xi, xi_dot = chained_from_task(
        [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]], np.zeros((2, 3)), percussion=K
    )
    np.testing.assert_allclose(xi, [[-0.325, 0.0, 0.0], [0.675, 0.0, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(xi_dot, np.zeros((2, 3)))


@given(chi=task_poses, chi_dot=vectors3)
def test_task_chained_task_round_trip(chi: Vector, chi_dot: Vector) -> None:
    xi, xi_dot = chained_from_task(chi, chi_dot, percussion=K)
    back, back_dot = task_from_chained(xi, xi_dot, percussion=K)
    np.testing.assert_allclose(back, chi, rtol=0, atol=TOL)
    np.testing.assert_allclose(back_dot, chi_dot, rtol=0, atol=TOL)


@given(xi=chained_states, xi_dot=vectors3)
def test_chained_task_chained_round_trip(xi: Vector, xi_dot: Vector) -> None:
    chi, chi_dot = task_from_chained(xi, xi_dot, percussion=K)
    assert abs(chi[2]) < math.pi / 2
    back, back_dot = chained_from_task(chi, chi_dot, percussion=K)
    np.testing.assert_allclose(back, xi, rtol=1e-13, atol=TOL)
    np.testing.assert_allclose(back_dot, xi_dot, rtol=1e-12, atol=TOL)


@given(chi=task_poses, chi_dot=vectors3, chi_ddot=vectors3)
def test_xi_dot_is_derivative_of_xi(chi: Vector, chi_dot: Vector, chi_ddot: Vector) -> None:
    # Keep the path's orientation away from pi/2 over the stencil.
    chi = chi.copy()
    chi[2] = np.clip(chi[2], -1.2, 1.2)

    def xi_at(t: float) -> Vector:
        pose = chi + chi_dot * t + 0.5 * chi_ddot * t * t
        return chained_from_task(pose, np.zeros(3), percussion=K)[0]

    _, xi_dot = chained_from_task(chi, chi_dot, percussion=K)
    np.testing.assert_allclose(xi_dot, derivative(xi_at, h=1e-4), rtol=1e-8, atol=1e-8)


@given(xi=chained_states, xi_dot=vectors3, u=vectors2)
def test_task_acceleration_satisfies_67_with_69(xi: Vector, xi_dot: Vector, u: Vector) -> None:
    chi, chi_dot = task_from_chained(xi, xi_dot, percussion=K)
    theta, theta_dot = chi[2], chi_dot[2]
    chi_ddot = task_acceleration(xi, xi_dot, u)
    alpha = alpha_from_u(u, theta, theta_dot)
    expected = [math.cos(theta) * alpha[0], math.sin(theta) * alpha[0], alpha[1]]
    np.testing.assert_allclose(chi_ddot, expected, rtol=1e-12, atol=TOL)


@given(xi=chained_states, xi_dot=vectors3, u=vectors2)
def test_task_acceleration_gives_back_the_chained_form(
    xi: Vector, xi_dot: Vector, u: Vector
) -> None:
    # Differentiate (68) twice: xi1'' = x'', xi2'' = sec^2 theta (theta'' + 2 tan theta
    # theta'^2), xi3'' = y''; (1) demands (u1, u2, xi2 u1).
    chi, chi_dot = task_from_chained(xi, xi_dot, percussion=K)
    x_ddot, y_ddot, theta_ddot = task_acceleration(xi, xi_dot, u)
    sec2 = 1.0 / math.cos(chi[2]) ** 2
    xi2_ddot = sec2 * (theta_ddot + 2.0 * math.tan(chi[2]) * chi_dot[2] ** 2)
    np.testing.assert_allclose(
        [x_ddot, xi2_ddot, y_ddot], [u[0], u[1], xi[1] * u[0]], rtol=1e-10, atol=1e-10
    )


@given(alpha=vectors2, theta=thetas, theta_dot=reals)
def test_input_transform_round_trips(alpha: Vector, theta: float, theta_dot: float) -> None:
    u = u_from_alpha(alpha, theta, theta_dot)
    np.testing.assert_allclose(alpha_from_u(u, theta, theta_dot), alpha, rtol=1e-12, atol=TOL)


def test_alpha_from_u_is_69() -> None:
    theta, theta_dot = 0.6, -1.3
    alpha = alpha_from_u([0.7, -0.4], theta, theta_dot)
    np.testing.assert_allclose(
        alpha,
        [0.7 / math.cos(theta), -0.4 * math.cos(theta) ** 2 - 2 * theta_dot**2 * math.tan(theta)],
        rtol=1e-15,
    )


def test_transforms_are_vectorised() -> None:
    rng = np.random.default_rng(3)
    xi = rng.uniform(-2, 2, (5, 3))
    xi_dot = rng.uniform(-2, 2, (5, 3))
    u = rng.uniform(-2, 2, (5, 2))
    chi, chi_dot = task_from_chained(xi, xi_dot, percussion=K)
    assert chi.shape == chi_dot.shape == (5, 3)
    np.testing.assert_array_equal(chi[3], task_from_chained(xi[3], xi_dot[3], percussion=K)[0])
    chi_ddot = task_acceleration(xi, xi_dot, u)
    np.testing.assert_array_equal(chi_ddot[3], task_acceleration(xi[3], xi_dot[3], u[3]))
    alpha = alpha_from_u(u, chi[:, 2], chi_dot[:, 2])
    assert alpha.shape == (5, 2)
    np.testing.assert_array_equal(alpha[3], alpha_from_u(u[3], chi[3, 2], chi_dot[3, 2]))
    np.testing.assert_allclose(u_from_alpha(alpha, chi[:, 2], chi_dot[:, 2]), u, atol=1e-12)


def test_huge_xi2_does_not_overflow() -> None:
    chi, chi_dot = task_from_chained([0.0, 1e200, 0.0], [0.0, 1.0, 0.0], percussion=K)
    assert chi[2] == pytest.approx(math.pi / 2)
    assert chi_dot[2] == 0.0


@settings(max_examples=20, deadline=None)
@given(
    a=st.floats(-0.3, 0.3),
    b=st.floats(-0.3, 0.3),
    c=st.floats(-0.3, 0.3),
    xi0=st.tuples(reals, st.floats(-1.0, 1.0), reals),
)
def test_67_under_69_tracks_the_chained_form(
    a: float, b: float, c: float, xi0: tuple[float, float, float]
) -> None:
    """Integrate (1) and (67) with alpha from (69) side by side: (68) maps one onto the other."""
    omega = 2 * math.pi
    duration = 2.0

    def u_of(t: float) -> Vector:
        return np.array(
            [
                a * omega**2 * math.sin(omega * t),
                b * omega**2 * math.cos(omega * t) + c * omega**2 * math.sin(2 * omega * t),
            ]
        )

    def chained(t: float, z: Vector) -> Vector:
        u = u_of(t)
        return np.array([z[3], z[4], z[5], u[0], u[1], z[1] * u[0]])

    def task(t: float, s: Vector) -> Vector:
        alpha = alpha_from_u(u_of(t), s[2], s[5])
        return np.array(
            [s[3], s[4], s[5], math.cos(s[2]) * alpha[0], math.sin(s[2]) * alpha[0], alpha[1]]
        )

    z0 = np.concatenate([xi0, np.zeros(3)])
    chi0, chi_dot0 = task_from_chained(z0[:3], z0[3:], percussion=K)
    times = np.linspace(0.0, duration, 9)
    # max_step: with u(0) near zero the first trial step would be huge, and the trial
    # stages of (67) would then leave |theta| < pi/2 before the step is rejected.
    options = {"method": "DOP853", "rtol": 1e-12, "atol": 1e-12, "t_eval": times, "max_step": 0.05}
    z = solve_ivp(chained, (0.0, duration), z0, **options)
    s = solve_ivp(task, (0.0, duration), np.concatenate([chi0, chi_dot0]), **options)
    assert z.success
    assert s.success
    chi, chi_dot = task_from_chained(z.y[:3].T, z.y[3:].T, percussion=K)
    np.testing.assert_allclose(s.y[:3].T, chi, rtol=0, atol=1e-8)
    np.testing.assert_allclose(s.y[3:].T, chi_dot, rtol=0, atol=1e-8)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, 2.0, -3.0, 0.5 * math.pi + 1e-12])
def test_singular_orientation_raises(theta: float) -> None:
    with pytest.raises(SingularOrientationError, match="pi/2") as info:
        chained_from_task([0.0, 0.0, theta], np.zeros(3), percussion=K)
    assert info.value.argument == "chi"
    for transform in (alpha_from_u, u_from_alpha):
        with pytest.raises(SingularOrientationError, match=f"theta = {theta!r} rad") as info:
            transform([[1.0, 1.0], [1.0, 1.0]], [0.0, theta], [0.0, 0.0])
        assert info.value.argument == "theta"


def test_orientation_just_inside_pi_over_2_is_accepted() -> None:
    theta = math.nextafter(math.pi / 2, 0.0)
    xi, _ = chained_from_task([0.0, 0.0, theta], np.zeros(3), percussion=K)
    assert np.isfinite(xi).all()
    assert xi[1] > 1e15


@pytest.mark.parametrize(
    ("call", "argument"),
    [
        (lambda: chained_from_task([0.0, 0.0], [0.0, 0.0], percussion=K), "chi"),
        (lambda: chained_from_task(np.zeros(3), np.zeros((1, 3)), percussion=K), "chi_dot"),
        (lambda: chained_from_task(np.zeros(3), np.zeros(3), percussion=0.0), "percussion"),
        (lambda: chained_from_task(np.zeros(3), np.zeros(3), percussion=math.nan), "percussion"),
        (lambda: task_from_chained([0.0, math.inf, 0.0], np.zeros(3), percussion=K), "xi"),
        (lambda: task_acceleration(np.zeros(3), np.zeros(3), np.zeros(3)), "u"),
        (lambda: task_acceleration(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2)), "u"),
        (lambda: alpha_from_u([1.0, 2.0], [0.1, 0.2], 0.0), "theta"),
        (lambda: alpha_from_u([1.0, 2.0], 0.1, math.nan), "theta_dot"),
        (lambda: u_from_alpha([[1.0, 2.0, 3.0]], [0.1], [0.0]), "alpha"),
    ],
)
def test_malformed_input_raises_naming_argument(call: Callable[[], object], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        call()
    assert info.value.argument == argument


@settings(max_examples=50, deadline=None)
@given(
    xi=st.tuples(*[st.floats(-5, 5)] * 3),
    xi_dot=st.tuples(*[st.floats(-5, 5)] * 3),
    u=st.tuples(*[st.floats(-5, 5)] * 2),
)
def test_kernels_on_floats_match_the_vectorised_functions(xi, xi_dot, u) -> None:
    """task_state_terms / task_acceleration_terms with xp = math, as pointwise runs them."""
    chi, chi_dot = task_from_chained(xi, xi_dot, percussion=K)
    chi_ddot = task_acceleration(xi, xi_dot, u)
    terms = task_state_terms(math, K, xi, xi_dot)
    accel = task_acceleration_terms(math, xi[1], xi_dot[1], *u)
    assert all(isinstance(v, float) for v in (*terms, *accel))
    np.testing.assert_allclose(terms, np.concatenate([chi, chi_dot]), rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(accel, chi_ddot, rtol=1e-14, atol=1e-14)
