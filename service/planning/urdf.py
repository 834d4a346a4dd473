"""The arm of a URDF: ``arm: {"urdf": "..."}`` as the planner's :class:`planner.Arm`.

The URDF is read with ``urdf_parser_py`` (the ROS project's parser, no ROS needed) after
``defusedxml`` has refused any DTD or entity. Accepted: a planar serial chain

    root --joint1--> link1 --joint2--> link2 --joint3--> link3 --fixed--> tip

of three ``revolute`` or ``continuous`` joints, all with ``<axis xyz="0 0 1"/>`` (the
task plane is the root frame's x-y plane, angles counter-clockwise about +z) and
``<origin rpy="0 0 0">`` (a rotation would be a joint offset), no ``<mimic>``:

- joint 1's origin ``(x, y, *)`` is the base; joints 2 and 3 sit at ``(L, 0, *)`` in the
  previous link's frame (an offset along z, a stacked link, is allowed): L is the length;
- link 3's length is the x of the one ``fixed`` joint from link 3 to a tip link (a tool
  frame), ``(L3, 0, *)``; no other fixed joint is accepted;
- joint 3 is the passive one, marked ``<limit effort="0" .../>``; joints 1 and 2 have a
  positive effort (or, continuous, no ``<limit>``);
- every link has an ``<inertial>``: ``mass``, a centre at ``(com, 0, *)`` in its frame
  (off the link's line is refused), ``izz`` about the centre (with an inertial ``rpy``,
  the zz of the rotated tensor, :func:`planner.planar_inertia`); ``<dynamics damping
  friction>`` of joint i are link i's.

Anything else is a :class:`~service.contract.ServiceError` 422 ``urdf_invalid`` whose
detail names the element and why, ``argument`` ``arm.urdf``.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from defusedxml import DefusedXmlException
from defusedxml.ElementTree import ParseError as DefusedParseError
from defusedxml.ElementTree import fromstring as defused_fromstring
from pydantic import ValidationError
from urdf_parser_py import urdf as urdf_model
from urdf_parser_py.xml_reflection import core as urdf_core

import planner
from service.contract import requests as rq
from service.contract.errors import ErrorCode, ServiceError, shorten
from service.planning import problems

__all__ = ["AXIS_TOLERANCE", "arm_from_urdf", "arm_spec_from_urdf"]

logger = logging.getLogger(__name__)
urdf_core.on_error = logger.debug  # the parser's warnings (unknown tags) print to stderr
AXIS_TOLERANCE = 1e-9
"""Largest accepted off-plane axis component, rotation (rad) and off-line offset (m)."""
ARGUMENT = "arm.urdf"
_MOVABLE = ("revolute", "continuous")


def _refuse(detail: str) -> ServiceError:
    return ServiceError(422, ErrorCode.urdf_invalid, shorten(detail), argument=ARGUMENT)


def _parse(text: str) -> Any:
    try:
        defused_fromstring(text, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as exc:
        raise _refuse(f"XML refused: {type(exc).__name__} (no DTD or entity is accepted)") from exc
    except (DefusedParseError, ValueError) as exc:
        raise _refuse(f"not well-formed XML: {exc}") from exc
    try:
        return urdf_model.URDF.from_xml_string(text.encode())
    except Exception as exc:  # the parser raises ParseError, ValueError, AssertionError...
        raise _refuse(f"not a URDF: {type(exc).__name__}: {exc}") from exc


def _zero(values: Any, what: str) -> None:
    if values is not None and not all(abs(float(v)) <= AXIS_TOLERANCE for v in values):
        raise _refuse(f"{what} must be 0 0 0 (got {' '.join(f'{float(v):g}' for v in values)})")


def _xyz(origin: Any, where: str) -> tuple[float, float, float]:
    if origin is None or origin.xyz is None:
        return 0.0, 0.0, 0.0
    x, y, z = (float(v) for v in origin.xyz)
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise _refuse(f"{where}: <origin xyz> = {x:g} {y:g} {z:g}: not finite")
    return x, y, z


def _chain(robot: Any) -> tuple[list[Any], Any]:
    """(the three movable joints from the root outwards, the fixed tip joint)."""
    movable = [j for j in robot.joints if j.type in _MOVABLE]
    others = [j for j in robot.joints if j.type not in (*_MOVABLE, "fixed")]
    if others:
        j = others[0]
        raise _refuse(f"joint '{j.name}': type '{j.type}'; only revolute or continuous joints")
    if len(movable) != 3:
        raise _refuse(f"<robot>: {len(movable)} revolute/continuous joints; exactly 3 needed")
    try:
        root = robot.get_root()
    except Exception as exc:
        raise _refuse(f"<robot>: links do not form one tree: {exc}") from exc
    children: dict[str, list[Any]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j)
    chain: list[Any] = []
    link = root
    for i in range(3):
        nxt = children.get(link, [])
        if len(nxt) != 1 or nxt[0].type not in _MOVABLE:
            raise _refuse(
                f"link '{link}': must have exactly one child joint, revolute or continuous "
                f"(joint {i + 1} of the chain; has {[j.name for j in nxt]})"
            )
        chain.append(nxt[0])
        link = nxt[0].child
    tip = children.get(link, [])
    if len(tip) != 1 or tip[0].type != "fixed":
        raise _refuse(
            f"link '{link}': needs exactly one fixed joint to a tip link (a tool frame at "
            f"(L3, 0, 0): link 3's length); has {[j.name for j in tip]}"
        )
    fixed = [j for j in robot.joints if j.type == "fixed" and j is not tip[0]]
    if fixed:
        raise _refuse(f"joint '{fixed[0].name}': fixed; only link 3's tip joint may be fixed")
    return chain, tip[0]


def _passive(joint: Any) -> bool:
    limit = joint.limit
    if limit is None or limit.effort is None:
        if joint.type == "revolute":
            raise _refuse(f"joint '{joint.name}': a revolute joint needs <limit effort=...>")
        return False
    effort = float(limit.effort)
    if not math.isfinite(effort) or effort < 0:
        raise _refuse(f"joint '{joint.name}': <limit effort> must be finite and >= 0")
    return effort == 0.0


def _link(robot: Any, joint: Any, length: float, index: int) -> rq.LinkSpec:
    link = robot.link_map[joint.child]
    where = f"link '{link.name}'"
    inertial = link.inertial
    if inertial is None or inertial.mass is None or inertial.inertia is None:
        raise _refuse(f"{where}: <inertial> with <mass> and <inertia> is required")
    com, off, _ = _xyz(inertial.origin, f"{where}: <inertial>")
    if abs(off) > AXIS_TOLERANCE:
        raise _refuse(
            f"{where}: <inertial><origin> y = {off:g} m: the centre of mass must lie on the "
            "link's line (its frame's x axis)"
        )
    k = inertial.inertia
    tensor = np.array(
        [[k.ixx, k.ixy, k.ixz], [k.ixy, k.iyy, k.iyz], [k.ixz, k.iyz, k.izz]], dtype=float
    )
    if not np.isfinite(tensor).all():
        raise _refuse(f"{where}: <inertial><inertia> is not finite")
    rpy = inertial.origin.rpy if inertial.origin is not None and inertial.origin.rpy else None
    if rpy is not None and not all(math.isfinite(float(v)) for v in rpy):
        raise _refuse(f"{where}: <inertial><origin rpy> is not finite")
    dynamics = joint.dynamics
    values = {
        "length": length,
        "mass": float(inertial.mass),
        "com": com,
        "inertia": planner.planar_inertia(tensor, rpy),
        "damping": float(dynamics.damping or 0.0) if dynamics is not None else 0.0,
        "friction": float(dynamics.friction or 0.0) if dynamics is not None else 0.0,
    }
    try:
        return rq.LinkSpec.model_validate(values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else "link"
        source = {
            "length": "the next joint's <origin> x",
            "mass": "<inertial><mass>",
            "com": "<inertial><origin> x",
            "inertia": "<inertial><inertia> izz",
            "damping": f"joint '{joint.name}' <dynamics damping>",
            "friction": f"joint '{joint.name}' <dynamics friction>",
        }.get(field, field)
        raise _refuse(
            f"{where} (link {index}): {source} = {values.get(field)!r}: {first['msg']}"
        ) from exc


def arm_spec_from_urdf(text: str, gravity: tuple[float, float] = (0.0, 0.0)) -> rq.ArmSpec:
    """The link-list arm spec of a URDF (see the module docstring for what is accepted).

    Raises :class:`~service.contract.ServiceError` 422 ``urdf_invalid``.
    """
    robot = _parse(text)
    chain, tip = _chain(robot)
    for i, joint in enumerate(chain):
        where = f"joint '{joint.name}'"
        if joint.mimic is not None:
            raise _refuse(f"{where}: <mimic> is not accepted (the chain's joints are free)")
        axis = [float(v) for v in (joint.axis if joint.axis is not None else (1.0, 0.0, 0.0))]
        if not all(
            abs(a - b) <= AXIS_TOLERANCE for a, b in zip(axis, (0.0, 0.0, 1.0), strict=True)
        ):
            raise _refuse(
                f"{where}: <axis xyz> = {' '.join(f'{a:g}' for a in axis)}; the arm is planar "
                "about +z: every joint's axis must be 0 0 1"
            )
        _zero(joint.origin.rpy if joint.origin is not None else None, f"{where}: <origin rpy>")
        if _passive(joint) != (i == 2):
            raise _refuse(
                f"{where}: "
                + (
                    'joint 3 (the last) must be passive: <limit effort="0"/>'
                    if i == 2
                    else f"joint {i + 1} is passive (effort 0); only the last joint may be"
                )
            )
    _zero(tip.origin.rpy if tip.origin is not None else None, f"joint '{tip.name}': <origin rpy>")
    lengths = []
    for joint in (*chain[1:], tip):
        x, y, _ = _xyz(joint.origin, f"joint '{joint.name}'")
        if abs(y) > AXIS_TOLERANCE:
            raise _refuse(
                f"joint '{joint.name}': <origin> y = {y:g} m: the next joint must lie on the "
                "previous link's x axis, at (L, 0, z)"
            )
        lengths.append(x)
    bx, by, _ = _xyz(chain[0].origin, f"joint '{chain[0].name}'")
    links = [_link(robot, joint, lengths[i], i + 1) for i, joint in enumerate(chain)]
    try:
        return rq.ArmSpec(links=links, base=[bx, by], gravity=list(gravity))
    except ValidationError as exc:
        raise _refuse(
            f"joint '{chain[0].name}': <origin> base ({bx:g}, {by:g}) m: {exc.errors()[0]['msg']}"
        ) from exc


def arm_from_urdf(text: str, gravity: tuple[float, float] = (0.0, 0.0)) -> planner.Arm:
    """The planner's arm of a URDF (:func:`arm_spec_from_urdf`)."""
    return problems.arm(arm_spec_from_urdf(text, gravity))
