"""Motion checks: orientation margin, input jumps, arm margins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import plan
from planner.arm.arm_plan import TaskPose, plan_arm
from planner.arm.manipulator import Arm
from planner.options.checks import ARM_MARGIN_OK, arm_check, input_jumps, orientation_check


def test_orientation_margin_is_that_of_arctan_xi2() -> None:
    t = np.array([0.0, 1.0, 2.0])
    check = orientation_check(t, np.array([0.0, -3.0, 1.0]))
    assert check.ok
    assert check.min_margin == pytest.approx(math.pi / 2 - math.atan(3.0), rel=1e-15)
    assert check.min_margin_time == 1.0
    assert check.max_sec_theta == pytest.approx(math.sqrt(10.0), rel=1e-15)


def test_input_jumps_match_the_evaluated_inputs() -> None:
    p = plan([-0.325, 0, 0], [0.675, 0, 1], 3.0, form="48")
    jumps = input_jumps(p)
    assert [j.t for j in jumps] == [1.0, 2.0]
    for j in jumps:
        before = p.evaluate(np.nextafter(j.t, 0.0)).u[0]
        after = p.evaluate(j.t).u[0]
        assert after[0] - before[0] == pytest.approx(j.du1, rel=1e-9)
        assert after[1] - before[1] == pytest.approx(j.du2, abs=1e-9)
    # Form (42) starts and ends every segment with u2 = b w^2 cos: jumps at 2, 3, 4 s.
    smooth_p1 = plan([0, 0, 0], [1, 1, 1], 4.0)
    assert [j.t for j in input_jumps(smooth_p1)] == [2.0, 3.0, 4.0]


def test_arm_check_on_section4() -> None:
    p = plan_arm(Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48")
    check = arm_check(p.evaluate(p.chained.sample_times(200)))
    assert check.ok and check.min_arm_margin > ARM_MARGIN_OK
    assert check.min_arm_margin == pytest.approx(0.5724, abs=5e-4)
    assert check.peak_tau[0] > check.peak_tau[1] > 0
