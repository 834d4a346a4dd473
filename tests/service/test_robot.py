"""The arm's URDF and MJCF (service/artefacts/robot.py), read by Pinocchio and MuJoCo:
their dynamics are the planner's (Appendix A, with the arm's damping and gravity)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio
import pytest

from planner import Arm, Link
from planner.arm.dynamics import bias_forces, forward_dynamics, joint_loads, mass_matrix
from service.artefacts.robot import JOINT_NAMES, TOOL_FRAME, arm_mjcf, arm_urdf

ODD = Arm(
    links=(
        Link(length=0.7, mass=2.3, com=0.31, inertia=0.11, damping=0.02),
        Link(length=0.55, mass=1.7, com=0.2, inertia=0.05, damping=0.01),
        Link(length=0.4, mass=0.45, com=0.17, inertia=0.006, damping=0.003),
    ),
    base=(-0.3, 0.25),
    gravity=(0.4, -0.85),
)
"""Unequal links, joint damping and a tilted plane."""
ARMS = pytest.mark.parametrize("arm", [Arm(), ODD], ids=["paper", "odd"])


def _states(count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-math.pi, math.pi, (count, 3))


@ARMS
def test_urdf_in_pinocchio_has_the_planners_mass_matrix(arm: Arm) -> None:
    model = pinocchio.buildModelFromXML(arm_urdf(arm))
    data = model.createData()
    assert [model.names[i] for i in range(1, model.njoints)] == list(JOINT_NAMES)
    worst = 0.0
    for q in _states(50, 1):
        m = pinocchio.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T  # crba fills the upper triangle
        worst = max(worst, float(np.abs(m - mass_matrix(arm, q)).max()))
    assert worst < 1e-12, worst
    # Coriolis and centrifugal terms too (Pinocchio's gravity is along -z, normal to the
    # plane, so it does no work here; URDF cannot carry the plane's gravity)
    rng = np.random.default_rng(2)
    for q in _states(20, 3):
        w = rng.uniform(-4.0, 4.0, 3)
        c = pinocchio.rnea(model, data, q, w, np.zeros(3))
        np.testing.assert_allclose(c, bias_forces(arm, q, w), rtol=0, atol=1e-11)
    # the plane's gravity, given to Pinocchio by hand, is the planner's g(q)
    model.gravity.linear = np.array([*arm.gravity, 0.0])
    for q in _states(20, 6):
        g = pinocchio.rnea(model, model.createData(), q, np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(g, joint_loads(arm, q, np.zeros(3)), rtol=0, atol=1e-12)
    # the tool frame is the centre of percussion: K from joint 3 along link 3
    q = np.array([0.4, -0.9, 1.3])
    pinocchio.framesForwardKinematics(model, data, q)
    tool = data.oMf[model.getFrameId(TOOL_FRAME)].translation
    l1, l2, k = arm.links[0].length, arm.links[1].length, arm.percussion
    expected = (
        np.array(arm.base)
        + l1 * np.array([math.cos(q[0]), math.sin(q[0])])
        + l2 * np.array([math.cos(q[0] + q[1]), math.sin(q[0] + q[1])])
        + k * np.array([math.cos(q.sum()), math.sin(q.sum())])
    )
    np.testing.assert_allclose(tool[:2], expected, rtol=0, atol=1e-14)


def test_urdf_marks_the_passive_joint_and_the_loads() -> None:
    root = ET.fromstring(arm_urdf(ODD))
    joints = {j.get("name"): j for j in root.iter("joint") if j.get("type") == "revolute"}
    assert list(joints) == list(JOINT_NAMES)
    efforts = [float(j.find("limit").get("effort")) for j in joints.values()]  # type: ignore[union-attr]
    assert efforts[2] == 0.0 and min(efforts[:2]) > 0.0
    damping = [float(j.find("dynamics").get("damping")) for j in joints.values()]  # type: ignore[union-attr]
    assert damping == [link.damping for link in ODD.links]
    assert "gravity" in arm_urdf(ODD) and "0.4, -0.85" in arm_urdf(ODD)  # said in a comment


@ARMS
def test_mjcf_in_mujoco_has_the_planners_dynamics(arm: Arm) -> None:
    """MuJoCo's q'' under random states and torques (its own damping and gravity from the
    MJCF) against the planner's forward dynamics; joint 3 has no motor."""
    model = mujoco.MjModel.from_xml_string(arm_mjcf(arm))
    assert model.nu == 2 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert [model.actuator(i).trnid[0] for i in range(2)] == [0, 1]
    data = mujoco.MjData(model)
    rng = np.random.default_rng(4)
    worst = 0.0
    for q in _states(100, 5):
        w = rng.uniform(-5.0, 5.0, 3)
        tau = rng.uniform(-20.0, 20.0, 2)
        data.qpos[:], data.qvel[:], data.ctrl[:] = q, w, tau
        mujoco.mj_forward(model, data)
        expected = forward_dynamics(arm, q, w, np.append(tau, 0.0))
        worst = max(worst, float(np.abs(data.qacc - expected).max() / (1 + np.abs(expected).max())))
    assert worst < 1e-10, worst
    mujoco.mj_kinematics(model, data)
    q = np.array(data.qpos)
    joint3 = data.xpos[model.body("link3").id][:2]
    along = arm.percussion * np.array([math.cos(q.sum()), math.sin(q.sum())])
    np.testing.assert_allclose(data.site(TOOL_FRAME).xpos[:2], joint3 + along, atol=1e-14)
