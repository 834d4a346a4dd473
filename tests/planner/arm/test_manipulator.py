"""Tests of the passive-third-joint arm: kinematics, Jacobians and Appendix A dynamics.

The dynamics are checked against two sources that share no code with
``planner.arm.manipulator``: Pinocchio's CRBA/RNEA on a planar 3R model and a sympy Lagrange
derivation from the links' geometry.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import sympy as sp  # type: ignore[import-untyped]
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from planner.arm.dynamics import (
    bias_forces,
    forward_dynamics,
    forward_dynamics_terms,
    inverse_dynamics,
    inverse_dynamics_terms,
    mass_bias_terms,
    mass_matrix,
)
from planner.arm.kinematics import (
    elbow_terms,
    jacobian,
    jacobian_dot,
    jacobian_dot_terms,
    jacobian_terms,
    joint_acceleration_terms,
    joint_accelerations,
    joint_angles,
    joint_rate_terms,
    joint_velocities,
    singularity_margin,
    task_pose,
    unreachable,
    wrist_terms,
)
from planner.arm.manipulator import (
    DEFAULT_BASE,
    DEFAULT_LINK,
    PAPER_LINK3,
    Arm,
    Elbow,
    Link,
    angle_terms,
)
from planner.errors import ArmSingularityError, InvalidInputError, UnreachablePoseError

Vector = NDArray[np.float64]

PAPER_ARM = Arm()
# Unequal links (so the workspace has a hole), a base off the origin and a link 3 whose
# centre of mass is not at its middle: catches formulas that only work for l1 = l2.
UNEQUAL_ARM = Arm(
    links=(
        Link(length=1.2, mass=1.5, com=0.7, inertia=0.21),
        Link(length=0.7, mass=0.8, com=0.25, inertia=0.035),
        Link(length=0.5, mass=0.4, com=0.2, inertia=0.01),
    ),
    base=(-0.3, 0.1),
)
ARMS = [PAPER_ARM, UNEQUAL_ARM]
ARM_IDS = ["paper", "unequal"]

ROUND_TRIP_TOL = 1e-12
DYNAMICS_TOL = 1e-12
FD_STEP = 1e-3
# A fourth-order central difference with step 1e-3 is accurate to about 1e-12 for these
# trigonometric functions; roundoff adds about 1e-13.
FD_TOL = 1e-9

angles = st.floats(-math.pi, math.pi)
rates = st.floats(-4.0, 4.0)
joint_vectors = st.tuples(angles, angles, angles).map(np.array)
rate_vectors = st.tuples(rates, rates, rates).map(np.array)


@pytest.fixture(params=ARMS, ids=ARM_IDS)
def arm(request: pytest.FixtureRequest) -> Arm:
    arm: Arm = request.param
    return arm


def derivative(f: Callable[[float], Vector], h: float = FD_STEP) -> Vector:
    """Fourth-order central difference of ``f`` at 0."""
    return (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)


def second_derivative(f: Callable[[float], Vector], h: float = FD_STEP) -> Vector:
    """Fourth-order central second difference of ``f`` at 0."""
    return (-f(2 * h) + 16 * f(h) - 30 * f(0.0) + 16 * f(-h) - f(-2 * h)) / (12 * h * h)


def wrapped(angle: Vector) -> Vector:
    """Angle difference brought into [-pi, pi)."""
    return np.asarray(np.remainder(angle + math.pi, 2 * math.pi) - math.pi)


# --- parameters -----------------------------------------------------------------------


def test_percussion_is_0325_for_paper_link3() -> None:
    # (I3 + m3 d3^2) / (m3 d3) = (4.5e-3 + 0.6 * 0.09) / 0.18 = 0.325 m; the paper
    # prints the rounded 0.33.
    assert PAPER_ARM.percussion == pytest.approx(0.325, rel=0, abs=1e-15)


def test_defaults_are_paper_link3_and_uniform_rods() -> None:
    assert PAPER_ARM.links == (DEFAULT_LINK, DEFAULT_LINK, PAPER_LINK3)
    assert Link(length=0.6, mass=0.6, com=0.3, inertia=4.5e-3) == PAPER_LINK3
    assert DEFAULT_LINK.inertia == pytest.approx(DEFAULT_LINK.mass * DEFAULT_LINK.length**2 / 12)
    assert DEFAULT_LINK.com == DEFAULT_LINK.length / 2
    assert PAPER_ARM.base == DEFAULT_BASE == (0.2, 0.6)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("length", 0.0, "length must be positive"),
        ("length", -1.0, "length must be positive"),
        ("mass", 0.0, "mass must be positive"),
        ("com", 0.0, "com must be positive"),
        ("inertia", -1e-6, "inertia must be non-negative"),
        ("mass", math.nan, "mass must be finite"),
        ("inertia", math.inf, "inertia must be finite"),
        ("length", "1.0", "length must be a real number"),
        ("com", True, "com must be a real number"),
    ],
)
def test_link_rejects_bad_field(field: str, value: Any, match: str) -> None:
    fields: dict[str, Any] = {"length": 1.0, "mass": 1.0, "com": 0.5, "inertia": 0.1}
    fields[field] = value
    with pytest.raises(InvalidInputError, match=match) as info:
        Link(**fields)
    assert info.value.argument == field


def test_link_accepts_zero_inertia_and_coerces_to_float() -> None:
    link = Link(length=1, mass=2, com=np.float64(0.5), inertia=0)
    assert link.inertia == 0.0
    assert all(type(v) is float for v in (link.length, link.mass, link.com, link.inertia))


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"links": (DEFAULT_LINK, PAPER_LINK3)}, "links"),
        ({"links": (DEFAULT_LINK, DEFAULT_LINK, "rod")}, "links"),
        ({"base": (0.0,)}, "base"),
        ({"base": (0.0, math.nan)}, "base"),
    ],
)
def test_arm_rejects_bad_fields(kwargs: dict[str, Any], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        Arm(**kwargs)
    assert info.value.argument == argument


# --- forward and inverse kinematics ----------------------------------------------------


def test_task_pose_of_stretched_arm() -> None:
    bx, by = PAPER_ARM.base
    np.testing.assert_allclose(
        task_pose(PAPER_ARM, [0.0, 0.0, 0.0]), [bx + 2.0 + 0.325, by, 0.0], rtol=0, atol=1e-15
    )
    # Link 1 up, link 2 back along -X, link 3 up again.
    np.testing.assert_allclose(
        task_pose(PAPER_ARM, [math.pi / 2, math.pi / 2, -math.pi / 2]),
        [bx - 1.0, by + 1.0 + 0.325, math.pi / 2],
        rtol=0,
        atol=1e-15,
    )


def test_theta_is_not_wrapped() -> None:
    chi = task_pose(PAPER_ARM, [3.0, 2.0, 1.5])
    assert chi[2] == 6.5


def test_kinematics_are_vectorised(arm: Arm) -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, (7, 3))
    q_dot = rng.uniform(-3, 3, (7, 3))
    chi = task_pose(arm, q)
    assert chi.shape == (7, 3)
    np.testing.assert_array_equal(chi[4], task_pose(arm, q[4]))
    np.testing.assert_array_equal(jacobian(arm, q)[4], jacobian(arm, q[4]))
    np.testing.assert_array_equal(jacobian_dot(arm, q, q_dot)[4], jacobian_dot(arm, q[4], q_dot[4]))
    for elbow in ("up", "down"):
        batch = joint_angles(arm, chi, elbow=elbow)
        assert batch.shape == (7, 3)
        np.testing.assert_array_equal(batch[4], joint_angles(arm, chi[4], elbow=elbow))
    assert singularity_margin(arm, q).shape == (7,)
    assert singularity_margin(arm, q[0]).shape == ()


@st.composite
def reachable_poses(draw: st.DrawFn, arm: Arm) -> Vector:
    """Task poses whose joint 3 lies strictly inside the arm's annulus."""
    l1, l2 = arm.links[0].length, arm.links[1].length
    inner, outer = abs(l1 - l2), l1 + l2
    fraction = draw(st.floats(0.01, 0.99))
    radius = inner + fraction * (outer - inner)
    phi = draw(angles)
    theta = draw(st.floats(-2 * math.pi, 2 * math.pi))
    k = arm.percussion
    return np.array(
        [
            arm.base[0] + radius * math.cos(phi) + k * math.cos(theta),
            arm.base[1] + radius * math.sin(phi) + k * math.sin(theta),
            theta,
        ]
    )


@pytest.mark.parametrize("elbow", ["up", "down"])
@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(data=st.data())
def test_task_pose_of_joint_angles_round_trips(
    arm_choice: Arm, elbow: Elbow, data: st.DataObject
) -> None:
    chi = data.draw(reachable_poses(arm_choice))
    q = joint_angles(arm_choice, chi, elbow=elbow)
    np.testing.assert_allclose(task_pose(arm_choice, q), chi, rtol=0, atol=ROUND_TRIP_TOL)
    assert -math.pi < q[0] <= math.pi
    assert (q[1] < 0) if elbow == "up" else (q[1] > 0)


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(
    q1=angles,
    q2_magnitude=st.floats(0.05, math.pi - 0.05),
    q2_sign=st.sampled_from([-1.0, 1.0]),
    q3=st.floats(-2 * math.pi, 2 * math.pi),
)
def test_joint_angles_of_task_pose_round_trips(
    arm_choice: Arm, q1: float, q2_magnitude: float, q2_sign: float, q3: float
) -> None:
    q = np.array([q1, q2_sign * q2_magnitude, q3])
    elbow: Elbow = "up" if q2_sign < 0 else "down"
    back = joint_angles(arm_choice, task_pose(arm_choice, q), elbow=elbow)
    assert abs(wrapped(back[0] - q[0])) <= ROUND_TRIP_TOL
    assert abs(back[1] - q[1]) <= ROUND_TRIP_TOL
    # theta is reproduced exactly, so q3 absorbs any 2 pi taken out of q1.
    assert abs(wrapped(back[2] - q[2])) <= ROUND_TRIP_TOL
    assert abs(back.sum() - q.sum()) <= ROUND_TRIP_TOL


def test_elbow_up_puts_joint2_counter_clockwise_of_base_to_joint3_line() -> None:
    # Joint 3 straight along +X from the base: "up" lifts the elbow, "down" lowers it.
    bx, by = PAPER_ARM.base
    chi = [bx + 1.5 + 0.325, by, 0.0]
    branches: tuple[tuple[Elbow, float], ...] = (("up", 1.0), ("down", -1.0))
    for elbow, side in branches:
        q = joint_angles(PAPER_ARM, chi, elbow=elbow)
        assert math.copysign(1.0, math.sin(q[0])) == side
        assert math.copysign(1.0, q[1]) == -side


def test_workspace_boundary_is_reachable_and_singular() -> None:
    bx, by = PAPER_ARM.base
    for elbow in ("up", "down"):
        q = joint_angles(PAPER_ARM, [bx + 2.0 + 0.325, by, 0.0], elbow=elbow)
        np.testing.assert_allclose(q, [0.0, 0.0, 0.0], atol=1e-15)
        assert singularity_margin(PAPER_ARM, q) == 0.0


@pytest.mark.parametrize(
    ("arm_choice", "radius"),
    [
        (PAPER_ARM, 2.0 + 1e-9),
        (PAPER_ARM, 5.0),
        (PAPER_ARM, 0.0),
        (UNEQUAL_ARM, 1.9 + 1e-9),
        (UNEQUAL_ARM, 0.5 - 1e-9),
        (UNEQUAL_ARM, 0.1),
    ],
)
@pytest.mark.parametrize("elbow", ["up", "down"])
def test_unreachable_pose_raises(arm_choice: Arm, radius: float, elbow: Elbow) -> None:
    theta = 0.4
    k = arm_choice.percussion
    chi = [
        arm_choice.base[0] + radius * math.cos(1.0) + k * math.cos(theta),
        arm_choice.base[1] + radius * math.sin(1.0) + k * math.sin(theta),
        theta,
    ]
    with pytest.raises(UnreachablePoseError, match="is out of reach: joint 3 would be") as info:
        joint_angles(arm_choice, chi, elbow=elbow)
    assert info.value.argument == "chi"


def test_unreachable_pose_in_a_stack_is_named_by_value() -> None:
    """The pose itself is named, never its row (an index moves with the sample rate)."""
    good = task_pose(PAPER_ARM, [0.1, 0.5, 0.2])
    far = good + np.array([10.0, 0.0, 0.0])
    with pytest.raises(UnreachablePoseError) as info:
        joint_angles(PAPER_ARM, np.stack([good, good, far]), elbow="down")
    assert repr(tuple(far.tolist())) in str(info.value)
    assert "pose 2" not in str(info.value)


@pytest.mark.parametrize(
    ("call", "argument"),
    [
        (lambda: joint_angles(PAPER_ARM, [0.0, 0.0, 0.0], elbow="left"), "elbow"),  # type: ignore[arg-type]
        (lambda: task_pose(PAPER_ARM, [0.0, 0.0]), "q"),
        (lambda: task_pose(PAPER_ARM, np.zeros((2, 2, 3))), "q"),
        (lambda: task_pose(PAPER_ARM, [0.0, math.nan, 0.0]), "q"),
        (lambda: task_pose(PAPER_ARM, ["a", "b", "c"]), "q"),
        (lambda: jacobian_dot(PAPER_ARM, np.zeros(3), np.zeros((1, 3))), "q_dot"),
        (lambda: joint_angles(PAPER_ARM, [1.0, math.inf, 0.0], elbow="up"), "chi"),
        (lambda: forward_dynamics(PAPER_ARM, np.zeros(3), np.zeros(3), np.zeros(2)), "tau"),
    ],
)
def test_malformed_input_raises_naming_argument(call: Callable[[], object], argument: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        call()
    assert info.value.argument == argument


# --- Jacobians -------------------------------------------------------------------------


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors)
def test_jacobian_matches_finite_differences(arm_choice: Arm, q: Vector) -> None:
    def along(axis: int) -> Callable[[float], Vector]:
        return lambda h: task_pose(arm_choice, q + h * np.eye(3)[axis])

    numerical = np.stack([derivative(along(axis)) for axis in range(3)], axis=-1)
    np.testing.assert_allclose(jacobian(arm_choice, q), numerical, rtol=0, atol=FD_TOL)


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors)
def test_jacobian_determinant_is_l1_l2_sin_q2(arm_choice: Arm, q: Vector) -> None:
    l1, l2 = arm_choice.links[0].length, arm_choice.links[1].length
    det = np.linalg.det(jacobian(arm_choice, q))
    assert det == pytest.approx(l1 * l2 * math.sin(q[1]), abs=1e-13)
    assert singularity_margin(arm_choice, q) == pytest.approx(abs(det) / (l1 * l2), abs=1e-13)


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors, q_ddot=rate_vectors)
def test_jacobian_dot_matches_derivative_along_path(
    arm_choice: Arm, q: Vector, q_dot: Vector, q_ddot: Vector
) -> None:
    def path(t: float) -> Vector:
        return q + q_dot * t + 0.5 * q_ddot * t * t

    numerical = derivative(lambda t: jacobian(arm_choice, path(t)))
    np.testing.assert_allclose(
        jacobian_dot(arm_choice, q, q_dot), numerical, rtol=0, atol=FD_TOL * 10
    )


@st.composite
def regular_states(draw: st.DrawFn) -> Vector:
    """Joint angles with |sin q2| >= sin(0.2), away from the arm's singularities."""
    q = draw(joint_vectors)
    q[1] = draw(st.sampled_from([-1.0, 1.0])) * draw(st.floats(0.2, math.pi - 0.2))
    return q


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=regular_states(), q_dot=rate_vectors, q_ddot=rate_vectors)
def test_joint_rates_invert_task_rates(
    arm_choice: Arm, q: Vector, q_dot: Vector, q_ddot: Vector
) -> None:

    def path(t: float) -> Vector:
        return q + q_dot * t + 0.5 * q_ddot * t * t

    chi_dot = derivative(lambda t: task_pose(arm_choice, path(t)))
    chi_ddot = second_derivative(lambda t: task_pose(arm_choice, path(t)))
    np.testing.assert_allclose(joint_velocities(arm_choice, q, chi_dot), q_dot, atol=1e-8)
    np.testing.assert_allclose(
        joint_accelerations(arm_choice, q, q_dot, chi_ddot), q_ddot, atol=1e-5
    )
    exact = jacobian(arm_choice, q) @ q_ddot + jacobian_dot(arm_choice, q, q_dot) @ q_dot
    np.testing.assert_allclose(
        joint_accelerations(arm_choice, q, q_dot, exact), q_ddot, rtol=0, atol=1e-11
    )


def test_joint_rates_at_singularity_raise() -> None:
    q = np.array([[0.3, 0.5, 0.1], [0.3, 0.0, 0.1]])
    with pytest.raises(ArmSingularityError, match="joint 2 is stretched or folded") as info:
        joint_velocities(PAPER_ARM, q, np.ones((2, 3)))
    assert info.value.argument == "q"
    with pytest.raises(ArmSingularityError):
        joint_accelerations(PAPER_ARM, q[1], np.zeros(3), np.ones(3))


# --- dynamics: independent references --------------------------------------------------


def pinocchio_model(arm: Arm) -> tuple[Any, Any]:
    """Planar 3R Pinocchio model of ``arm``: joints about z, links along x."""
    pin = pytest.importorskip("pinocchio")
    model = pin.Model()
    parent, offset = 0, 0.0
    for index, link in enumerate(arm.links):
        placement = pin.SE3(np.eye(3), np.array([offset, 0.0, 0.0]))
        joint = model.addJoint(parent, pin.JointModelRZ(), placement, f"q{index + 1}")
        # Only I_zz enters planar motion; the other axes get an arbitrary positive value.
        rotational = np.diag([0.01, 0.02, link.inertia])
        inertia = pin.Inertia(link.mass, np.array([link.com, 0.0, 0.0]), rotational)
        model.appendBodyToJoint(joint, inertia, pin.SE3.Identity())
        parent, offset = joint, link.length
    model.gravity.linear = np.zeros(3)
    return model, model.createData()


def pinocchio_dynamics(arm: Arm, q: Vector, q_dot: Vector) -> tuple[Vector, Vector]:
    """(M, c) from Pinocchio's CRBA and RNEA(q, q', 0)."""
    pin = pytest.importorskip("pinocchio")
    model, data = pinocchio_model(arm)
    upper = np.triu(pin.crba(model, data, q))
    inertia = upper + np.triu(upper, 1).T
    bias = pin.rnea(model, data, q, q_dot, np.zeros(3))
    return np.asarray(inertia), np.asarray(bias)


SympyDynamics = Callable[..., Any]


@pytest.fixture(scope="module")
def lagrange() -> tuple[SympyDynamics, SympyDynamics]:
    """M(q, p) and c(q, q', p) by Lagrange's equations from the links' geometry.

    ``p = (l1, l2, m1, m2, m3, d1, d2, d3, I1, I2, I3)``.
    """
    t = sp.symbols("t")
    params = sp.symbols("l1 l2 m1 m2 m3 d1 d2 d3 I1 I2 I3", positive=True)
    l1, l2, m1, m2, m3, d1, d2, d3, i1, i2, i3 = params
    q = [sp.Function(f"q{i}")(t) for i in (1, 2, 3)]
    phi = [q[0], q[0] + q[1], q[0] + q[1] + q[2]]  # absolute link angles

    def unit(angle: sp.Expr) -> sp.Matrix:
        return sp.Matrix([sp.cos(angle), sp.sin(angle)])

    com1 = d1 * unit(phi[0])
    com2 = l1 * unit(phi[0]) + d2 * unit(phi[1])
    com3 = l1 * unit(phi[0]) + l2 * unit(phi[1]) + d3 * unit(phi[2])
    kinetic = sum(
        (
            sp.Rational(1, 2) * m * (com.diff(t).T * com.diff(t))[0]
            + sp.Rational(1, 2) * inertia * angle.diff(t) ** 2
            for m, com, inertia, angle in (
                (m1, com1, i1, phi[0]),
                (m2, com2, i2, phi[1]),
                (m3, com3, i3, phi[2]),
            )
        ),
        sp.Integer(0),
    )
    qs = sp.symbols("q1:4")
    ws = sp.symbols("w1:4")
    accs = sp.symbols("a1:4")
    equations = []
    for qi in q:
        equation = (kinetic.diff(qi.diff(t))).diff(t) - kinetic.diff(qi)
        equations.append(equation)
    # Second derivatives first, so that substituting q' does not mangle q''.
    replacements: dict[Any, Any] = {qi.diff(t, 2): a for qi, a in zip(q, accs, strict=True)}
    replacements.update({qi.diff(t): w for qi, w in zip(q, ws, strict=True)})
    plain = [sp.expand(e.subs(replacements).subs(dict(zip(q, qs, strict=True)))) for e in equations]
    inertia_matrix = sp.Matrix([[sp.diff(e, a) for a in accs] for e in plain])
    bias = sp.Matrix([e.subs(dict.fromkeys(accs, 0)) for e in plain])
    return (
        sp.lambdify((qs, params), inertia_matrix, "numpy"),
        sp.lambdify((qs, ws, params), bias, "numpy"),
    )


def arm_parameters(arm: Arm) -> tuple[float, ...]:
    link1, link2, link3 = arm.links
    return (
        link1.length,
        link2.length,
        link1.mass,
        link2.mass,
        link3.mass,
        link1.com,
        link2.com,
        link3.com,
        link1.inertia,
        link2.inertia,
        link3.inertia,
    )


def printed_c2(arm: Arm, q: Vector, q_dot: Vector) -> float:
    """c2 exactly as printed in Appendix A, with ``q1'`` (not ``q1'^2``) in the last term."""
    link1, link2, link3 = arm.links
    l1, l2 = link1.length, link2.length
    m2, d2, m3, d3 = link2.mass, link2.com, link3.mass, link3.com
    w1, w2, w3 = q_dot
    return float(
        (m2 * d2 + m3 * l2) * l1 * w1**2 * math.sin(q[1])
        - m3 * l2 * d3 * w3 * (2 * w1 + 2 * w2 + w3) * math.sin(q[2])
        + m3 * l1 * d3 * w1 * math.sin(q[1] + q[2])
    )


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors)
def test_dynamics_match_pinocchio(arm_choice: Arm, q: Vector, q_dot: Vector) -> None:
    inertia, bias = pinocchio_dynamics(arm_choice, q, q_dot)
    np.testing.assert_allclose(mass_matrix(arm_choice, q), inertia, rtol=0, atol=DYNAMICS_TOL)
    np.testing.assert_allclose(
        bias_forces(arm_choice, q, q_dot), bias, rtol=DYNAMICS_TOL, atol=DYNAMICS_TOL
    )


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors)
def test_dynamics_match_sympy_lagrange(
    lagrange: tuple[SympyDynamics, SympyDynamics], arm_choice: Arm, q: Vector, q_dot: Vector
) -> None:
    inertia_of, bias_of = lagrange
    params = arm_parameters(arm_choice)
    inertia = np.array(inertia_of(tuple(q), params), dtype=float)
    bias = np.array(bias_of(tuple(q), tuple(q_dot), params), dtype=float).ravel()
    np.testing.assert_allclose(mass_matrix(arm_choice, q), inertia, rtol=0, atol=DYNAMICS_TOL)
    np.testing.assert_allclose(
        bias_forces(arm_choice, q, q_dot), bias, rtol=DYNAMICS_TOL, atol=DYNAMICS_TOL
    )


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(
    q=joint_vectors,
    q_dot=rate_vectors,
    w1=st.floats(1.5, 4.0),
    w1_sign=st.sampled_from([-1.0, 1.0]),
)
def test_printed_c2_disagrees_with_rnea(
    arm_choice: Arm, q: Vector, q_dot: Vector, w1: float, w1_sign: float
) -> None:
    """The Appendix A erratum: the printed last term of c2 uses q1' instead of q1'^2."""
    q = q.copy()
    q[2] = 1.0 - q[1]  # sin(q2 + q3) = sin(1), so the erroneous term is not hidden
    q_dot = q_dot.copy()
    q_dot[0] = w1_sign * w1
    _, bias = pinocchio_dynamics(arm_choice, q, q_dot)
    link1, link3 = arm_choice.links[0], arm_choice.links[2]
    h23 = link3.mass * link1.length * link3.com
    printed = printed_c2(arm_choice, q, q_dot)
    # The printed c2 misses RNEA by exactly h23 sin(q2 + q3) (q1'^2 - q1') ...
    expected_error = h23 * math.sin(1.0) * (q_dot[0] ** 2 - q_dot[0])
    assert bias[1] - printed == pytest.approx(expected_error, rel=1e-9, abs=1e-12)
    assert abs(bias[1] - printed) > 0.05
    # ... while the corrected c2 matches it.
    assert bias_forces(arm_choice, q, q_dot)[1] == pytest.approx(bias[1], rel=1e-12, abs=1e-12)


def test_printed_c2_is_not_quadratic_in_velocity() -> None:
    # A velocity-product term must scale by s^2 when q' scales by s; the printed c2 does not.
    q = np.array([0.3, 0.4, 0.5])
    q_dot = np.array([1.3, -0.7, 0.9])
    scale = 3.0
    np.testing.assert_allclose(
        bias_forces(PAPER_ARM, q, scale * q_dot),
        scale**2 * bias_forces(PAPER_ARM, q, q_dot),
        rtol=1e-14,
    )
    scaled = printed_c2(PAPER_ARM, q, scale * q_dot)
    assert abs(scaled - scale**2 * printed_c2(PAPER_ARM, q, q_dot)) > 0.1


# --- dynamics: structure ---------------------------------------------------------------


def test_dynamics_are_vectorised(arm: Arm) -> None:
    rng = np.random.default_rng(2)
    q, q_dot, q_ddot = rng.uniform(-3, 3, (3, 6, 3))
    assert mass_matrix(arm, q).shape == (6, 3, 3)
    tau = inverse_dynamics(arm, q, q_dot, q_ddot)
    assert tau.shape == (6, 3)
    np.testing.assert_allclose(tau[2], inverse_dynamics(arm, q[2], q_dot[2], q_ddot[2]), atol=1e-14)
    np.testing.assert_allclose(
        forward_dynamics(arm, q, q_dot, tau)[2], forward_dynamics(arm, q[2], q_dot[2], tau[2])
    )


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors, q_ddot=rate_vectors)
def test_forward_dynamics_inverts_inverse_dynamics(
    arm_choice: Arm, q: Vector, q_dot: Vector, q_ddot: Vector
) -> None:
    inertia = mass_matrix(arm_choice, q)
    np.testing.assert_array_equal(inertia, inertia.T)
    assert np.all(np.linalg.eigvalsh(inertia) > 0)
    tau = inverse_dynamics(arm_choice, q, q_dot, q_ddot)
    np.testing.assert_allclose(
        tau, inertia @ q_ddot + bias_forces(arm_choice, q, q_dot), rtol=0, atol=1e-13
    )
    np.testing.assert_allclose(
        forward_dynamics(arm_choice, q, q_dot, tau), q_ddot, rtol=0, atol=1e-10
    )


def percussion_acceleration(arm: Arm, q: Vector, q_dot: Vector, q_ddot: Vector) -> Vector:
    """(x'', y'') of the centre of percussion, differentiated by hand from its position."""
    lengths = (arm.links[0].length, arm.links[1].length, arm.percussion)
    angle, rate, acceleration = np.cumsum(q), np.cumsum(q_dot), np.cumsum(q_ddot)
    total = np.zeros(2)
    for length, phi, w, a in zip(lengths, angle, rate, acceleration, strict=True):
        total += length * np.array(
            [-math.sin(phi) * a - math.cos(phi) * w * w, math.cos(phi) * a - math.sin(phi) * w * w]
        )
    return total


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors, q_ddot=rate_vectors)
def test_passive_torque_is_percussion_acceleration_across_link3(
    arm_choice: Arm, q: Vector, q_dot: Vector, q_ddot: Vector
) -> None:
    link3 = arm_choice.links[2]
    theta = q.sum()
    x_ddot, y_ddot = percussion_acceleration(arm_choice, q, q_dot, q_ddot)
    tau3 = inverse_dynamics(arm_choice, q, q_dot, q_ddot)[2]
    across = -math.sin(theta) * x_ddot + math.cos(theta) * y_ddot
    assert tau3 == pytest.approx(link3.mass * link3.com * across, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors, tau12=st.tuples(rates, rates))
def test_free_passive_joint_accelerates_percussion_along_link3(
    arm_choice: Arm, q: Vector, q_dot: Vector, tau12: tuple[float, float]
) -> None:
    q_ddot = forward_dynamics(arm_choice, q, q_dot, [*tau12, 0.0])
    x_ddot, y_ddot = percussion_acceleration(arm_choice, q, q_dot, q_ddot)
    theta = q.sum()
    assert -math.sin(theta) * x_ddot + math.cos(theta) * y_ddot == pytest.approx(0.0, abs=1e-11)


@settings(max_examples=10, deadline=None)
@given(q=joint_vectors, q_dot=rate_vectors)
def test_unforced_motion_conserves_kinetic_energy(q: Vector, q_dot: Vector) -> None:
    def rhs(_: float, state: Vector) -> Vector:
        return np.concatenate(
            [state[3:], forward_dynamics(PAPER_ARM, state[:3], state[3:], np.zeros(3))]
        )

    def energy(state: Vector) -> float:
        return float(0.5 * state[3:] @ mass_matrix(PAPER_ARM, state[:3]) @ state[3:])

    start = np.concatenate([q, q_dot])
    solution = solve_ivp(rhs, (0.0, 2.0), start, method="DOP853", rtol=1e-12, atol=1e-12)
    assert solution.success
    assert energy(solution.y[:, -1]) == pytest.approx(energy(start), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors, v=rate_vectors)
def test_closed_form_solves_match_lapack(
    arm_choice: Arm, q: Vector, q_dot: Vector, v: Vector
) -> None:
    """J^-1 (closed form, det l1 l2 sin q2) and M^-1 (unpivoted LDL^T) against LAPACK."""
    margin = abs(math.sin(q[1]))
    assume(margin > 0.1)
    jac = jacobian(arm_choice, q)
    expected = np.linalg.solve(jac, v)
    scale = np.linalg.cond(jac) * (1 + np.max(np.abs(expected)))
    np.testing.assert_allclose(
        joint_velocities(arm_choice, q, v), expected, rtol=0, atol=1e-14 * scale
    )
    drift = jacobian_dot(arm_choice, q, q_dot) @ q_dot
    np.testing.assert_allclose(
        joint_accelerations(arm_choice, q, q_dot, v),
        np.linalg.solve(jac, v - drift),
        rtol=0,
        atol=1e-14 * np.linalg.cond(jac) * (1 + np.max(np.abs(v - drift))),
    )
    inertia = mass_matrix(arm_choice, q)
    rhs = v - bias_forces(arm_choice, q, q_dot)
    expected = np.linalg.solve(inertia, rhs)
    np.testing.assert_allclose(
        forward_dynamics(arm_choice, q, q_dot, v),
        expected,
        rtol=0,
        atol=1e-14 * np.linalg.cond(inertia) * (1 + np.max(np.abs(expected))),
    )


@pytest.mark.parametrize("arm_choice", ARMS, ids=ARM_IDS)
@given(q=joint_vectors, q_dot=rate_vectors, v=rate_vectors, elbow=st.sampled_from(["up", "down"]))
def test_kernels_on_floats_match_the_vectorised_functions(
    arm_choice: Arm, q: Vector, q_dot: Vector, v: Vector, elbow: Elbow
) -> None:
    """The *_terms kernels with xp = math (planner.arm.pointwise) against the public functions."""
    assume(abs(math.sin(q[1])) > 0.1)
    constants = arm_choice.constants
    qf, wf, vf = tuple(q.tolist()), tuple(q_dot.tolist()), tuple(v.tolist())
    angles = angle_terms(math, *qf)
    assert all(isinstance(a, float) for a in angles)

    def close(got: Any, expected: Vector, tol: float = 1e-13) -> None:
        scale = 1 + float(np.max(np.abs(expected)))
        np.testing.assert_allclose(np.asarray(got, dtype=float), expected, rtol=0, atol=tol * scale)

    x_row, y_row = jacobian_terms(constants, angles)
    close([x_row, y_row], jacobian(arm_choice, q)[:2])
    dx_row, dy_row = jacobian_dot_terms(constants, angles, wf)
    close([dx_row, dy_row], jacobian_dot(arm_choice, q, q_dot)[:2])
    close(joint_rate_terms(constants, angles, vf), joint_velocities(arm_choice, q, v))
    close(
        joint_acceleration_terms(constants, angles, wf, vf),
        joint_accelerations(arm_choice, q, q_dot, v),
    )
    inertia, bias = mass_bias_terms(math, constants, qf, wf)
    m11, m12, m13, m22, m23, m33 = inertia
    close([[m11, m12, m13], [m12, m22, m23], [m13, m23, m33]], mass_matrix(arm_choice, q))
    close(bias, bias_forces(arm_choice, q, q_dot))
    close(inverse_dynamics_terms(inertia, bias, vf), inverse_dynamics(arm_choice, q, q_dot, v))
    close(forward_dynamics_terms(inertia, bias, vf), forward_dynamics(arm_choice, q, q_dot, v))
    chi = task_pose(arm_choice, q)
    try:
        expected_q = joint_angles(arm_choice, chi, elbow=elbow)
    except UnreachablePoseError:
        return
    px, py, r = wrist_terms(math, constants, *chi.tolist())
    assert not unreachable(constants, r)
    sign = 1.0 if elbow == "down" else -1.0
    close(elbow_terms(math, constants, sign, px, py, r, float(chi[2])), expected_q)
