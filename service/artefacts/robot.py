"""The arm as a robot description: URDF (ROS, Pinocchio, Foxglove) and MJCF (MuJoCo).

Both describe the planner's arm (:class:`planner.Arm`) as a planar 3R chain in the plane
z = 0: links ``link1..link3`` on hinges ``joint1..joint3`` about z at relative angles
``q1, q2, q3`` (each link's frame at its joint, its x axis along the link; a joint's
origin is the previous link's length along x, joint 1's the arm's base), each link's
mass at ``com`` along x and its inertia about that centre as ``izz`` (``ixx = iyy =
izz``: they never enter the planar motion, and so the inertia is physically valid), a
``tool`` frame on link 3 at the centre of percussion ``K = (I3 + m3 d3^2) / (m3 d3)``
(the point the plan steers). Joint 3 is passive: no effort in the URDF (``<limit
effort="0"/>``), no motor in the MJCF. Joint damping and Coulomb friction are the
links' ``damping`` and ``friction`` (URDF ``<dynamics>``, MJCF ``damping`` and
``frictionloss``; the planner smooths Coulomb friction with ``tanh(q'/v_s)``, MuJoCo
treats ``frictionloss`` as a constraint, so the two agree only without it).

URDF has no gravity: the arm's in-plane gravity ``(gx, gy)`` is said in a comment only
(a URDF consumer applies its own, usually ``-9.81`` along z, which is normal to this
plane and does no work on the arm). MJCF carries it as ``option gravity="gx gy 0"``.
Numbers are written with ``repr``: they read back bit for bit.
"""

from __future__ import annotations

from planner import Arm

__all__ = ["JOINT_NAMES", "LINK_NAMES", "TOOL_FRAME", "arm_mjcf", "arm_urdf"]

JOINT_NAMES = ("joint1", "joint2", "joint3")
"""The joints, base to tool; joint 3 is passive."""
LINK_NAMES = ("link1", "link2", "link3")
"""The links, each moved by the joint of the same number."""
TOOL_FRAME = "tool"
"""The frame (URDF link on a fixed joint, MJCF site) at the centre of percussion."""
BASE_LINK = "base"
"""The URDF's root link (the task frame O-XY)."""
MJCF_TIMESTEP = 1e-4
"""MuJoCo's integration step in the MJCF, s: 0.1 ms, RK4 (change it to suit)."""


def _n(value: float) -> str:
    return repr(float(value))


def _origins(arm: Arm) -> tuple[tuple[float, float], ...]:
    """Each joint's origin in its parent's frame, m: the base, then the link lengths."""
    return (arm.base, (arm.links[0].length, 0.0), (arm.links[1].length, 0.0))


def arm_urdf(arm: Arm) -> str:
    """URDF of ``arm`` (module docstring): root link ``base``, revolute ``joint1..3``
    about z, links with ``<inertial>``, a fixed ``tool`` link at K on link 3."""
    gx, gy = arm.gravity
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="holoplan_arm">',
        "  <!-- holoplan planar 3R arm: relative joint angles q1, q2, q3 about z (rad);",
        "       each link's frame at its joint, x along the link; inertias about the",
        "       centre of mass (izz); joint 3 is passive (effort 0); the tool frame is",
        f"       the centre of percussion of link 3, K = {_n(arm.percussion)} m. -->",
        "  <!-- URDF cannot carry gravity: the plane's gravity of this arm is",
        f"       (gx, gy) = ({_n(gx)}, {_n(gy)}) m/s^2 in the base frame's x-y plane. -->",
        f'  <link name="{BASE_LINK}"/>',
    ]
    parents = (BASE_LINK, *LINK_NAMES[:2])
    for i, (link, origin) in enumerate(zip(arm.links, _origins(arm), strict=True)):
        izz = _n(link.inertia)
        parts += [
            f'  <link name="{LINK_NAMES[i]}">',
            "    <inertial>",
            f'      <origin xyz="{_n(link.com)} 0 0" rpy="0 0 0"/>',
            f'      <mass value="{_n(link.mass)}"/>',
            f'      <inertia ixx="{izz}" ixy="0" ixz="0" iyy="{izz}" iyz="0" izz="{izz}"/>',
            "    </inertial>",
            "    <visual>",
            f'      <origin xyz="{_n(link.length / 2)} 0 0" rpy="0 1.5707963267948966 0"/>',
            f'      <geometry><cylinder radius="0.02" length="{_n(link.length)}"/></geometry>',
            "    </visual>",
            "  </link>",
        ]
        passive = i == 2
        if passive:
            parts.append("  <!-- joint3 is passive: unactuated, no effort (tau3 = 0) -->")
        effort = "0" if passive else "1e6"
        parts += [
            f'  <joint name="{JOINT_NAMES[i]}" type="revolute">',
            f'    <parent link="{parents[i]}"/>',
            f'    <child link="{LINK_NAMES[i]}"/>',
            f'    <origin xyz="{_n(origin[0])} {_n(origin[1])} 0" rpy="0 0 0"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="-1e6" upper="1e6" effort="{effort}" velocity="1e6"/>',
            f'    <dynamics damping="{_n(link.damping)}" friction="{_n(link.friction)}"/>',
            "  </joint>",
        ]
    parts += [
        f'  <link name="{TOOL_FRAME}"/>',
        f'  <joint name="{TOOL_FRAME}_joint" type="fixed">',
        f'    <parent link="{LINK_NAMES[2]}"/>',
        f'    <child link="{TOOL_FRAME}"/>',
        f'    <origin xyz="{_n(arm.percussion)} 0 0" rpy="0 0 0"/>',
        "  </joint>",
        "</robot>",
        "",
    ]
    return "\n".join(parts)


def arm_mjcf(arm: Arm, *, timestep: float = MJCF_TIMESTEP) -> str:
    """MJCF of ``arm`` (module docstring): hinges ``joint1..3`` about z with the joints'
    damping, motors ``joint1``, ``joint2`` (unlimited, gear 1: ``ctrl`` is the torque,
    N m), gravity ``gx gy 0``, RK4 at ``timestep`` s, contacts off, a ``tool`` site at K."""
    gx, gy = arm.gravity
    bodies = []
    for i, (link, origin) in enumerate(zip(arm.links, _origins(arm), strict=True)):
        izz = _n(link.inertia)
        site = (
            f'{"  " * (i + 3)}<site name="{TOOL_FRAME}" pos="{_n(arm.percussion)} 0 0"'
            ' size="0.01"/>\n'
            if i == 2
            else ""
        )
        pad = "  " * (i + 2)
        bodies.append(
            f'{pad}<body name="{LINK_NAMES[i]}" pos="{_n(origin[0])} {_n(origin[1])} 0">\n'
            f'{pad}  <joint name="{JOINT_NAMES[i]}" type="hinge" axis="0 0 1"'
            f' damping="{_n(link.damping)}" frictionloss="{_n(link.friction)}"'
            ' armature="0" limited="false"/>\n'
            f'{pad}  <inertial pos="{_n(link.com)} 0 0" mass="{_n(link.mass)}"'
            f' diaginertia="{izz} {izz} {izz}"/>\n'
            f'{pad}  <geom type="capsule" fromto="0 0 0 {_n(link.length)} 0 0" size="0.02"'
            ' contype="0" conaffinity="0" mass="0"/>\n'
            f"{site}"
        )
    closing = "".join(f"{'  ' * (i + 2)}</body>\n" for i in reversed(range(3)))
    motors = "".join(
        f'    <motor name="{name}" joint="{name}" gear="1" ctrllimited="false"/>\n'
        for name in JOINT_NAMES[:2]
    )
    return (
        '<mujoco model="holoplan_arm">\n'
        "  <!-- holoplan planar 3R arm: relative joint angles about z (rad), inertias\n"
        "       about the centre of mass; joint3 is passive (no motor); the tool site is\n"
        f"       the centre of percussion of link 3, K = {_n(arm.percussion)} m. -->\n"
        '  <compiler angle="radian" inertiafromgeom="false"/>\n'
        f'  <option timestep="{_n(timestep)}" integrator="RK4" gravity="{_n(gx)} {_n(gy)} 0">\n'
        '    <flag contact="disable"/>\n'
        "  </option>\n"
        "  <worldbody>\n"
        f"{''.join(bodies)}{closing}"
        "  </worldbody>\n"
        "  <actuator>\n"
        f"{motors}"
        "  </actuator>\n"
        "</mujoco>\n"
    )
