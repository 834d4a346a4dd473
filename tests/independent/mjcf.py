"""A MuJoCo model of the planner's arm, written from the Arm's parameters only.

Nothing here reads the planner's kinematics or dynamics: the MJCF is a planar chain of
three hinges about z (relative angles q1, q2, q3, as :mod:`planner.arm.manipulator`
defines them), each link a body with its mass at ``com`` along the link and its inertia
about that centre; MuJoCo derives ``M(q)``, ``c(q, q')``, gravity and damping itself.
The tool point is a site on link 3 at the centre of percussion ``K = (I3 + m3 d3^2) /
(m3 d3)`` of the *nominal* link 3 (the point the plan steers), and :func:`tool_pose` is
this file's own forward kinematics of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from planner import Arm

FloatArray = NDArray[np.float64]

TOOL_SITE = "tool"
"""Name of the site at the tool point on link 3."""

ACTUATED = ("j1", "j2")
"""Joints with a motor; joint 3 is passive."""


def percussion(arm: Arm) -> float:
    """``K = (I3 + m3 d3^2) / (m3 d3)`` of link 3, m (from the link's parameters)."""
    link3 = arm.links[2]
    return (link3.inertia + link3.mass * link3.com**2) / (link3.mass * link3.com)


def arm_mjcf(
    arm: Arm,
    *,
    damping: Sequence[float] | None = None,
    gravity: Sequence[float] | None = None,
    timestep: float,
    tool: float | None = None,
) -> str:
    """MJCF of the arm: three hinges about z, motors on joints 1 and 2 (unlimited),
    RK4, no contacts.

    Parameters
    ----------
    arm : Arm
        Lengths, masses, centres of mass (distance along the link from its joint),
        inertias about the centres of mass (kg m^2, about z) and base (m).
    damping : three floats, optional, N m s/rad
        Viscous friction at each joint (MuJoCo joint ``damping``); default the links'
        own ``damping`` (0 for a Link without that field).
    gravity : two floats, optional, m/s^2
        Gravity in the arm's plane (MuJoCo ``option gravity`` ``gx gy 0``); default the
        arm's own ``gravity`` ((0, 0) for an Arm without that field).
    timestep : float, s
        MuJoCo's integration step.
    tool : float, optional, m
        Distance of the tool site from joint 3 along link 3; default the arm's own
        centre of percussion (pass the nominal one for a perturbed arm).

    Returns
    -------
    str
        The MJCF document.

    Raises
    ------
    ValueError
        If a link has Coulomb friction (``friction > 0``): MuJoCo's ``frictionloss`` is a
        constraint, not a smooth law, so this builder does not stand in for it.
    """
    if any(getattr(link, "friction", 0.0) > 0.0 for link in arm.links):
        raise ValueError("Coulomb friction is not modelled by this MJCF builder")
    if damping is None:
        damping = [float(getattr(link, "damping", 0.0)) for link in arm.links]
    if gravity is None:
        gravity = tuple(getattr(arm, "gravity", (0.0, 0.0)))
    tool = percussion(arm) if tool is None else tool
    # Each body's frame sits at its joint, its x axis along the link; link 1's at the base.
    origins = (arm.base, (arm.links[0].length, 0.0), (arm.links[1].length, 0.0))
    bodies = []
    for i, link in enumerate(arm.links):
        # ixx and iyy never enter the planar dynamics (every hinge is about z); MuJoCo
        # wants A + B >= C of the principal inertias, so they equal izz.
        izz = link.inertia
        pos = f"{float(origins[i][0])!r} {float(origins[i][1])!r} 0"
        site = f'<site name="{TOOL_SITE}" pos="{tool!r} 0 0" size="0.01"/>' if i == 2 else ""
        bodies.append(
            f'<body name="link{i + 1}" pos="{pos}">'
            f'<joint name="j{i + 1}" type="hinge" axis="0 0 1" damping="{float(damping[i])!r}"'
            ' armature="0" frictionloss="0" limited="false"/>'
            f'<inertial pos="{link.com!r} 0 0" mass="{link.mass!r}"'
            f' diaginertia="{izz!r} {izz!r} {izz!r}"/>'
            f'<geom type="capsule" fromto="0 0 0 {link.length!r} 0 0" size="0.02"'
            ' contype="0" conaffinity="0" mass="0"/>'
            f"{site}"
        )
    chain = "".join(bodies) + "</body>" * 3
    motors = "".join(
        f'<motor name="{name}" joint="{name}" gear="1" ctrllimited="false"/>' for name in ACTUATED
    )
    return (
        '<mujoco model="holoplan_arm">'
        '<compiler angle="radian" inertiafromgeom="false"/>'
        f'<option timestep="{timestep!r}" integrator="RK4"'
        f' gravity="{float(gravity[0])!r} {float(gravity[1])!r} 0">'
        '<flag contact="disable"/></option>'
        f"<worldbody>{chain}</worldbody>"
        f"<actuator>{motors}</actuator>"
        "</mujoco>"
    )


def arm_model(
    arm: Arm,
    *,
    damping: Sequence[float] | None = None,
    gravity: Sequence[float] | None = None,
    timestep: float,
    tool: float | None = None,
) -> mujoco.MjModel:
    """The compiled :func:`arm_mjcf`."""
    return mujoco.MjModel.from_xml_string(
        arm_mjcf(arm, damping=damping, gravity=gravity, timestep=timestep, tool=tool)
    )


def tool_pose(arm: Arm, q: FloatArray, tool: float) -> FloatArray:
    """Pose ``(x, y, theta)`` (m, m, rad) of the point ``tool`` m along link 3, at joint
    angles ``q`` (3,), by this file's own forward kinematics."""
    l1, l2 = arm.links[0].length, arm.links[1].length
    a1 = q[0]
    a12 = q[0] + q[1]
    theta = a12 + q[2]
    x = arm.base[0] + l1 * math.cos(a1) + l2 * math.cos(a12) + tool * math.cos(theta)
    y = arm.base[1] + l1 * math.sin(a1) + l2 * math.sin(a12) + tool * math.sin(theta)
    return np.array([x, y, theta])


def wrapped(angle: float) -> float:
    """``angle`` in [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
