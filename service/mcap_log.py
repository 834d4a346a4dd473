"""Deterministic MCAP logs of a planned motion, readable by Foxglove and Lichtblick.

:func:`write_plan_log` turns sampled plan signals into the bytes of one MCAP file:

* one channel per topic of ``series`` (``/inputs``, ``/joints``, ...), with a flat JSON
  schema named ``holoplan.<TopicName>`` and one JSON message per sample;
* optionally ``/scene``: a ``foxglove.SceneUpdate`` per sample drawing the planar arm
  (a line strip through its points, a sphere at each) in frame ``world``;
* the plan summary as metadata record ``plan`` and the request as attachment
  ``request.json``.

The 3D panel needs no ``foxglove.FrameTransforms`` for this: it creates a coordinate
frame for every ``frame_id`` it sees in a SceneUpdate, and with only ``world`` known
that frame is the root and the one displayed.

Determinism: the same inputs give byte-identical output. Nothing in the file depends
on the clock (the attachment's times are 0), the header's ``library`` field is fixed
here instead of the mcap default that embeds the mcap version, metadata keys are
sorted, and chunks are compressed with zstd, which has no timestamps or randomness
(the bytes can change only with the zstandard library's version).

``service/foxglove_schemas/SceneUpdate.json`` is the official schema of npm
``@foxglove/schemas`` 2.1.0 (``require("@foxglove/schemas/jsonschema").SceneUpdate``
written as ``JSON.stringify(schema, null, 2)``: this release ships the schemas as
JavaScript, no longer as a ``jsonschema/`` folder); ``LICENSE`` beside it is Foxglove's
MIT licence as shipped in the package's earlier releases.
"""

from __future__ import annotations

import functools
import importlib.resources
import io
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
LIBRARY = "holoplan"
"""MCAP header ``library``: fixed, so the file does not change with the mcap version."""
COMPRESSION = CompressionType.ZSTD
"""Chunk compression: deterministic, the MCAP default, and read by every MCAP reader."""
CHUNK_SIZE = 1024 * 1024
"""Bytes of uncompressed records per chunk (the mcap default)."""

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
IDENTITY_ORIENTATION = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

METADATA_NAME = "plan"
REQUEST_ATTACHMENT = "request.json"
REQUEST_MEDIA_TYPE = "application/json"

NS_PER_S = 1_000_000_000
MAX_LOG_TIME_S = 1.8e10
"""Largest sample time, s: its nanoseconds stay below 2**64 (uint64 log time)."""

_SCHEMA_PACKAGE = "service"
_SCHEMA_DIR = "foxglove_schemas"
_SCENE_SCHEMA_FILE = "SceneUpdate.json"

_TOPIC = re.compile(r"(/[a-z][a-z0-9_]*)+")
_FIELD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_TIMESTAMP_FIELD = "timestamp"

# Message templates are the json.dumps text of a message whose values are these
# markers, with each marker's quoted form swapped for a printf conversion: %d for
# integers, %r for floats (float.__repr__, the shortest text that round-trips and
# exactly what json.dumps writes). No other '%' can occur: names are restricted above.
_INT = "\x00int\x00"
_FLOAT = "\x00float\x00"
_MARKERS = {json.dumps(_INT): "%d", json.dumps(_FLOAT): "%r"}

_TIME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": NS_PER_S - 1},
    },
    "required": ["sec", "nsec"],
}


def write_plan_log(
    *,
    request: Mapping[str, Any],
    metadata: Mapping[str, str],
    t: NDArray[np.float64],
    series: Mapping[str, Mapping[str, NDArray[np.float64]]],
    arm_points: NDArray[np.float64] | None = None,
) -> bytes:
    """Encode sampled plan signals as an MCAP file.

    Parameters
    ----------
    request : mapping
        The plan request, JSON-serialisable; stored as attachment ``request.json`` in
        canonical JSON (sorted keys, compact separators).
    metadata : mapping of str to str
        Plan summary, stored as the metadata record ``plan`` (keys sorted).
    t : ndarray, shape (N,), s
        Sample times from 0, non-decreasing, N >= 1. Each becomes the log and publish
        time ``round(t * 1e9)`` ns of that sample's messages.
    series : mapping of topic to (mapping of field to ndarray, shape (N,))
        One channel per topic (``"/joints"``: lower-case ``/``-separated words), in the
        given order; fields are identifiers other than ``timestamp``, each a JSON
        number in every message, beside ``timestamp`` ``{"sec", "nsec"}``.
    arm_points : ndarray, shape (N, K, 2), m, optional
        Planar points of the arm at each sample (base, joints, link-3 tip, ...); when
        given, channel ``/scene`` carries one ``foxglove.SceneUpdate`` per sample.

    Returns
    -------
    bytes
        The MCAP file: chunked, zstd-compressed, indexed; the same for the same inputs.

    Raises
    ------
    ValueError
        A shape is wrong, a name is not allowed, ``t`` decreases, or any value is NaN
        or infinite (JSON has no such numbers; Foxglove's parser rejects them), in the
        arrays or in ``request``.
    TypeError
        ``metadata`` is not str to str, or ``request`` is not JSON-serialisable.
    """
    times = _times(t)
    n = times.size
    channels = [_series_channel(topic, fields, n) for topic, fields in series.items()]
    names = [channel.schema_name for channel in channels]
    if len(set(names)) != len(names):
        raise ValueError(f"series: topics {list(series)} give clashing schema names {names}")
    if arm_points is not None:
        if SCENE_TOPIC in series:
            raise ValueError(f"series: topic {SCENE_TOPIC!r} is reserved for arm_points")
        channels.append(_scene_channel(arm_points, n))
    request_bytes = _canonical_json(request, "request").encode()
    plan_metadata = _metadata(metadata)

    ns = np.rint(times * NS_PER_S).astype(np.uint64)
    log_times: list[int] = ns.tolist()
    secs: list[int] = (ns // NS_PER_S).tolist()
    nsecs: list[int] = (ns % NS_PER_S).tolist()

    stream = io.BytesIO()
    writer = Writer(
        stream,
        chunk_size=CHUNK_SIZE,
        compression=COMPRESSION,
        enable_crcs=True,
        enable_data_crcs=True,
    )
    writer.start(profile="", library=LIBRARY)
    writer.add_attachment(
        create_time=0,
        log_time=0,
        name=REQUEST_ATTACHMENT,
        media_type=REQUEST_MEDIA_TYPE,
        data=request_bytes,
    )
    writer.add_metadata(METADATA_NAME, plan_metadata)
    payloads: list[list[bytes]] = []
    ids: list[int] = []
    for channel in channels:
        schema_id = writer.register_schema(
            name=channel.schema_name, encoding=SCHEMA_ENCODING, data=channel.schema
        )
        ids.append(
            writer.register_channel(
                topic=channel.topic,
                message_encoding=MESSAGE_ENCODING,
                schema_id=schema_id,
                metadata={},
            )
        )
        payloads.append(channel.messages(secs, nsecs))
    # Samples in time order, channels in registration order within a sample, so that
    # streaming readers see the file in log-time order.
    for i, log_time in enumerate(log_times):
        for channel_id, data in zip(ids, payloads, strict=True):
            writer.add_message(
                channel_id=channel_id,
                log_time=log_time,
                data=data[i],
                publish_time=log_time,
                sequence=i,
            )
    writer.finish()  # type: ignore[no-untyped-call]
    return stream.getvalue()


@dataclass(frozen=True)
class _Channel:
    """One channel to write: its topic, schema, and its messages as a printf template
    (``timestamp`` sec and nsec first, then the floats) with one column per float."""

    topic: str
    schema_name: str
    schema: bytes
    template: str
    columns: Sequence[list[float]]

    def messages(self, secs: list[int], nsecs: list[int]) -> list[bytes]:
        """Every sample's JSON message, encoded."""
        template = self.template
        return [(template % row).encode() for row in zip(secs, nsecs, *self.columns, strict=True)]


def _times(t: NDArray[np.float64]) -> NDArray[np.float64]:
    times = np.asarray(t, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"t: expected shape (N,) with N >= 1, got {times.shape}")
    _check_finite(times, "t")
    if times[0] < 0.0 or times[-1] > MAX_LOG_TIME_S:
        raise ValueError(f"t: expected times in [0, {MAX_LOG_TIME_S:g}] s")
    if np.any(np.diff(times) < 0.0):
        raise ValueError("t: expected non-decreasing times")
    return times


def _series_channel(topic: str, fields: Mapping[str, NDArray[np.float64]], n: int) -> _Channel:
    if _TOPIC.fullmatch(topic) is None:
        raise ValueError(
            f"series: topic {topic!r} is not lower-case '/'-separated words like '/task_state'"
        )
    if not fields:
        raise ValueError(f"series[{topic!r}]: expected at least one field")
    columns: list[list[float]] = []
    for field, values in fields.items():
        where = f"series[{topic!r}][{field!r}]"
        if _FIELD.fullmatch(field) is None or field == _TIMESTAMP_FIELD:
            raise ValueError(f"{where}: field names are identifiers other than 'timestamp'")
        array = np.asarray(values, dtype=np.float64)
        if array.shape != (n,):
            raise ValueError(f"{where}: expected shape ({n},), got {array.shape}")
        _check_finite(array, where)
        columns.append(array.tolist())
    name = "holoplan." + "".join(word.capitalize() for word in re.split(r"[/_]", topic) if word)
    schema = {
        "title": name,
        "type": "object",
        "properties": {
            _TIMESTAMP_FIELD: _TIME_SCHEMA,
            **{field: {"type": "number"} for field in fields},
        },
        "required": [_TIMESTAMP_FIELD, *fields],
    }
    message = {_TIMESTAMP_FIELD: {"sec": _INT, "nsec": _INT}, **dict.fromkeys(fields, _FLOAT)}
    return _Channel(
        topic=topic,
        schema_name=name,
        schema=_canonical_json(schema, "series", sort_keys=False).encode(),
        template=_template(message),
        columns=columns,
    )


def _scene_channel(arm_points: NDArray[np.float64], n: int) -> _Channel:
    points = np.asarray(arm_points, dtype=np.float64)
    if points.ndim != 3 or points.shape[0] != n or points.shape[1] < 1 or points.shape[2] != 2:
        raise ValueError(f"arm_points: expected shape ({n}, K, 2) with K >= 1, got {points.shape}")
    _check_finite(points, "arm_points")
    k = points.shape[1]
    position = {"x": _FLOAT, "y": _FLOAT, "z": 0.0}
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
    entity = {
        "timestamp": {"sec": _INT, "nsec": _INT},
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
    message = {"deletions": [], "entities": [entity]}
    # Each sample's (x, y) pairs, flattened, once for the line and once for the spheres.
    flat = points.reshape(n, 2 * k)
    columns = np.concatenate([flat, flat], axis=1).T.tolist()
    return _Channel(
        topic=SCENE_TOPIC,
        schema_name=SCENE_SCHEMA_NAME,
        schema=_scene_update_schema(),
        template=_template(message),
        columns=columns,
    )


@functools.cache
def _scene_update_schema() -> bytes:
    """The vendored official ``foxglove.SceneUpdate`` JSON schema, as shipped."""
    resource = importlib.resources.files(_SCHEMA_PACKAGE) / _SCHEMA_DIR / _SCENE_SCHEMA_FILE
    return resource.read_bytes()


def _template(message: Mapping[str, Any]) -> str:
    text = _canonical_json(message, "message", sort_keys=False)
    for marker, conversion in _MARKERS.items():
        text = text.replace(marker, conversion)
    return text


def _canonical_json(value: Any, where: str, *, sort_keys: bool = True) -> str:
    try:
        return json.dumps(value, sort_keys=sort_keys, separators=(",", ":"), allow_nan=False)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from error


def _metadata(metadata: Mapping[str, str]) -> dict[str, str]:
    for key, value in metadata.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f"metadata: expected str keys and values, got {key!r}: {value!r}")
    return {key: metadata[key] for key in sorted(metadata)}


def _check_finite(array: NDArray[np.float64], where: str) -> None:
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{where}: NaN or infinite values cannot be written as JSON")
