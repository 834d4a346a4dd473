"""Plans corrected for gravity and friction land open loop on the full dynamics, checked
by an independent integration (scipy's DOP853 on the vectorised dynamics, torques from
the vectorised plan); without loads nothing changes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from planner import (
    Arm,
    ArmProblem,
    CorrectionFailedError,
    Holonomy,
    TaskPose,
    estimate_cost,
    solve,
)
from planner.arm.arm_plan import ArmPlan
from planner.arm.corrected_motion import CorrectedMotion
from planner.arm.correction import correct_plan
from planner.arm.dynamics import forward_dynamics
from planner.arm.kinematics import jacobian, task_pose
from planner.arm.manipulator import elbow_sign
from planner.arm.multibody import simulate_arm
from planner.arm.pointwise import PointwiseArmPlan

LANDING = 1e-8
"""The issue's target: open-loop landing error of the corrected plan (m, rad, m/s)."""
INDEPENDENT_RTOL = 1e-13
"""The independent check's DOP853 tolerance: at 1e-12 its own error on these motions is
already 2-9e-9 (docs/features.md, "Friction and gravity")."""


def section4(arm: Arm) -> ArmProblem:
    return ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        arm=arm,
        duration=3.0,
        holonomy=Holonomy(form="48", sign="upper"),
    )


def damped(damping: float) -> Arm:
    return Arm(links=tuple(dataclasses.replace(link, damping=damping) for link in Arm().links))  # type: ignore[arg-type]


def tilted(degrees: float, downhill: float) -> Arm:
    g = 9.81 * math.sin(math.radians(degrees))
    a = math.radians(downhill)
    return Arm(gravity=(g * math.cos(a), g * math.sin(a)))


def independent_landing(plan: ArmPlan) -> float:
    """Max-norm of the final task pose and velocity errors, integrating M q'' + c + g + D q'
    + F = (tau1, tau2, 0) with the plan's torques from ArmPlan.evaluate."""
    arm = plan.arm
    y = np.concatenate([plan.start_q, np.zeros(3)])
    for t0, t1 in zip(plan.chained.boundaries[:-1], plan.chained.boundaries[1:], strict=True):

        def rhs(t: float, state: np.ndarray, t0: float = t0, t1: float = t1) -> np.ndarray:
            tau = plan.evaluate(min(max(t, t0), t1)).tau[0]
            tau[2] = 0.0
            return np.concatenate([state[3:], forward_dynamics(arm, state[:3], state[3:], tau)])

        run = solve_ivp(rhs, (t0, t1), y, method="DOP853", rtol=INDEPENDENT_RTOL, atol=1e-13)
        assert run.success
        y = run.y[:, -1]
    pose = task_pose(arm, y[:3]) - plan.goal_chi
    pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi
    rate = jacobian(arm, y[:3]) @ y[3:]
    return float(max(np.max(np.abs(pose)), np.max(np.abs(rate))))


@pytest.mark.parametrize(
    "arm",
    [damped(0.01), tilted(5.0, -90.0), tilted(5.0, 0.0)],
    ids=["damping 0.01", "tilt 5 deg downhill -y", "tilt 5 deg downhill +x"],
)
def test_corrected_plan_lands_open_loop(arm: Arm) -> None:
    solution = solve(section4(arm))
    report = solution.model_correction
    assert report is not None and report.iterations > 0
    # the holonomy plan alone misses by decimetres (or leaves the workspace)
    assert report.landing_before is None or report.landing_before > 0.1
    assert report.landing_after <= 1e-11
    corrected = solution.arm_plan
    assert corrected.passive_load and isinstance(corrected.chained, CorrectedMotion)
    assert solution.plan is solution.seed  # the chained plans are the holonomy plan's
    grid = corrected.chained.sample_times(100)
    assert np.max(np.abs(corrected.evaluate(grid).tau[:, 2])) < 1e-12  # tau3 = 0 along it
    assert independent_landing(corrected) <= LANDING
    validation = solution.validate()
    assert validation.passed
    assert validation.full_dynamics.final_error_chi <= LANDING


def test_uncorrected_plan_misses_on_the_loaded_arm() -> None:
    seed = solve(section4(Arm())).arm_plan
    loaded = dataclasses.replace(seed, arm=damped(0.01))
    result = simulate_arm(loaded)
    assert result.success and result.final_error_chi > 0.1  # joints 1-2 compensated: joint 3 not


def test_without_loads_nothing_changes() -> None:
    plain = solve(section4(Arm()))
    zeros = Arm(
        links=tuple(  # type: ignore[arg-type]
            dataclasses.replace(link, damping=0.0, friction=0.0) for link in Arm().links
        ),
        gravity=(0.0, 0.0),
    )
    again = solve(section4(zeros))
    assert plain.model_correction is None and again.model_correction is None
    assert not plain.arm_plan.passive_load
    for name in ("q", "q_dot", "q_ddot", "tau", "chi"):
        assert np.array_equal(getattr(plain.trajectory, name), getattr(again.trajectory, name))
    same, report = correct_plan(plain.arm_plan)
    assert same is plain.arm_plan and report.iterations == 0


def test_impossible_tilt_is_refused_with_advice() -> None:
    with pytest.raises(CorrectionFailedError) as info:
        solve(section4(tilted(80.0, -90.0)))
    assert "shorter duration" in str(info.value) and "less tilt" in str(info.value)
    assert info.value.argument == "arm"


def test_the_correction_is_in_the_cost_known_before_the_work() -> None:
    plain = estimate_cost(section4(Arm()))
    loaded = estimate_cost(section4(tilted(5.0, 0.0)))
    assert "model_correction" not in plain.factors
    assert loaded.factors["model_correction"] >= 1e6 and loaded.fields["model_correction"] == "arm"
    assert loaded.total - plain.total == loaded.factors["model_correction"]


def test_pointwise_and_vectorised_corrected_plans_agree() -> None:
    corrected = solve(section4(tilted(5.0, 0.0))).arm_plan
    times = np.union1d(corrected.chained.sample_times(20), corrected.chained.boundaries)
    vector = corrected.evaluate(times)
    fast = PointwiseArmPlan(corrected)
    for k, t in enumerate(times.tolist()):
        point = fast.evaluate(t)
        for name in ("xi", "xi_dot", "u", "chi", "chi_dot", "chi_ddot", "q", "q_dot", "tau"):
            expected = getattr(vector, name)
            scale = max(float(np.max(np.abs(expected))), 1.0)
            np.testing.assert_allclose(
                getattr(point, name), expected[k], rtol=0, atol=1e-11 * scale, err_msg=name
            )


def test_compiled_and_scipy_checks_of_a_corrected_plan_agree() -> None:
    corrected = solve(section4(damped(0.01))).arm_plan
    times = corrected.chained.sample_times(10)
    compiled = simulate_arm(corrected, times, backend="compiled")
    reference = simulate_arm(corrected, times, backend="scipy")
    assert compiled.success and reference.success
    np.testing.assert_allclose(compiled.q, reference.q, rtol=0, atol=1e-8)
    assert max(compiled.final_error_chi, reference.final_error_chi) <= LANDING


def test_compiled_q1_track_of_a_corrected_plan_agrees_with_numpy() -> None:
    corrected = solve(section4(tilted(5.0, -90.0))).arm_plan
    motion = corrected.chained
    assert isinstance(motion, CorrectedMotion)
    t, q1 = corrected.q1_track  # compiled (CorrectedMotion.track_angles)
    raw = corrected._motion_ik(t, corrected._task(t)[0])[:, 0]  # numpy, as for any motion
    q1_start = corrected.start_q[0] - corrected.q_offset[0]
    raw[0] += 2 * math.pi * round((q1_start - raw[0]) / (2 * math.pi))
    assert np.max(np.abs(np.unwrap(raw) - q1)) < 1e-12
    ends = np.array([0.0, motion.duration])
    sign = elbow_sign(corrected.elbow)
    found = motion.track_angles(corrected.arm.constants, sign, corrected.chart_rotation, ends)
    assert found is not None and found[1] == -1  # both ends within reach
    assert np.allclose(np.cos(found[0] - q1[[0, -1]]), 1.0)  # the same angles modulo 2 pi
