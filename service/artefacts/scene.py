"""Channel ``/scene`` of a plan log: a ``foxglove.SceneUpdate`` per sample drawing the
planar arm (a line strip through its points, a sphere at each) and the obstacles'
outlines in frame ``world``, with the vendored official schema. See docs/mcap.md.
"""

from __future__ import annotations

import functools
import importlib.resources
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.artefacts.channel import (
    FLOAT_MARKER,
    INT_MARKER,
    Channel,
    check_finite,
    message_pieces,
)

SCENE_TOPIC = "/scene"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
SCENE_FRAME_ID = "world"
SCENE_ENTITY_ID = "arm"
LINE_THICKNESS = 0.02
"""Width of the drawn links, m."""
JOINT_DIAMETER = 0.05
"""Diameter of the spheres drawn at the arm's points, m."""
LINK_COLOR = {"r": 0.2, "g": 0.45, "b": 0.85, "a": 1.0}
JOINT_COLOR = {"r": 0.95, "g": 0.55, "b": 0.1, "a": 1.0}
OBSTACLE_COLOR = {"r": 0.85, "g": 0.15, "b": 0.15, "a": 1.0}
OBSTACLE_ENTITY_ID = "obstacles"
IDENTITY_ORIENTATION = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

_SCHEMA_PACKAGE = "service.artefacts"
_SCHEMA_DIR = "foxglove_schemas"
_SCENE_SCHEMA_FILE = "SceneUpdate.json"


def scene_channel(
    arm_points: NDArray[np.float64], n: int, outlines: Sequence[NDArray[np.float64]] = ()
) -> Channel:
    """Channel ``/scene`` of the arm at ``n`` samples (``arm_points``, shape (n, K, 2),
    m) among the closed ``outlines`` (shape (M_j, 2), m), checked."""
    points = np.asarray(arm_points, dtype=np.float64)
    if points.ndim != 3 or points.shape[0] != n or points.shape[1] < 1 or points.shape[2] != 2:
        raise ValueError(f"arm_points: expected shape ({n}, K, 2) with K >= 1, got {points.shape}")
    check_finite(points, "arm_points")
    k = points.shape[1]
    drawn = tuple(_outline_points(outline, j) for j, outline in enumerate(outlines))
    # Each sample's (x, y) pairs, flattened, written once and used twice: for the
    # spheres, then for the line.
    flat = points.reshape(n, 2 * k)
    return Channel(
        topic=SCENE_TOPIC,
        schema_name=SCENE_SCHEMA_NAME,
        schema=_scene_update_schema(),
        pieces=_scene_pieces(k, drawn),
        columns=[flat[:, j] for j in range(2 * k)],
        slots=(*range(2 * k), *range(2 * k)),
    )


def _outline_points(outline: NDArray[np.float64], k: int) -> bytes:
    """A valid outline's points, (x, y) after (x, y), as float64 bytes: a cache key that
    tells -0.0 from 0.0 (which json writes differently)."""
    points = np.asarray(outline, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] < 3 or points.shape[1] != 2:
        raise ValueError(f"outlines[{k}]: expected shape (M, 2) with M >= 3")
    check_finite(points, f"outlines[{k}]")
    return points.tobytes()


@functools.lru_cache(maxsize=64)
def _scene_pieces(k: int, outlines: tuple[bytes, ...]) -> tuple[bytes, ...]:
    """The message pieces of ``/scene`` for an arm of ``k`` points among these outlines
    (``_outline_points``): the same for every log of such an arm among such obstacles,
    so made once."""
    position = {"x": FLOAT_MARKER, "y": FLOAT_MARKER, "z": 0.0}
    line = {
        "type": 0,  # LINE_STRIP
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": IDENTITY_ORIENTATION},
        "thickness": LINE_THICKNESS,
        "scale_invariant": False,
        "points": [position] * k,
        "color": LINK_COLOR,
        "colors": [],
        "indices": [],
    }
    sphere = {
        "pose": {"position": position, "orientation": IDENTITY_ORIENTATION},
        "size": {"x": JOINT_DIAMETER, "y": JOINT_DIAMETER, "z": JOINT_DIAMETER},
        "color": JOINT_COLOR,
    }
    # The official schema marks every field required: unused primitive lists are empty.
    entity = {
        "timestamp": {"sec": INT_MARKER, "nsec": INT_MARKER},
        "frame_id": SCENE_FRAME_ID,
        "id": SCENE_ENTITY_ID,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [sphere] * k,
        "cylinders": [],
        "lines": [line],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    entities = [entity]
    if outlines:
        points = [np.frombuffer(outline, dtype=np.float64).reshape(-1, 2) for outline in outlines]
        entities.append(_outline_entity([p.tolist() for p in points]))
    message = {"deletions": [], "entities": entities}
    return message_pieces(message, 4 * k)


def _outline_entity(outlines: Sequence[list[list[float]]]) -> dict[str, Any]:
    """Entity ``obstacles``: one LINE_LOOP per outline, the same in every message.

    Its timestamp is fixed at 0: the entity does not move, and the message's markers
    (the arm's values) must stay in the arm entity.
    """
    lines = [
        {
            "type": 1,  # LINE_LOOP
            "pose": {
                "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                "orientation": IDENTITY_ORIENTATION,
            },
            "thickness": LINE_THICKNESS,
            "scale_invariant": False,
            "points": [{"x": x, "y": y, "z": 0.0} for x, y in points],
            "color": OBSTACLE_COLOR,
            "colors": [],
            "indices": [],
        }
        for points in outlines
    ]
    return {
        "timestamp": {"sec": 0, "nsec": 0},
        "frame_id": SCENE_FRAME_ID,
        "id": OBSTACLE_ENTITY_ID,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": [],
    }


@functools.cache
def _scene_update_schema() -> bytes:
    """The vendored official ``foxglove.SceneUpdate`` JSON schema, as shipped."""
    resource = importlib.resources.files(_SCHEMA_PACKAGE) / _SCHEMA_DIR / _SCENE_SCHEMA_FILE
    return resource.read_bytes()
