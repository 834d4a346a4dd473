"""The analytic linearisation of the arm's dynamics against finite differences and
Pinocchio's analytical ABA derivatives."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import Arm, ArmProblem, Holonomy, TaskPose, solve
from planner.arm.dynamics import forward_dynamics
from planner.arm.linearization import dynamics_jacobians
from planner.arm.manipulator import DEFAULT_LINK, PAPER_LINK3, Link
from planner.errors import InvalidInputError
from tests.planner.arm.test_manipulator import pinocchio_model

PERTURBED_ARM = Arm(
    links=(
        Link(length=1.1, mass=1.3, com=0.45, inertia=0.1),
        Link(length=0.8, mass=0.7, com=0.42, inertia=0.05),
        Link(length=0.6, mass=0.606, com=0.301, inertia=4.6e-3),
    ),
    base=(0.1, 0.5),
)
ARMS = [Arm(), PERTURBED_ARM]
ARM_IDS = ["paper", "perturbed"]
PINOCCHIO_TOL = 1e-8

angles = st.floats(-np.pi, np.pi)
rates = st.floats(-5.0, 5.0)
torques = st.floats(-30.0, 30.0)
states = st.tuples(*(angles,) * 3, *(rates,) * 3, torques, torques).map(np.array)


def section4_plan() -> Any:
    return solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            arm=Arm(),
            duration=3.0,
            holonomy=Holonomy(form="48", sign="upper"),
        )
    ).arm_plan


def pinocchio_jacobians(arm: Arm, q: Any, q_dot: Any, tau: Any) -> tuple[Any, Any, Any]:
    pin = pytest.importorskip("pinocchio")
    model, data = pinocchio_model(arm)
    pin.computeABADerivatives(model, data, q, q_dot, np.append(tau, 0.0))
    minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    return np.asarray(data.ddq_dq), np.asarray(data.ddq_dv), minv


def finite_difference(arm: Arm, x: Any, tau: Any, step: float = 1e-5) -> tuple[Any, Any]:
    def f(state: Any, torque: Any) -> Any:
        acc = forward_dynamics(arm, state[:3], state[3:], np.append(torque, 0.0))
        return np.concatenate([state[3:], acc])

    a = np.stack(
        [(f(x + step * e, tau) - f(x - step * e, tau)) / (2 * step) for e in np.eye(6)], axis=1
    )
    b = np.stack(
        [(f(x, tau + step * e) - f(x, tau - step * e)) / (2 * step) for e in np.eye(2)], axis=1
    )
    return a, b


@pytest.mark.parametrize("arm", ARMS, ids=ARM_IDS)
@settings(max_examples=60, deadline=None)
@given(state=states)
def test_matches_pinocchio_aba_derivatives(arm: Arm, state: Any) -> None:
    q, q_dot, tau = state[:3], state[3:6], state[6:]
    a, b = dynamics_jacobians(arm, q, q_dot, tau)
    ddq_dq, ddq_dv, minv = pinocchio_jacobians(arm, q, q_dot, tau)
    np.testing.assert_allclose(a[3:, :3], ddq_dq, rtol=0, atol=PINOCCHIO_TOL)
    np.testing.assert_allclose(a[3:, 3:], ddq_dv, rtol=0, atol=PINOCCHIO_TOL)
    np.testing.assert_allclose(b[3:], minv[:, :2], rtol=0, atol=PINOCCHIO_TOL)
    np.testing.assert_array_equal(a[:3], np.hstack([np.zeros((3, 3)), np.eye(3)]))
    np.testing.assert_array_equal(b[:3], 0.0)


@pytest.mark.parametrize("arm", ARMS, ids=ARM_IDS)
@settings(max_examples=40, deadline=None)
@given(state=states)
def test_matches_central_finite_differences(arm: Arm, state: Any) -> None:
    q, q_dot, tau = state[:3], state[3:6], state[6:]
    a, b = dynamics_jacobians(arm, q, q_dot, tau)
    a_fd, b_fd = finite_difference(arm, state[:6], tau)
    scale = 1.0 + np.max(np.abs(a))
    np.testing.assert_allclose(a, a_fd, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(b, b_fd, rtol=0, atol=1e-6 * (1.0 + np.max(np.abs(b))))


@pytest.mark.parametrize("arm", ARMS, ids=ARM_IDS)
def test_along_the_section4_plan(arm: Arm) -> None:
    """On the plan's states and torques (the linearisation the feedback uses), vectorised;
    for the perturbed arm the same states with its own dynamics."""
    traj = section4_plan().evaluate(np.linspace(0.0, 3.0, 41))
    tau = traj.tau[:, :2]
    a, b = dynamics_jacobians(arm, traj.q, traj.q_dot, tau)
    assert a.shape == (41, 6, 6) and b.shape == (41, 6, 2)
    for k in range(41):
        ddq_dq, ddq_dv, minv = pinocchio_jacobians(arm, traj.q[k], traj.q_dot[k], tau[k])
        np.testing.assert_allclose(a[k, 3:, :3], ddq_dq, rtol=0, atol=PINOCCHIO_TOL)
        np.testing.assert_allclose(a[k, 3:, 3:], ddq_dv, rtol=0, atol=PINOCCHIO_TOL)
        np.testing.assert_allclose(b[k, 3:], minv[:, :2], rtol=0, atol=PINOCCHIO_TOL)
        single = dynamics_jacobians(arm, traj.q[k], traj.q_dot[k], tau[k])
        np.testing.assert_allclose(single[0], a[k], rtol=1e-14, atol=1e-14)


def test_default_links_are_the_paper_arm() -> None:
    assert Arm().links == (DEFAULT_LINK, DEFAULT_LINK, PAPER_LINK3)


@pytest.mark.parametrize(
    ("q", "q_dot", "tau", "argument"),
    [
        (np.zeros(3), np.zeros(3), np.zeros(3), "tau"),
        (np.zeros(3), np.zeros((2, 3)), np.zeros(2), "q_dot"),
        (np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((3, 2)), "tau"),
        (np.full(3, np.nan), np.zeros(3), np.zeros(2), "q"),
    ],
)
def test_bad_input(q: Any, q_dot: Any, tau: Any, argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        dynamics_jacobians(Arm(), q, q_dot, tau)
    assert info.value.argument == argument
