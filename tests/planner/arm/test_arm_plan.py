"""The Section 4 arm: planning through (68)-(69) and full multibody validation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from planner.arm.arm_plan import DEFAULT_ELBOW, JointPose, TaskPose, plan_arm
from planner.arm.kinematics import task_pose
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.errors import (
    ArmSingularityError,
    InvalidInputError,
    MotionUnreachableError,
    SingularOrientationError,
    UnreachablePoseError,
)

ARM = Arm()
PAPER_PAIRS = {
    "a>b": (2 / 3, 1 / (3 * math.pi)),
    "a=b": (math.sqrt(2) / (3 * math.sqrt(math.pi)),) * 2,
    "a<b": (1 / (3 * math.pi), 2 / 3),
}


def section4(pair: str):
    a, b = PAPER_PAIRS[pair]
    return plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48", ratio=a / b)


@pytest.fixture(scope="module")
def section4_runs():
    runs = {}
    for pair in PAPER_PAIRS:
        p = section4(pair)
        runs[pair] = (p, simulate_arm(p, p.chained.sample_times(50)))
    return runs


@pytest.mark.parametrize("pair", list(PAPER_PAIRS))
def test_section4_full_dynamics_lands(section4_runs, pair) -> None:
    p, result = section4_runs[pair]
    assert result.success, result.message
    assert result.final_error_chi <= 1e-7
    assert result.final_error_chi_dot <= 1e-7
    assert result.final_error_q_dot <= 1e-7
    assert result.final_error_q <= 1e-7
    assert result.max_deviation_chi <= 1e-7
    assert result.max_passive_residual <= 1e-10
    np.testing.assert_allclose(p.start_chi, [0, 0, 0])
    np.testing.assert_allclose(p.chained.start, [-0.325, 0, 0], atol=1e-15)
    np.testing.assert_allclose(p.chained.goal, [0.675, 0, 1], atol=1e-15)


def _integral(p, index: int, t0: float, t1: float) -> float:
    """Exact-to-quadrature integral of chi[index] over [t0, t1] (smooth per segment)."""
    edges = [t for t in p.chained.boundaries if t0 <= t <= t1]
    return sum(
        quad(lambda t: float(p.evaluate(t).chi[0, index]), lo, hi, epsabs=1e-12)[0]
        for lo, hi in itertools.pairwise(edges)
    )


def test_section4_observations_about_the_three_pairs() -> None:
    """Figure 9: a > b moves link 3 more along x over [1,2] and turns it less over [1,3]."""
    x_int = {pair: abs(_integral(section4(pair), 0, 1.0, 2.0)) for pair in PAPER_PAIRS}
    th_int = {pair: abs(_integral(section4(pair), 2, 1.0, 3.0)) for pair in PAPER_PAIRS}
    assert x_int["a>b"] > x_int["a=b"] > x_int["a<b"]
    assert th_int["a>b"] < th_int["a=b"] < th_int["a<b"]


def test_torques_are_inverse_dynamics_of_the_planned_joint_motion() -> None:
    """q' and q'' agree with finite differences of q(t): the kinematics chain is right."""
    p = section4("a=b")
    t = np.array([0.37, 1.5, 2.61])
    h = 1e-5
    mid, lo, hi = p.evaluate(t), p.evaluate(t - h), p.evaluate(t + h)
    np.testing.assert_allclose(mid.q_dot, (hi.q - lo.q) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(mid.q_ddot, (hi.q - 2 * mid.q + lo.q) / h**2, atol=2e-3)
    np.testing.assert_allclose(mid.chi, task_pose(ARM, mid.q), atol=1e-12)
    assert np.max(np.abs(mid.tau[:, 2])) < 1e-10


def test_joint_pose_start_is_kept_exactly_with_its_turns() -> None:
    q0 = np.array([-1.12885305, -2.32154655, 3.4503996]) + np.array([2 * np.pi, 0, -4 * np.pi])
    goal = TaskPose(0.3, 0.2, 0.1)
    p = plan_arm(ARM, JointPose(tuple(q0)), goal, 3.0)
    np.testing.assert_array_equal(p.start_q, q0)
    np.testing.assert_allclose(p.evaluate(0.0).q[0], q0, atol=1e-12)
    assert p.elbow == "up"
    result = simulate_arm(p)
    assert result.final_error_chi < 1e-7 and result.final_error_q < 1e-7


def test_integration_gives_up_within_its_budget() -> None:
    p = section4("a=b")
    result = simulate_arm(p, max_nfev=500)
    assert not result.success
    assert "gave up after 500" in result.message
    assert result.final_error_chi == math.inf


def test_default_elbow_and_explicit_branch() -> None:
    assert section4("a=b").elbow == DEFAULT_ELBOW == "up"
    down = plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48", elbow="down")
    q = down.evaluate(down.chained.sample_times(20)).q
    assert np.all(np.sin(q[:, 1]) > 0)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, math.pi / 2 - 0.005, 2.0])
@pytest.mark.parametrize("which", ["start", "goal"])
def test_orientation_at_or_near_the_singularity_is_refused(theta: float, which: str) -> None:
    poses = {"start": TaskPose(0, 0, 0), "goal": TaskPose(1, 1, 0)}
    poses[which] = TaskPose(poses[which].x, poses[which].y, theta)
    with pytest.raises(SingularOrientationError, match=which) as exc:
        plan_arm(ARM, poses["start"], poses["goal"], 3.0)
    assert exc.value.argument == which


def test_orientation_just_inside_the_margin_passes_the_end_check() -> None:
    from planner.arm.arm_plan import arm_endpoints, assemble, chained_endpoints
    from planner.core.plan import plan
    from planner.errors import MotionUnreachableError

    theta = math.pi / 2 - 0.0101
    start, goal = TaskPose(0.3, 0.2, theta), TaskPose(0.3, 0.25, theta)
    ends = arm_endpoints(ARM, start, goal)  # no SingularOrientationError
    p = assemble(ends, 0.0, plan(*chained_endpoints(ends, 0.0), 3.0))
    assert p.start_chi[2] == theta
    # near theta = pi/2 the chained loop is huge (tan theta ~ 99): the arm cannot follow
    # it, and plan_arm says so when it plans
    with pytest.raises(MotionUnreachableError, match=r"t = [0-9.]+ s"):
        plan_arm(ARM, start, goal, 3.0)


def test_unreachable_poses_name_the_end() -> None:
    with pytest.raises(UnreachablePoseError) as exc:
        plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(5, 5, 0), 3.0)
    assert exc.value.argument == "goal"
    with pytest.raises(MotionUnreachableError):
        # Both ends reachable, but the holonomy loop with a huge ratio swings out of reach.
        plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48", ratio=1e4).evaluate(
            np.linspace(0, 3, 301)
        )


def test_branch_conflicts_and_singular_joint_poses() -> None:
    q_up = (-1.12885305, -2.32154655, 3.4503996)
    with pytest.raises(InvalidInputError, match="branch") as exc:
        plan_arm(ARM, JointPose(q_up), TaskPose(1, 1, 0), 3.0, elbow="down")
    assert exc.value.argument == "elbow"
    with pytest.raises(ArmSingularityError):
        plan_arm(ARM, JointPose((0.1, 0.0, -0.1)), TaskPose(1, 1, 0), 3.0)


q2_magnitude = st.floats(0.6, 2.4)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    q1=st.floats(-math.pi, math.pi),
    q2=q2_magnitude,
    elbow=st.sampled_from(["up", "down"]),
    theta=st.floats(-1.2, 1.2),
    dx=st.floats(-0.3, 0.3),
    dy=st.floats(-0.3, 0.3),
    dtheta=st.floats(-0.4, 0.4),
    duration=st.floats(1.0, 5.0),
)
def test_random_reachable_motions_land_under_full_dynamics(
    q1, q2, elbow, theta, dx, dy, dtheta, duration
) -> None:
    q2 = q2 if elbow == "down" else -q2
    q3 = theta - q1 - q2
    chi0 = task_pose(ARM, np.array([q1, q2, q3]))
    goal_theta = theta + dtheta
    if abs(goal_theta) > 1.3:
        reject()
    try:
        p = plan_arm(
            ARM,
            JointPose((q1, q2, q3)),
            TaskPose(chi0[0] + dx, chi0[1] + dy, goal_theta),
            duration,
        )
        sampled = p.evaluate(p.chained.sample_times(50))
        if np.min(np.abs(np.sin(sampled.q[:, 1]))) < 0.3:
            reject()  # near-singular arms make (66) stiff: slow, and not what this checks
        result = simulate_arm(p, p.chained.sample_times(10), rtol=1e-10, atol=1e-10)
    except (UnreachablePoseError, ArmSingularityError):
        reject()
    # The integration error grows with how fast the arm moves (it scales with the
    # tolerance: (0, 2, -3) to a pose 1 s away peaks at 17.6 rad/s and ends 2.4e-6 m/s
    # off at rtol 1e-10, 2.7e-8 at 1e-12), so the bound is relative to the peak speed.
    speed = max(1.0, float(np.max(np.abs(sampled.q_dot))), float(np.max(np.abs(sampled.chi_dot))))
    assert p.elbow == elbow
    assert result.success
    assert result.final_error_chi <= 1e-6 * speed
    assert result.final_error_chi_dot <= 1e-6 * speed
    assert result.final_error_q_dot <= 1e-6 * speed
    assert result.max_passive_residual <= 1e-8


def test_deadline_raises_instead_of_returning_a_partial_result() -> None:
    import threading

    from planner.core.deadline import Deadline
    from planner.errors import CancelledError, DeadlineExceededError

    with pytest.raises(DeadlineExceededError, match="full-dynamics validation"):
        simulate_arm(section4("a=b"), deadline=Deadline(0.0))
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(CancelledError, match="cancelled"):
        simulate_arm(section4("a=b"), deadline=Deadline(60.0, cancel=cancel))


def test_q1_stays_continuous_when_it_turns_past_pi() -> None:
    # Regression: q1 used to be kept within pi of its start, so a motion whose q1 swings
    # further jumped by 2 pi in q1 and q3 (and the validation ended 2 pi away).
    p = plan_arm(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="43")
    t = np.linspace(0.0, 3.0, 3001)
    traj = p.evaluate(t)
    assert np.ptp(traj.q[:, 0]) > math.pi  # it does turn that far
    steps = np.abs(np.diff(traj.q, axis=0))
    assert np.max(steps) < 0.05  # 1 ms apart: no jump
    np.testing.assert_allclose(
        np.diff(traj.q, axis=0), 0.5 * (traj.q_dot[1:] + traj.q_dot[:-1]) * 1e-3, atol=1e-4
    )
    result = simulate_arm(p, p.chained.sample_times(20))
    assert result.success and result.final_error_q < 1e-8


def test_plan_arm_finds_an_unreachable_motion_when_it_plans() -> None:
    from planner.errors import MotionUnreachableError

    with pytest.raises(MotionUnreachableError, match=r"t = [0-9.]+ s"):
        plan_arm(Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="42", sign="upper")
