"""The ROS 2 message definitions of a plan log's ROS 2 channels, as MCAP ``ros2msg``
schemas: a type's own fields, then each type it uses after a line of 80 ``=`` and
``MSG: <package>/<Type>`` (the concatenated form ``ros2 bag`` records and Foxglove,
``mcap_ros2`` and rosbag2 read). The fields are those of ROS 2 (Humble and later)
``builtin_interfaces``, ``std_msgs``, ``geometry_msgs``, ``sensor_msgs``,
``trajectory_msgs`` and ``tf2_msgs``, without their comments; CDR encodes a message by
its fields alone, so these give the same bytes as the commented originals.
"""

from __future__ import annotations

import functools

__all__ = [
    "JOINT_STATE",
    "JOINT_TRAJECTORY",
    "STRING",
    "TF_MESSAGE",
    "schema_text",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

_SEPARATOR = "=" * 80

_FIELDS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/String": "string data",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Transform": (
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation"
    ),
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort"
    ),
    "trajectory_msgs/JointTrajectoryPoint": (
        "float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\n"
        "float64[] effort\nbuiltin_interfaces/Duration time_from_start"
    ),
    "trajectory_msgs/JointTrajectory": (
        "std_msgs/Header header\nstring[] joint_names\n"
        "trajectory_msgs/JointTrajectoryPoint[] points"
    ),
}
"""Each type's fields, by its ``package/Type`` name."""


def _short(name: str) -> str:
    """``package/msg/Type`` as ``package/Type``."""
    package, *_, type_name = name.split("/")
    return f"{package}/{type_name}"


def _uses(name: str) -> list[str]:
    """The types ``name`` uses, depth first, each once, in order of first use."""
    found: list[str] = []

    def visit(type_name: str) -> None:
        for line in _FIELDS[type_name].splitlines():
            used = line.split()[0].removesuffix("[]")
            if "/" in used and used not in found:
                found.append(used)
                visit(used)

    visit(name)
    return found


@functools.cache
def schema_text(name: str) -> bytes:
    """The ``ros2msg`` schema of type ``name`` (``package/msg/Type``), UTF-8."""
    short = _short(name)
    parts = [_FIELDS[short]]
    for used in _uses(short):
        parts += [_SEPARATOR, f"MSG: {used}", _FIELDS[used]]
    return ("\n".join(parts) + "\n").encode()
