"""The full-dynamics check of arm plans and its pointwise (Python float) fast path.

:class:`planner.arm.pointwise.PointwiseArmPlan` must reproduce :meth:`ArmPlan.evaluate` to
rounding at any time of any plan (chart rotations, joint-pose starts with whole turns,
segment boundaries, both ends), and :func:`simulate_arm` must give the results it gave
before the fast path existed, whichever way the torques are evaluated.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st
from numpy.typing import ArrayLike

from planner.arm.arm_plan import (
    ArmPlan,
    JointPose,
    TaskPose,
    arm_endpoints,
    assemble,
    chained_endpoints,
    plan_arm,
)
from planner.arm.dynamics import forward_dynamics
from planner.arm.kinematics import task_pose
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.arm.pointwise import PointwiseArmPlan, pointwise_forward_dynamics
from planner.core.motion import BoundaryInputs, ChainedMotion, InputPiece, PointState
from planner.core.plan import ChainedPlan, plan
from planner.core.trajectory import Trajectory
from planner.errors import (
    ArmSingularityError,
    InvalidInputError,
    MotionUnreachableError,
    SingularOrientationError,
    TimeOutOfRangeError,
    UnreachablePoseError,
)
from planner.options.refine import refine

ARM = Arm()
FIELDS = ("xi", "xi_dot", "u", "chi", "chi_dot", "chi_ddot", "q", "q_dot", "q_ddot", "tau")
AGREEMENT = 1e-12
"""Largest difference between the two paths, relative to the quantity's size along the
plan (they differ only in the last bits of math's and numpy's atan2, atan and hypot)."""

SECTION4_BEFORE = {
    "nfev": 4716,
    "final_error_chi": 9.953948776342258e-11,
    "final_error_chi_dot": 1.288224913027769e-10,
    "final_error_q": 1.361600832083809e-10,
    "final_error_q_dot": 1.706797932155002e-10,
    "max_deviation_chi": 9.953948776342258e-11,
}
"""simulate_arm on the Section 4 case (sample_times(100)) before the pointwise path,
when each right-hand side called ArmPlan.evaluate and LAPACK solves."""


def section4() -> ArmPlan:
    return plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48", ratio=2 * math.pi)


def assert_paths_agree(p: ArmPlan, times: ArrayLike) -> None:
    """Every field of PointwiseArmPlan.evaluate against ArmPlan.evaluate, at each time."""
    t = np.asarray(times, dtype=float)
    vector = p.evaluate(t)
    fast = PointwiseArmPlan(p)
    for k, tk in enumerate(t.tolist()):
        point = fast.evaluate(tk)
        assert point.t == tk
        for name in FIELDS:
            expected = getattr(vector, name)
            scale = max(float(np.max(np.abs(expected))), 1.0)
            np.testing.assert_allclose(
                getattr(point, name),
                expected[k],
                rtol=0,
                atol=AGREEMENT * scale,
                err_msg=f"{name} at t = {tk}",
            )


def test_section4_pointwise_matches_vectorised() -> None:
    p = section4()
    assert_paths_agree(p, np.union1d(p.chained.sample_times(200), p.chained.boundaries))


def test_start_is_start_q_exactly_and_end_is_the_final_state() -> None:
    q0 = np.array([-1.12885305, -2.32154655, 3.4503996]) + np.array([2 * np.pi, 0, -4 * np.pi])
    p = plan_arm(ARM, JointPose(tuple(q0)), TaskPose(0.3, 0.2, 0.1), 3.0)
    fast = PointwiseArmPlan(p)
    assert fast.evaluate(0.0).q == tuple(q0)
    end = fast.evaluate(p.duration)
    final = p.chained.final_state
    assert end.xi == tuple(final[:3]) and end.xi_dot == tuple(final[3:])
    assert_paths_agree(p, np.union1d(p.chained.sample_times(50), p.chained.boundaries))


def test_input_is_right_continuous_at_boundaries() -> None:
    p = section4()
    fast = PointwiseArmPlan(p)
    chained = p.chained
    assert isinstance(chained, ChainedPlan)
    for seg in chained.segments[1:]:
        u = fast.evaluate(seg.t_start).u
        np.testing.assert_allclose(u, seg.u_cos, rtol=0, atol=1e-12)  # sin(0) = 0 there


def test_plan_without_motion() -> None:
    p = plan_arm(ARM, TaskPose(0.3, 0.2, 0.1), TaskPose(0.3, 0.2, 0.1), 2.0)
    assert not p.chained.segments
    assert_paths_agree(p, [0.0, 0.7, 2.0])
    result = simulate_arm(p)
    assert result.success and result.nfev == 0 and result.final_error_q < 1e-12


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    q1=st.floats(-math.pi, math.pi),
    q2=st.floats(0.6, 2.4),
    elbow=st.sampled_from(["up", "down"]),
    theta=st.floats(-1.2, 1.2),
    dx=st.floats(-0.3, 0.3),
    dy=st.floats(-0.3, 0.3),
    dtheta=st.floats(-0.4, 0.4),
    turns=st.tuples(*[st.integers(-2, 2)] * 3),
    joint_start=st.booleans(),
    phi=st.sampled_from([0.0, 0.3, -1.1]),
    form=st.sampled_from(["42", "48"]),
    duration=st.floats(1.0, 5.0),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=20),
)
def test_pointwise_matches_vectorised_on_random_plans(
    q1: float,
    q2: float,
    elbow: str,
    theta: float,
    dx: float,
    dy: float,
    dtheta: float,
    turns: tuple[int, int, int],
    joint_start: bool,
    phi: float,
    form: str,
    duration: float,
    fractions: list[float],
) -> None:
    q2 = q2 if elbow == "down" else -q2
    q = np.array([q1, q2, theta - q1 - q2])
    chi0 = task_pose(ARM, q)
    start: JointPose | TaskPose = (
        JointPose(tuple(q + 2 * np.pi * np.array(turns)))
        if joint_start
        else TaskPose(*chi0.tolist())
    )
    goal = TaskPose(chi0[0] + dx, chi0[1] + dy, theta + dtheta)
    try:
        p = plan_arm(ARM, start, goal, duration, elbow=elbow, form=form, chart_rotation=phi)  # type: ignore[arg-type]
        times = np.union1d(np.array(fractions) * p.duration, p.chained.boundaries)
        samples = p.evaluate(np.union1d(times, p.chained.sample_times(20)))
    except (
        UnreachablePoseError,
        ArmSingularityError,
        MotionUnreachableError,
        SingularOrientationError,  # an end too close to the chart's theta = phi +- pi/2
    ):
        reject()
    if np.min(np.abs(np.sin(samples.q[:, 1]))) < 0.3:
        reject()  # near-singular: J^-1 amplifies either path's rounding alike
    assert p.chart_rotation == phi
    assert_paths_agree(p, times)
    if joint_start:
        assert PointwiseArmPlan(p).evaluate(0.0).q == tuple(p.start_q)


def test_out_of_range_and_unsupported_plans_are_refused() -> None:
    fast = PointwiseArmPlan(section4())
    with pytest.raises(TimeOutOfRangeError):
        fast.evaluate(3.5)
    p = section4()
    other = dataclasses.replace(p, chained=object())
    with pytest.raises(InvalidInputError, match="needs a ChainedMotion"):
        PointwiseArmPlan(other)


@pytest.mark.parametrize("smooth", [False, True])
def test_refined_plans_pointwise_match_vectorised(smooth: bool) -> None:
    p = section4()
    refined = dataclasses.replace(p, chained=refine(p.chained, degree=10, smooth=smooth))
    assert_paths_agree(refined, np.union1d(np.linspace(0.0, 3.0, 257), [0.0, 3.0]))


def test_unreachable_motions_raise_in_both_paths() -> None:
    """A motion that leaves the workspace somewhere has no continuous q1 track: both paths
    refuse it, at every time, with the same error."""
    with pytest.raises(MotionUnreachableError, match="leaves the arm's workspace"):
        plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48", ratio=1e4)
    ends = arm_endpoints(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0))
    p = assemble(ends, 0.0, plan(*chained_endpoints(ends, 0.0), 3.0, form="48", ratio=1e4))
    with pytest.raises(MotionUnreachableError, match="leaves the arm's workspace"):
        PointwiseArmPlan(p)
    for t in (0.0, 1.5, 3.0):
        with pytest.raises(MotionUnreachableError, match="leaves the arm's workspace"):
            p.evaluate(t)


@given(
    q=st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
    q_dot=st.tuples(*[st.floats(-4.0, 4.0)] * 3),
    tau=st.tuples(*[st.floats(-20.0, 20.0)] * 3),
)
def test_pointwise_forward_dynamics_is_the_vectorised_one(
    q: tuple[float, float, float],
    q_dot: tuple[float, float, float],
    tau: tuple[float, float, float],
) -> None:
    expected = forward_dynamics(ARM, q, q_dot, tau)
    got = pointwise_forward_dynamics(ARM.constants, q, q_dot, tau)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * (1 + np.max(np.abs(expected))))


@pytest.fixture(scope="module")
def section4_fast() -> tuple[ArmPlan, Any]:
    p = section4()
    return p, simulate_arm(p, p.chained.sample_times(100))


def test_section4_simulation_is_unchanged_by_the_fast_path(section4_fast) -> None:
    _, result = section4_fast
    assert result.success, result.message
    assert abs(result.nfev - SECTION4_BEFORE["nfev"]) <= 0.01 * SECTION4_BEFORE["nfev"]
    for name, before in SECTION4_BEFORE.items():
        if name != "nfev":  # integration errors near 1e-10: the same to within rounding noise
            assert 0.5 * before <= getattr(result, name) <= 2.0 * before, name
    assert result.max_passive_residual <= 1e-13


class _OtherChained:
    """A chained motion that is not a ChainedPlan: the ChainedMotion protocol only, by
    delegation, with its pointwise state taken from the vectorised ``evaluate``."""

    def __init__(self, inner: ChainedPlan) -> None:
        self._inner = inner
        self.start, self.goal = inner.start, inner.goal
        self.duration = inner.duration
        self.boundaries = inner.boundaries
        self.final_state = inner.final_state
        self.effort = inner.effort
        self.peak_input = inner.peak_input

    def evaluate(self, t: ArrayLike) -> Trajectory:
        return self._inner.evaluate(t)

    def sample_times(self, rate: float) -> np.ndarray:
        return self._inner.sample_times(rate)

    def state_at(self, t: float) -> PointState:
        traj = self._inner.evaluate(t)
        x1, x2, x3 = traj.xi[0].tolist()
        v1, v2, v3 = traj.xi_dot[0].tolist()
        u1, u2 = traj.u[0].tolist()
        return (x1, x2, x3), (v1, v2, v3), (u1, u2)

    def inputs_at(self, t: float) -> tuple[float, float]:
        return self.state_at(t)[2]

    def input_pieces(self) -> list[InputPiece]:
        return self._inner.input_pieces()

    def boundary_inputs(self) -> list[BoundaryInputs]:
        return self._inner.boundary_inputs()


def test_any_chained_motion_is_validated_through_the_protocol(section4_fast) -> None:
    """A motion of the protocol that is no ChainedPlan validates as the plan it wraps."""
    p, fast = section4_fast
    chained = p.chained
    assert isinstance(chained, ChainedPlan)
    motion: ChainedMotion = _OtherChained(chained)
    other = dataclasses.replace(p, chained=motion)
    t = chained.sample_times(100)
    slow = simulate_arm(other, t, max_nfev=fast.nfev * 3)
    assert slow.success, slow.message
    np.testing.assert_allclose(slow.q, fast.q, rtol=0, atol=1e-6)
    assert slow.final_error_chi < 1e-7


def test_refined_plan_is_validated_pointwise_and_lands() -> None:
    p = section4()
    refined = dataclasses.replace(p, chained=refine(p.chained, degree=8))
    result = simulate_arm(refined, refined.chained.sample_times(10))
    assert result.success, result.message
    assert result.final_error_chi < 1e-9 and result.final_error_q_dot < 1e-9
