"""Gravity in the plane and friction at the joints: the dynamics and their linearisation
against Pinocchio (gravity in Pinocchio's model, friction added by hand to its ABA as
``tau - D q' - F(q')``), the closed-loop kernels, and the model's argument checks."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.arm.dynamics import (
    bias_forces,
    forward_dynamics,
    inverse_dynamics,
    joint_loads,
    mass_matrix,
)
from planner.arm.linearization import dynamics_jacobians
from planner.arm.manipulator import (
    DEFAULT_LINK,
    PAPER_LINK3,
    PARAMETER_COUNT,
    STICTION_RATE,
    Arm,
    Link,
    has_load,
)
from planner.errors import InvalidInputError
from planner.options.feedback.simulation import _rhs, _rhs_numpy, arm_parameters
from tests.planner.arm.test_manipulator import pinocchio_model

DAMPING = (0.02, 0.015, 0.01)
FRICTION = (0.03, 0.02, 0.005)
GRAVITY = (0.4, -0.7)


def loaded_arm(
    damping: tuple[float, ...] = DAMPING,
    friction: tuple[float, ...] = FRICTION,
    gravity: tuple[float, float] = GRAVITY,
) -> Arm:
    links = tuple(
        dataclasses.replace(link, damping=b, friction=f)
        for link, b, f in zip(
            (DEFAULT_LINK, DEFAULT_LINK, PAPER_LINK3), damping, friction, strict=True
        )
    )
    return Arm(links=links, gravity=gravity)  # type: ignore[arg-type]


ARM = loaded_arm()
angles = st.floats(-math.pi, math.pi)
rates = st.floats(-3.0, 3.0)
slow = st.floats(-0.05, 0.05)  # inside the smooth Coulomb model's transition
torques = st.floats(-20.0, 20.0)
states = st.tuples(*(angles,) * 3, rates, slow, rates, torques, torques).map(np.array)


def friction_torques(arm: Arm, q_dot: Any) -> Any:
    damping = np.array([link.damping for link in arm.links])
    friction = np.array([link.friction for link in arm.links])
    return damping * q_dot + friction * np.tanh(q_dot / STICTION_RATE)


def pinocchio_loaded(arm: Arm) -> tuple[Any, Any]:
    model, _ = pinocchio_model(arm)
    model.gravity.linear = np.array([arm.gravity[0], arm.gravity[1], 0.0])
    return model, model.createData()


@settings(max_examples=60, deadline=None)
@given(state=states)
def test_dynamics_match_pinocchio_with_gravity_and_friction(state: Any) -> None:
    pin = pytest.importorskip("pinocchio")
    q, q_dot, tau = state[:3], state[3:6], np.append(state[6:], 0.0)
    model, data = pinocchio_loaded(ARM)
    expected = pin.aba(model, data, q, q_dot, tau - friction_torques(ARM, q_dot))
    np.testing.assert_allclose(forward_dynamics(ARM, q, q_dot, tau), expected, atol=1e-12)
    q_ddot = np.asarray(expected)
    rnea = pin.rnea(model, data, q, q_dot, q_ddot) + friction_torques(ARM, q_dot)
    np.testing.assert_allclose(inverse_dynamics(ARM, q, q_dot, q_ddot), rnea, atol=1e-12)
    gravity = pin.computeGeneralizedGravity(model, data, q)
    np.testing.assert_allclose(
        joint_loads(ARM, q, q_dot), gravity + friction_torques(ARM, q_dot), atol=1e-12
    )


@settings(max_examples=60, deadline=None)
@given(state=states)
def test_linearisation_matches_pinocchio_aba_derivatives_with_loads(state: Any) -> None:
    pin = pytest.importorskip("pinocchio")
    q, q_dot, tau = state[:3], state[3:6], state[6:]
    model, data = pinocchio_loaded(ARM)
    pin.computeABADerivatives(
        model, data, q, q_dot, np.append(tau, 0.0) - friction_torques(ARM, q_dot)
    )
    minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    damping = np.array([link.damping for link in ARM.links])
    friction = np.array([link.friction for link in ARM.links])
    slope = damping + friction / STICTION_RATE / np.cosh(q_dot / STICTION_RATE) ** 2
    a, b = dynamics_jacobians(ARM, q, q_dot, tau)
    np.testing.assert_allclose(a[3:, :3], data.ddq_dq, rtol=0, atol=1e-8)
    np.testing.assert_allclose(a[3:, 3:], data.ddq_dv - minv * slope, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b[3:], minv[:, :2], rtol=0, atol=1e-8)


def test_zero_loads_add_nothing_bit_for_bit() -> None:
    zero = loaded_arm((0.0,) * 3, (0.0,) * 3, (0.0, 0.0))
    assert not has_load(zero.constants) and has_load(ARM.constants)
    assert zero.constants == Arm().constants
    rng = np.random.default_rng(3)
    q, q_dot, tau = rng.normal(size=(3, 50, 3))
    # the frictionless formula written out: M q'' = tau - c
    inertia = mass_matrix(zero, q)
    expected = np.linalg.solve(inertia, (tau - bias_forces(zero, q, q_dot))[..., None])[..., 0]
    np.testing.assert_allclose(forward_dynamics(zero, q, q_dot, tau), expected, atol=1e-12)
    a0, b0 = dynamics_jacobians(Arm(), q, q_dot, tau[:, :2])
    a1, b1 = dynamics_jacobians(zero, q, q_dot, tau[:, :2])
    assert np.array_equal(a0, a1) and np.array_equal(b0, b1)
    assert np.all(a0[:, 3:, 0] == 0.0)  # without gravity q1 enters nothing
    assert np.any(dynamics_jacobians(ARM, q, q_dot, tau[:, :2])[0][:, 3:, 0] != 0.0)


def test_closed_loop_kernels_carry_the_loads() -> None:
    rng = np.random.default_rng(5)
    params = np.array([arm_parameters(ARM)])
    assert params.shape == (1, PARAMETER_COUNT) == (1, 22)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-1, 1, 3)])
        u = rng.uniform(-5, 5, 2)
        expected = forward_dynamics(ARM, x[:3], x[3:], np.append(u, 0.0))
        out = np.empty(6)
        _rhs(0, params[0], x, float(u[0]), float(u[1]), out)
        np.testing.assert_allclose(out[3:], expected, rtol=1e-13, atol=1e-13)
        numpy_out = _rhs_numpy(0, params, x[None], u[None])[0]
        np.testing.assert_allclose(numpy_out[3:], expected, rtol=1e-13, atol=1e-13)


def test_gravity_holds_a_hanging_arm_still() -> None:
    # links along gravity: no gravity torque; turned a quarter: link 3 feels m3 d3 |g|
    g = 9.81 * math.sin(math.radians(5.0))
    arm = loaded_arm((0.0,) * 3, (0.0,) * 3, (0.0, -g))
    hanging = np.array([-math.pi / 2, 0.0, 0.0])
    np.testing.assert_allclose(joint_loads(arm, hanging, np.zeros(3)), 0.0, atol=1e-15)
    level = joint_loads(arm, np.zeros(3), np.zeros(3))
    link3 = PAPER_LINK3
    assert level[2] == pytest.approx(link3.mass * link3.com * g, rel=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"damping": -0.1}, "damping"),
        ({"friction": -1e-3}, "friction"),
        ({"damping": math.nan}, "damping"),
        ({"friction": math.inf}, "friction"),
        ({"damping": "0.1"}, "damping"),
    ],
)
def test_bad_friction_is_refused(kwargs: dict[str, Any], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        Link(length=1.0, mass=1.0, com=0.5, inertia=0.1, **kwargs)
    assert info.value.argument == argument


@pytest.mark.parametrize("gravity", [(math.nan, 0.0), (0.0,), (0.0, math.inf), ("a", 0.0)])
def test_bad_gravity_is_refused(gravity: Any) -> None:
    with pytest.raises(InvalidInputError) as info:
        Arm(gravity=gravity)
    assert info.value.argument == "gravity"
