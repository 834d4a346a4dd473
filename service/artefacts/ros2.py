"""The ROS 2 channels of an arm plan's log (CDR messages, ``ros2msg`` schemas), so that
``ros2 bag play`` replays the plan and Foxglove's 3D panel draws the robot from its URDF:

* ``/joint_states`` (``sensor_msgs/msg/JointState``) at every sample: joints
  ``joint1..joint3``, position q, velocity q' (rad, rad/s), effort (tau1, tau2, 0) N m
  (joint 3 is passive: no drive torque; the residual is on ``/torques``);
* ``/tf`` (``tf2_msgs/msg/TFMessage``) at every sample: ``base -> link1 -> link2 ->
  link3``, each a rotation about z by its joint angle at the joint's origin (the URDF's);
* once at time 0: ``/robot_description`` (``std_msgs/msg/String``, the arm's URDF of
  service.artefacts.robot), ``/tf_static`` (``world -> base``, identity: ``/scene``'s
  frame; ``link3 -> tool`` at the centre of percussion) and ``/joint_trajectory``
  (``trajectory_msgs/msg/JointTrajectory``: every sample as a point, positions,
  velocities, accelerations, effort, time_from_start = t).

Header stamps are the samples' log times (t = 0 at the plan's start; docs/mcap.md,
"Times"). The messages are encoded by mcap-ros2-support: each message type's bytes are
laid out once by its encoder with a distinct marker in every number (the *layout*), and
a log's messages are that layout with the numbers written in by numpy, a block of
samples at a time (the tests compare them with the encoder's, message by message).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap_ros2._dynamic import serialize_dynamic
from numpy.typing import NDArray

from planner import Arm, joint_quaternions
from service.artefacts.channel import NS_PER_S, BinaryChannel, log_times
from service.artefacts.robot import BASE_LINK, JOINT_NAMES, LINK_NAMES, TOOL_FRAME, arm_urdf
from service.artefacts.ros2_schemas import (
    JOINT_STATE,
    JOINT_TRAJECTORY,
    STRING,
    TF_MESSAGE,
    schema_text,
)
from service.artefacts.scene import SCENE_FRAME_ID

__all__ = [
    "JOINT_STATES_TOPIC",
    "JOINT_TRAJECTORY_TOPIC",
    "ROBOT_DESCRIPTION_TOPIC",
    "TF_STATIC_TOPIC",
    "TF_TOPIC",
    "arm_channels",
    "encoder",
]

JOINT_STATES_TOPIC = "/joint_states"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
JOINT_TRAJECTORY_TOPIC = "/joint_trajectory"

MAX_STAMP_S = 2**31 - 1
"""Largest header stamp, s: ``builtin_interfaces/Time.sec`` is an int32."""

LATCHED_QOS = (
    "- history: 1\n"
    "  depth: 1\n"
    "  reliability: 1\n"
    "  durability: 1\n"
    "  deadline:\n    sec: 0\n    nsec: 0\n"
    "  lifespan:\n    sec: 0\n    nsec: 0\n"
    "  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n"
    "  avoid_ros_namespace_conventions: false\n"
)
"""``offered_qos_profiles`` of ``/tf_static`` and ``/robot_description``, as rosbag2
records it: keep last 1, reliable, transient local (a late subscriber such as
robot_state_publisher's gets the one message), default durations."""

Encoder = Callable[[Any], bytes]


@functools.cache
def encoder(name: str) -> Encoder:
    """mcap-ros2-support's CDR encoder of type ``name`` (``package/msg/Type``) from our
    schema (service.artefacts.ros2_schemas): a message (nested dicts) to its bytes."""
    encoders: dict[str, Encoder] = serialize_dynamic(name, schema_text(name).decode())
    return encoders[name]


class _Markers:
    """Distinct numbers to put in a message, so that each one's bytes are found once in
    its encoding: floats (float64) and integers (int32 or uint32), in the order taken."""

    def __init__(self) -> None:
        self.floats: list[float] = []
        self.ints: list[int] = []

    def f(self) -> float:
        value = -1.234567890123e-250 * (1.0 + len(self.floats) * 2.0**-20)
        self.floats.append(value)
        return value

    def i(self) -> int:
        value = 0x2345_6701 + 0x0101 * len(self.ints)
        self.ints.append(value)
        return value


@dataclass(frozen=True)
class _Layout:
    """A message's bytes with every marked number zeroed, and where each number goes:
    ``floats`` (float64) and ``ints`` (32-bit) byte offsets, in marking order."""

    template: bytes
    floats: tuple[int, ...]
    ints: tuple[int, ...]


def _layout(name: str, message: Callable[[_Markers], Any]) -> _Layout:
    """The layout of type ``name``'s message ``message(markers)``, encoded once."""
    markers = _Markers()
    data = bytearray(encoder(name)(message(markers)))
    found: list[list[int]] = [[], []]
    for kind, values, fmt in ((0, markers.floats, "<d"), (1, markers.ints, "<I")):
        for value in values:
            pattern = struct.pack(fmt, value)
            offset = data.find(pattern)
            if offset < 0 or data.find(pattern, offset + 1) >= 0:
                raise AssertionError(f"{name}: marker {value!r} not found once")
            found[kind].append(offset)
            data[offset : offset + len(pattern)] = bytes(len(pattern))
    return _Layout(bytes(data), tuple(found[0]), tuple(found[1]))


def _stamp(m: _Markers) -> dict[str, int]:
    return {"sec": m.i(), "nanosec": m.i()}


def _transform(m: _Markers, parent: str, child: str) -> dict[str, Any]:
    return {
        "header": {"stamp": _stamp(m), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": {"x": m.f(), "y": m.f(), "z": m.f()},
            "rotation": {"x": m.f(), "y": m.f(), "z": m.f(), "w": m.f()},
        },
    }


_LINK_FRAMES = tuple(zip((BASE_LINK, *LINK_NAMES[:2]), LINK_NAMES, strict=True))
"""``/tf``'s (parent, child) pairs: each link in its parent, by its joint."""
_STATIC_FRAMES = ((SCENE_FRAME_ID, BASE_LINK), (LINK_NAMES[2], TOOL_FRAME))
"""``/tf_static``'s (parent, child) pairs."""


@functools.cache
def _joint_state_layout() -> _Layout:
    return _layout(
        JOINT_STATE,
        lambda m: {
            "header": {"stamp": _stamp(m), "frame_id": ""},
            "name": list(JOINT_NAMES),
            "position": [m.f() for _ in range(3)],
            "velocity": [m.f() for _ in range(3)],
            "effort": [m.f() for _ in range(3)],
        },
    )


@functools.cache
def _tf_layout(frames: tuple[tuple[str, str], ...]) -> _Layout:
    return _layout(
        TF_MESSAGE,
        lambda m: {"transforms": [_transform(m, parent, child) for parent, child in frames]},
    )


def _point(m: _Markers) -> dict[str, Any]:
    return {
        "positions": [m.f() for _ in range(3)],
        "velocities": [m.f() for _ in range(3)],
        "accelerations": [m.f() for _ in range(3)],
        "effort": [m.f() for _ in range(3)],
        "time_from_start": _stamp(m),
    }


def _trajectory(m: _Markers, points: int) -> dict[str, Any]:
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": list(JOINT_NAMES),
        "points": [_point(m) for _ in range(points)],
    }


def _times(t: NDArray[np.float64]) -> tuple[NDArray[np.int32], NDArray[np.uint32]]:
    """``builtin_interfaces/Time`` of sample times ``t`` (s): sec, nanosec of the log
    time ``round(t * 1e9)`` ns (the messages' log time)."""
    if t.size and float(t.max()) > MAX_STAMP_S:
        raise ValueError(f"t: ROS 2 stamps reach {MAX_STAMP_S} s (int32 sec)")
    sec, nanosec = np.divmod(log_times(t), np.uint64(NS_PER_S))
    return sec.astype(np.int32), nanosec.astype(np.uint32)


def _fields(
    layout: _Layout, floats: list[NDArray[np.float64]], ints: list[NDArray[Any]]
) -> list[tuple[int, str, NDArray[Any]]]:
    """The layout's offsets with the values of each number, per sample."""
    if len(floats) != len(layout.floats) or len(ints) != len(layout.ints):
        raise AssertionError("values do not match the layout")
    return [(o, "<f8", v) for o, v in zip(layout.floats, floats, strict=True)] + [
        (o, "<i4" if v.dtype == np.int32 else "<u4", v)
        for o, v in zip(layout.ints, ints, strict=True)
    ]


def _trajectory_of(points: int) -> _Layout:
    """The layout of a trajectory of ``points`` points."""
    return _layout(JOINT_TRAJECTORY, lambda m: _trajectory(m, points))


@functools.cache
def _trajectory_layout() -> tuple[_Layout, _Layout]:
    """The layouts of a 1- and a 2-point trajectory.

    CDR aligns a float64 to 8 bytes, so the first point, which follows the head at a
    4 mod 8 offset, is laid out without padding and every later one (at 0 mod 8) with
    4 bytes of it before each array's numbers: a trajectory is the 1-point message (the
    points' count changed) and then copies of the 2-point message's second point. A
    3-point encoding checks that the points repeat from the second on.
    """
    one, two, three = (_trajectory_of(points) for points in (1, 2, 3))
    stride = len(two.template) - len(one.template)
    if (
        stride % 8
        or len(three.template) != len(two.template) + stride
        or three.template[len(two.template) :] != two.template[len(one.template) :]
        or any(
            c - b != stride
            for b, c in zip(
                two.floats[12:] + two.ints[2:], three.floats[24:] + three.ints[4:], strict=True
            )
        )
    ):
        raise AssertionError("JointTrajectory points do not repeat from the second on")
    return one, two


def joint_trajectory_message(
    t: NDArray[np.float64],
    q: NDArray[np.float64],
    q_dot: NDArray[np.float64],
    q_ddot: NDArray[np.float64],
    effort: NDArray[np.float64],
) -> bytes:
    """The CDR bytes of ``/joint_trajectory``: one point per sample (arrays (N, 3),
    N >= 1; time_from_start = t)."""
    one, two = _trajectory_layout()
    n = t.size
    sec, nanosec = _times(t)
    columns = [q, q_dot, q_ddot, effort]
    head = len(one.template)
    first = np.frombuffer(one.template, dtype=np.uint8).copy()
    # The points' count, a uint32 just before point 0 (its positions' count first).
    count_at = min(one.floats + one.ints) - 4 - 4
    first[count_at : count_at + 4] = np.frombuffer(struct.pack("<I", n), dtype=np.uint8)
    rows = np.tile(np.frombuffer(two.template[head:], dtype=np.uint8), (n - 1, 1))
    for k in range(12):
        values = np.ascontiguousarray(columns[k // 3][:, k % 3], dtype="<f8")
        first[one.floats[k] : one.floats[k] + 8] = values[:1].view(np.uint8)
        at = two.floats[12 + k] - head
        rows[:, at : at + 8] = values[1:].view(np.uint8).reshape(n - 1, 8)
    for k, values in enumerate((sec, nanosec)):
        first[one.ints[k] : one.ints[k] + 4] = values[:1].view(np.uint8)
        at = two.ints[2 + k] - head
        rows[:, at : at + 4] = np.ascontiguousarray(values[1:]).view(np.uint8).reshape(n - 1, 4)
    return first.tobytes() + rows.tobytes()


def arm_channels(
    arm: Arm,
    t: NDArray[np.float64],
    q: NDArray[np.float64],
    q_dot: NDArray[np.float64],
    q_ddot: NDArray[np.float64],
    tau: NDArray[np.float64],
) -> tuple[list[BinaryChannel], list[BinaryChannel]]:
    """The ROS 2 channels of the arm's motion at times ``t`` (N,) s: joint angles ``q``,
    rates, accelerations (N, 3) rad, rad/s, rad/s^2 and torques ``tau`` (N, 2 or 3) N m
    (tau1, tau2 used). Those at every sample (``/joint_states``, ``/tf``), and those
    once at time 0 (``/robot_description``, ``/tf_static``, ``/joint_trajectory``)."""
    n = t.size
    sec, nanosec = _times(t)
    effort = np.column_stack([tau[:, 0], tau[:, 1], np.zeros(n)])
    joint_state = BinaryChannel(
        topic=JOINT_STATES_TOPIC,
        schema_name=JOINT_STATE,
        schema=schema_text(JOINT_STATE),
        template=_joint_state_layout().template,
        fields=_fields(
            _joint_state_layout(),
            [q[:, 0], q[:, 1], q[:, 2], q_dot[:, 0], q_dot[:, 1], q_dot[:, 2], *effort.T],
            [sec, nanosec],
        ),
    )
    origins = [np.full(n, arm.base[0]), np.full(n, arm.base[1])]
    rotations = joint_quaternions(q)
    floats: list[NDArray[np.float64]] = []
    for i in range(3):
        x, y = origins if i == 0 else [np.full(n, arm.links[i - 1].length), np.zeros(n)]
        floats += [x, y, np.zeros(n), *rotations[:, i].T]
    tf_layout = _tf_layout(_LINK_FRAMES)
    tf = BinaryChannel(
        topic=TF_TOPIC,
        schema_name=TF_MESSAGE,
        schema=schema_text(TF_MESSAGE),
        template=tf_layout.template,
        fields=_fields(tf_layout, floats, [sec, nanosec] * 3),
    )
    static: list[BinaryChannel] = [
        _once(
            ROBOT_DESCRIPTION_TOPIC,
            STRING,
            encoder(STRING)({"data": arm_urdf(arm)}),
            latched=True,
        ),
        _once(TF_STATIC_TOPIC, TF_MESSAGE, _static_transforms(arm), latched=True),
        _once(
            JOINT_TRAJECTORY_TOPIC,
            JOINT_TRAJECTORY,
            joint_trajectory_message(t, q, q_dot, q_ddot, effort),
        ),
    ]
    return [joint_state, tf], static


def _static_transforms(arm: Arm) -> bytes:
    """``/tf_static``: ``world -> base`` (identity) and ``link3 -> tool`` (K along x)."""
    poses = {(SCENE_FRAME_ID, BASE_LINK): 0.0, (LINK_NAMES[2], TOOL_FRAME): arm.percussion}
    return encoder(TF_MESSAGE)(
        {
            "transforms": [
                {
                    "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": parent},
                    "child_frame_id": child,
                    "transform": {
                        "translation": {"x": poses[parent, child], "y": 0.0, "z": 0.0},
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                }
                for parent, child in _STATIC_FRAMES
            ]
        }
    )


def _once(topic: str, name: str, message: bytes, *, latched: bool = False) -> BinaryChannel:
    """A channel of one message, ``message``, on a time base of one time (0)."""
    return BinaryChannel(
        topic=topic,
        schema_name=name,
        schema=schema_text(name),
        template=message,
        fields=(),
        metadata=(("offered_qos_profiles", LATCHED_QOS),) if latched else (),
    )
