"""Deterministic MCAP logs of a planned motion, readable by Foxglove and Lichtblick.

:func:`write_plan_log` turns sampled plan signals into the bytes of one MCAP file:

* one channel per topic of ``series`` (``/inputs``, ``/joints``, ...), with a flat JSON
  schema named ``holoplan.<TopicName>`` and one JSON message per sample;
* optionally ``/scene``: a ``foxglove.SceneUpdate`` per sample drawing the planar arm
  (a line strip through its points, a sphere at each) in frame ``world``;
* optionally channels of the same kind as ``series``' on time bases of their own
  (``timed_series``: a feedback controller's steps), merged with the others by log time;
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

Speed: the file is laid out here, byte for byte as ``mcap.writer.Writer`` lays out the
same records (the tests replay a log through that writer and compare), but without its
per-message Python calls, and the messages are made without a Python call per message
or per number: orjson writes all the floats of a block of samples in one call (about 20x
faster than ``float.__repr__`` per float; the few it writes differently, magnitudes in
[1e-10, 1e-4), are rewritten to ``float.__repr__``'s text, which the tests check over
every binade), each sample's timestamp is written once for all its messages, and a
block's records are one ``bytes.join`` of each channel's fixed JSON pieces and those
texts, the list of pieces filled by slice assignment. Each float of the arm's points is
written once though the scene shows it twice. Message records and message indexes are
packed with numpy, the other records with struct (a channel's Schema and Channel
records made once and reused). A 401-sample chained log takes about 1.1 ms and the
301-sample arm's about 3.5 ms, half what one ``%`` formatting per message took; most of
what remains is zstd, the join and orjson.

Memory: the file is written as it is made, a block of samples (every channel's
messages; the time bases merged by time) at a time, each chunk compressed into the one
output buffer as soon as it is full; a log's peak is about its size plus one block and
one chunk (the tests' largest arm log, 40 MiB, peaks at about 50 MiB where
materialising every message took 500 MiB).

``service/foxglove_schemas/SceneUpdate.json`` is the official schema of npm
``@foxglove/schemas`` 2.1.0 (``require("@foxglove/schemas/jsonschema").SceneUpdate``
written as ``JSON.stringify(schema, null, 2)``: this release ships the schemas as
JavaScript, no longer as a ``jsonschema/`` folder); ``LICENSE`` beside it is Foxglove's
MIT licence as shipped in the package's earlier releases.
"""

from __future__ import annotations

import collections
import functools
import importlib.resources
import io
import json
import re
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
import zstandard
from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC
from numpy.typing import NDArray

from planner.core.deadline import Deadline, check

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
LIBRARY = "holoplan"
"""MCAP header ``library``: fixed, so the file does not change with the mcap version."""
MCAP_MAGIC = bytes(MCAP0_MAGIC)
"""The bytes that open and close every MCAP file."""
COMPRESSION_NAME = "zstd"
"""Chunk compression: deterministic, the MCAP default, and read by every MCAP reader."""
COMPRESSION_LEVEL = 1
"""zstd level of the chunks. On plan logs it is faster than the library default 3 and
compresses as well or better (benchmarks/storage.py measures the trade-off)."""
CHUNK_SIZE = 1024 * 1024
"""Bytes of uncompressed records after which a chunk is closed (the mcap default)."""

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

# A channel's messages are the json.dumps text of a message whose values are these
# markers, cut at each marker's quoted form into fixed pieces (bytes) between which
# each message's own numbers go: its timestamp's sec and nsec (decimal integers), then
# its floats, each written as float.__repr__ writes it (the shortest text that
# round-trips, exactly what json.dumps writes; see _float_texts). No marker can occur
# in the message otherwise: names are restricted above.
_INT = "\x00int\x00"
_FLOAT = "\x00float\x00"
_MARKER = re.compile("|".join(re.escape(json.dumps(marker)) for marker in (_INT, _FLOAT)))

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
    outlines: Sequence[NDArray[np.float64]] = (),
    deadline: Deadline | None = None,
    timed_series: Sequence[
        tuple[NDArray[np.float64], Mapping[str, Mapping[str, NDArray[np.float64]]]]
    ] = (),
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
    outlines : sequence of ndarray, shape (M_j, 2), m, optional
        Closed outlines drawn in every scene message (obstacles), as LINE_LOOPs of
        entity ``obstacles``; only with ``arm_points``.
    deadline : Deadline, optional
        Checked before each block of samples is made and before each chunk is written.
    timed_series : sequence of (ndarray, shape (M,), s; mapping of topic to (mapping of
            field to ndarray, shape (M,))), optional
        Signals on their own time base (a controller's steps): each group ``(t2,
        topics)`` is written like ``series`` (one channel per topic, same schemas and
        messages), with one message per topic at each of its times ``t2``, M >= 1,
        checked like ``t``; message ``j`` has sequence number ``j``. Topics are unique
        across ``series``, every group and ``/scene`` (with ``arm_points``). Channel ids
        follow ``series``, ``/scene``, then the groups in the given order.

    Messages are in log-time order in the file (as streaming readers want them). Ties
    go to the main time base ``t`` first, its samples in order, each sample's messages
    in ``series`` order then ``/scene``; then to each group of ``timed_series`` in the
    given order, its steps in order, each step's messages in topic order. Without
    ``timed_series`` that is simply sample by sample.

    Returns
    -------
    bytes
        The MCAP file: chunked, zstd-compressed, indexed; the same for the same inputs.

    Raises
    ------
    ValueError
        A shape is wrong, a name is not allowed or taken twice (a topic, or the schema
        name it gives), ``t`` or a group's times decrease, or any value is NaN or
        infinite (JSON has no such numbers; Foxglove's parser rejects them), in the
        arrays or in ``request``.
    TypeError
        ``metadata`` is not str to str, or ``request`` is not JSON-serialisable.
    """
    times = _times(t, "t")
    n = times.size
    channels = [_series_channel(topic, fields, n) for topic, fields in series.items()]
    names = [channel.schema_name for channel in channels]
    if len(set(names)) != len(names):
        raise ValueError(f"series: topics {list(series)} give clashing schema names {names}")
    if arm_points is not None:
        if SCENE_TOPIC in series:
            raise ValueError(f"series: topic {SCENE_TOPIC!r} is reserved for arm_points")
        channels.append(_scene_channel(arm_points, n, outlines))
    elif outlines:
        raise ValueError("outlines: drawn in the scene, which needs arm_points")
    sources = [_Source(_log_times(times), channels)]
    topics = {channel.topic: "series" for channel in channels}
    schema_names = {channel.schema_name: channel.topic for channel in channels}
    for k, (group_t, group) in enumerate(timed_series):
        where = f"timed_series[{k}]"
        group_times = _times(group_t, f"{where} t")
        if not group:
            raise ValueError(f"{where}: expected at least one topic")
        group_channels = []
        for topic, fields in group.items():
            if topic in topics:
                raise ValueError(f"{where}: topic {topic!r} is already in {topics[topic]}")
            channel = _series_channel(topic, fields, group_times.size, where)
            if channel.schema_name in schema_names:
                raise ValueError(
                    f"{where}: topic {topic!r} gives schema name {channel.schema_name!r}, "
                    f"clashing with topic {schema_names[channel.schema_name]!r}"
                )
            topics[topic] = where
            schema_names[channel.schema_name] = topic
            group_channels.append(channel)
        sources.append(_Source(_log_times(group_times), group_channels))
    request_bytes = _canonical_json(request, "request").encode()
    plan_metadata = _metadata(metadata)

    return _encode(
        request=request_bytes, metadata=plan_metadata, sources=sources, deadline=deadline
    )


@dataclass(frozen=True)
class _Channel:
    """One channel to write: its topic, schema, and its messages' text, the fixed
    ``pieces`` of its JSON around each message's own numbers: ``timestamp`` sec and
    nsec, then one float of ``columns`` per slot (``slots``: the column of each, in text
    order; a column may fill several slots, written once)."""

    topic: str
    schema_name: str
    schema: bytes
    pieces: tuple[bytes, ...]
    """The text before sec, between sec and nsec, after nsec, then after each slot."""
    columns: Sequence[NDArray[np.float64]]
    slots: tuple[int, ...]

    @functools.cached_property
    def fixed_size(self) -> int:
        """Bytes of a message other than its numbers."""
        return sum(map(len, self.pieces))


@dataclass(frozen=True)
class _Source:
    """Channels sampled on one time base: one message of each channel per time, the
    message of sample ``i`` with sequence number ``i``."""

    log_times: NDArray[np.uint64]
    """Log and publish times of the samples, non-decreasing, ns."""
    channels: Sequence[_Channel]


def _times(t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
    times = np.asarray(t, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"{where}: expected shape (N,) with N >= 1, got {times.shape}")
    _check_finite(times, where)
    if times[0] < 0.0 or times[-1] > MAX_LOG_TIME_S:
        raise ValueError(f"{where}: expected times in [0, {MAX_LOG_TIME_S:g}] s")
    if np.any(np.diff(times) < 0.0):
        raise ValueError(f"{where}: expected non-decreasing times")
    return times


def _log_times(times: NDArray[np.float64]) -> NDArray[np.uint64]:
    """Log times, ns, of sample times in s (non-decreasing, as the times are)."""
    return np.rint(times * NS_PER_S).astype(np.uint64)


def _series_channel(
    topic: str, fields: Mapping[str, NDArray[np.float64]], n: int, argument: str = "series"
) -> _Channel:
    if _TOPIC.fullmatch(topic) is None:
        raise ValueError(
            f"{argument}: topic {topic!r} is not lower-case '/'-separated words like '/task_state'"
        )
    if not fields:
        raise ValueError(f"{argument}[{topic!r}]: expected at least one field")
    columns: list[NDArray[np.float64]] = []
    for field, values in fields.items():
        where = f"{argument}[{topic!r}][{field!r}]"
        if _FIELD.fullmatch(field) is None or field == _TIMESTAMP_FIELD:
            raise ValueError(f"{where}: field names are identifiers other than 'timestamp'")
        array = np.asarray(values, dtype=np.float64)
        if array.shape != (n,):
            raise ValueError(f"{where}: expected shape ({n},), got {array.shape}")
        _check_finite(array, where)
        columns.append(array)
    name, schema, pieces = _series_layout(topic, tuple(fields))
    return _Channel(
        topic=topic,
        schema_name=name,
        schema=schema,
        pieces=pieces,
        columns=columns,
        slots=tuple(range(len(columns))),
    )


@functools.lru_cache(maxsize=256)
def _series_layout(topic: str, fields: tuple[str, ...]) -> tuple[str, bytes, tuple[bytes, ...]]:
    """Schema name, schema and message pieces of a series channel (valid names): the
    same for every log with these topic and fields, so made once."""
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
    return (
        name,
        _canonical_json(schema, "schema", sort_keys=False).encode(),
        _pieces(message, len(fields)),
    )


def _scene_channel(
    arm_points: NDArray[np.float64], n: int, outlines: Sequence[NDArray[np.float64]] = ()
) -> _Channel:
    points = np.asarray(arm_points, dtype=np.float64)
    if points.ndim != 3 or points.shape[0] != n or points.shape[1] < 1 or points.shape[2] != 2:
        raise ValueError(f"arm_points: expected shape ({n}, K, 2) with K >= 1, got {points.shape}")
    _check_finite(points, "arm_points")
    k = points.shape[1]
    drawn = tuple(_outline_points(outline, j) for j, outline in enumerate(outlines))
    # Each sample's (x, y) pairs, flattened, written once and used twice: for the
    # spheres, then for the line.
    flat = points.reshape(n, 2 * k)
    return _Channel(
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
    _check_finite(points, f"outlines[{k}]")
    return points.tobytes()


@functools.lru_cache(maxsize=64)
def _scene_pieces(k: int, outlines: tuple[bytes, ...]) -> tuple[bytes, ...]:
    """The message pieces of ``/scene`` for an arm of ``k`` points among these outlines
    (``_outline_points``): the same for every log of such an arm among such obstacles,
    so made once."""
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
    entities = [entity]
    if outlines:
        points = [np.frombuffer(outline, dtype=np.float64).reshape(-1, 2) for outline in outlines]
        entities.append(_outline_entity([p.tolist() for p in points]))
    message = {"deletions": [], "entities": entities}
    return _pieces(message, 4 * k)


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


def _pieces(message: Mapping[str, Any], floats: int) -> tuple[bytes, ...]:
    """The JSON text of ``message`` cut at its markers: its sec and nsec, then ``floats``
    floats."""
    text = _canonical_json(message, "message", sort_keys=False)
    markers = _MARKER.findall(text)
    assert markers == [json.dumps(_INT)] * 2 + [json.dumps(_FLOAT)] * floats, markers
    pieces = tuple(piece.encode() for piece in _MARKER.split(text))
    assert pieces[1] == _NSEC_PIECE, pieces[1]
    return pieces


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
    if not np.isfinite(array).all():
        raise ValueError(f"{where}: NaN or infinite values cannot be written as JSON")


# -- the MCAP container ----------------------------------------------------------------
#
# The layout is exactly what ``mcap.writer.Writer(chunk_size=CHUNK_SIZE, enable_crcs=True,
# enable_data_crcs=True)`` writes for the calls start, add_attachment, add_metadata,
# (register_schema, register_channel) per channel, then add_message in file order, with
# chunks at COMPRESSION_LEVEL: magic, header, attachment, metadata, chunks (the first
# opening with every schema and channel), each followed by its message indexes, data
# end, then the summary (schemas, channels, statistics, chunk, attachment and metadata
# indexes, summary offsets), footer and magic. The per-message work, most of the time
# of a log with thousands of messages, is done in numpy instead of one Python call per
# field: message records and message indexes are packed as structured arrays. The rare
# records are packed with struct as ``mcap.records`` writes them.
#
# Memory: the messages are made BLOCK_SAMPLES samples at a time (every channel's), cut
# into the chunks they fill, and dropped once those chunks are compressed into the
# output; only the open chunk's records wait for the next block. So a log's peak is its
# output plus about one block and one chunk, whatever its length. With several time
# bases (sources), a block is the next BLOCK_SAMPLES samples of their merge by time, ties
# in source order, found among the next BLOCK_SAMPLES of each (``_blocks``). Where the
# chunks are cut depends on the record sizes only, never on the blocks: BLOCK_SAMPLES
# changes no byte of the file. Message indexes and the statistics' message counts list
# channels in the order of their first message (in a chunk, in the file), as mcap's
# writer does.

BLOCK_SAMPLES = 512
"""Samples whose messages (every channel's) are made at a time, counted over all time
bases: ~1.4 MB of records for the arm. The tests' 100,001-sample arm log (random
values, 40 MiB) peaks (tracemalloc) 10 MiB above its own size with it, 5 MiB with 128
(and takes 15% longer) and 56 MiB with 4096 (no faster): a block's texts and the list of
its pieces live until its records are joined."""

_MESSAGE_HEADER = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel_id", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)
"""A Message record up to its data: opcode, record length, then the message fields."""
_RECORD_START_SIZE = 1 + 8
"""Bytes of a record before its fields: opcode, then the fields' length."""
_MESSAGE_FIELDS_SIZE = _MESSAGE_HEADER.itemsize - _RECORD_START_SIZE
"""Bytes of a Message record's fields before its data (channel id to publish time)."""
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
"""One entry of a MessageIndex record: a message's log time and offset in its chunk."""
_MESSAGE_INDEX_START = struct.Struct("<BQHI")
"""A MessageIndex record up to its entries: opcode, length, channel id, entries' bytes."""
_CHUNK_START = struct.Struct(f"<BQQQQII{len(COMPRESSION_NAME)}sQ")
"""A Chunk record up to its compressed records: opcode, length, start and end times,
uncompressed size and CRC, the compression's name (length-prefixed), records' bytes."""
_CHUNK_FIELDS_SIZE = _CHUNK_START.size - 9
"""Bytes of a Chunk record's fields before its compressed records."""
_RECORD_START = struct.Struct("<BQ")
"""A record up to its fields: opcode, fields' length."""
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_ATTACHMENT_INDEX_TIMES = struct.Struct("<QQQQQ")
"""An AttachmentIndex up to its names: offset, length, log and create times, data size."""
_CHANNEL_COUNT = struct.Struct("<HQ")
"""An entry of the Statistics' channel message counts: channel id, messages."""
_STATISTICS_FIELDS = struct.Struct("<QHIIIIQQI")
"""Statistics up to its channel message counts: messages, schemas, channels,
attachments, metadata, chunks, start and end times, the counts' length."""
_MESSAGE_INDEX_OFFSET = struct.Struct("<HQ")
"""An entry of a ChunkIndex's message index offsets: channel id, offset."""
_CHUNK_INDEX_START = struct.Struct("<QQQQI")
"""A ChunkIndex up to its message index offsets: start and end times, chunk offset and
length, the offsets' length."""
_SUMMARY_OFFSET_FIELDS = struct.Struct("<BQQ")
"""A SummaryOffset's fields: group opcode, start and length."""
_FOOTER_START = struct.Struct("<BQQQ")
"""A Footer record up to its CRC, which covers these bytes too."""
_FOOTER_FIELDS_SIZE = 8 + 8 + 4
"""Bytes of a Footer record's fields: summary start, summary offset start, CRC."""


def _encode(
    *,
    request: bytes,
    metadata: dict[str, str],
    sources: Sequence[_Source],
    deadline: Deadline | None = None,
) -> bytes:
    """The MCAP file: one message per channel and sample of each source, in time order.

    Channels are numbered from 1 (each with its own schema, of the same id) source by
    source. The message of a source's channel at its sample ``i`` is the channel's
    message at sample ``i``, logged and published at the source's ``log_times[i]`` ns
    with sequence number ``i``. Samples are merged by log time, ties in source order,
    each sample's messages in channel order.
    """
    out = _Output()
    out.add(MCAP_MAGIC)
    out.add(_HEADER_RECORD)
    names = _string(REQUEST_ATTACHMENT) + _string(REQUEST_MEDIA_TYPE)
    # Log and create times 0, the name and media type, the data; then the CRC of those.
    fields = _U64.pack(0) * 2 + names + _U64.pack(len(request)) + request
    attachment = _record(Opcode.ATTACHMENT, fields, _U32.pack(zlib.crc32(fields)))
    attachment_offset = out.add(attachment)
    attachment_index = _record(
        Opcode.ATTACHMENT_INDEX,
        _ATTACHMENT_INDEX_TIMES.pack(attachment_offset, len(attachment), 0, 0, len(request)),
        names,
    )
    metadata_record = _record(Opcode.METADATA, _string(METADATA_NAME), _string_map(metadata))
    metadata_index = _record(
        Opcode.METADATA_INDEX,
        _U64.pack(out.add(metadata_record)),
        _U64.pack(len(metadata_record)),
        _string(METADATA_NAME),
    )
    channels = [channel for source in sources for channel in source.channels]
    definitions = [
        _definitions(number, channel.schema_name, channel.schema, channel.topic)
        for number, channel in enumerate(channels, start=1)
    ]
    schemas = b"".join(schema for schema, _ in definitions)
    channel_records = b"".join(channel for _, channel in definitions)

    chunks = _Chunks(out, b"".join(map(b"".join, definitions)), deadline)
    first_ids = np.cumsum([1] + [len(source.channels) for source in sources])
    counts: dict[int, int] = {}
    written = [
        (source, int(first_id))
        for source, first_id in zip(sources, first_ids, strict=False)
        if source.channels
    ]
    for source, first_id in written:
        for number in range(first_id, first_id + len(source.channels)):
            counts[number] = source.log_times.size
    for parts, order in _blocks([source.log_times for source, _ in written]):
        check(deadline, "the log")
        chunks.add(
            _Block([(*written[s], start, stop) for s, (start, stop) in enumerate(parts)], order)
        )
    chunks.finish()
    out.add(_record(Opcode.DATA_END, _U32.pack(out.crc)))

    if chunks.indexes:
        start_time, end_time = chunks.start_time, chunks.end_time
    else:  # no channel: the main time base's span, as for a log of messages
        start_time = int(sources[0].log_times.min())
        end_time = int(sources[0].log_times.max())
    # In the order of each channel's first message, as mcap's writer counts them.
    channel_counts = b"".join(_CHANNEL_COUNT.pack(number, counts[number]) for number in chunks.seen)
    statistics = _record(
        Opcode.STATISTICS,
        _STATISTICS_FIELDS.pack(
            sum(counts.values()),
            len(channels),  # schemas
            len(channels),
            1,  # attachments
            1,  # metadata
            len(chunks.indexes),
            start_time,
            end_time,
            len(channel_counts),
        ),
        channel_counts,
    )
    summary_start = out.offset
    summary = bytearray()
    offsets: list[bytes] = []
    for opcode, group in (
        (Opcode.SCHEMA, schemas),
        (Opcode.CHANNEL, channel_records),
        (Opcode.STATISTICS, statistics),
        (Opcode.CHUNK_INDEX, b"".join(chunks.indexes)),
        (Opcode.ATTACHMENT_INDEX, attachment_index),
        (Opcode.METADATA_INDEX, metadata_index),
    ):
        offsets.append(
            _record(
                Opcode.SUMMARY_OFFSET,
                _SUMMARY_OFFSET_FIELDS.pack(opcode, summary_start + len(summary), len(group)),
            )
        )
        summary += group
    summary_offset_start = summary_start + len(summary)
    summary += b"".join(offsets)
    footer_start = _FOOTER_START.pack(
        Opcode.FOOTER, _FOOTER_FIELDS_SIZE, summary_start, summary_offset_start
    )
    summary_crc = zlib.crc32(footer_start, zlib.crc32(summary))
    out.add(summary)
    out.add(footer_start + _U32.pack(summary_crc))
    out.add(MCAP_MAGIC)
    return out.getvalue()


class _Output:
    """The file being written, its length and the CRC of what was added so far.

    One growing buffer: ``getvalue`` hands it over as the file without a copy (CPython's
    ``BytesIO`` shares its buffer with the first ``getvalue``), so the file is never
    held twice.
    """

    def __init__(self) -> None:
        self._file = io.BytesIO()
        self.offset = 0
        """Bytes written so far, B."""
        self.crc = 0
        """CRC-32 of the bytes written so far (the data section's, before DataEnd)."""

    def add(self, data: bytes | bytearray) -> int:
        """Append ``data``; its offset in the file."""
        offset = self.offset
        self._file.write(data)
        self.offset += len(data)
        self.crc = zlib.crc32(data, self.crc)
        return offset

    def getvalue(self) -> bytes:
        """The whole file; nothing may be added after."""
        value = self._file.getvalue()
        self._file.close()
        return value


def _blocks(
    times: Sequence[NDArray[np.uint64]],
) -> Iterator[tuple[list[tuple[int, int]], NDArray[np.intp] | None]]:
    """The samples of time bases ``times``, merged by time (ties in the order of
    ``times``), BLOCK_SAMPLES at a time: each block as the range ``(start, stop)`` it
    takes of every time base, and which time base each of its samples is from, in
    merged order (None when all are from one).

    The first BLOCK_SAMPLES merged samples are among the next BLOCK_SAMPLES of each
    time base, so each block merges only those: whatever the block size, the samples
    come in the same order.
    """
    block = BLOCK_SAMPLES
    positions = [0] * len(times)
    while True:
        candidates = [
            base[position : position + block]
            for base, position in zip(times, positions, strict=True)
        ]
        sizes = [candidate.size for candidate in candidates]
        busy = [index for index, size in enumerate(sizes) if size]
        if not busy:
            return
        order: NDArray[np.intp] | None = None
        if len(busy) == 1:
            taken = [0] * len(times)
            taken[busy[0]] = sizes[busy[0]]
        else:
            labels = np.repeat(np.arange(len(times)), sizes)
            order = labels[np.argsort(np.concatenate(candidates), kind="stable")[:block]]
            taken = np.bincount(order, minlength=len(times)).tolist()
        yield [(p, p + k) for p, k in zip(positions, taken, strict=True)], order
        positions = [p + k for p, k in zip(positions, taken, strict=True)]


class _Block:
    """The message records of a block of samples, in file order: sample by sample in the
    merged order of ``_blocks``, each sample's messages in channel order, so that
    streaming readers see the messages in log-time order.

    ``parts`` holds, for each time base, its source, its first channel's id and the
    range ``(start, stop)`` of its samples in the block; ``order`` says which part each
    sample of the block is from (None: all from one). ``data`` is the records back to
    back; offsets (``starts``, ``ends``) are in bytes from its start.
    """

    def __init__(
        self, parts: Sequence[tuple[_Source, int, int, int]], order: NDArray[np.intp] | None
    ) -> None:
        made = [_records(*part) for part in parts]
        data = b"".join(records for records, _ in made)
        header = np.concatenate([headers for _, headers in made])
        self.count = header.size
        record_sizes = header["length"] + np.uint64(_RECORD_START_SIZE)
        if order is not None:
            # Message m of the block is message permutation[m] of the parts, back to back.
            widths = np.array([len(source.channels) for source, *_ in parts], dtype=np.intp)
            lengths = np.array([stop - start for *_, start, stop in parts], dtype=np.intp)
            firsts = np.cumsum(widths * lengths) - widths * lengths
            ranks = np.empty(order.size, dtype=np.intp)
            for part in range(len(parts)):
                mine = order == part
                ranks[mine] = np.arange(np.count_nonzero(mine))
            counts = widths[order]
            ends = np.cumsum(counts)
            permutation = np.repeat(firsts[order] + ranks * counts - (ends - counts), counts)
            permutation += np.arange(self.count)
            stops = np.cumsum(record_sizes, dtype=np.uint64)
            begins = (stops - record_sizes)[permutation].tolist()
            data = b"".join(
                [data[a:b] for a, b in zip(begins, stops[permutation].tolist(), strict=True)]
            )
            header = header[permutation]
            record_sizes = record_sizes[permutation]
        self.data = data
        self.header = header
        self.ends: NDArray[np.uint64] = np.cumsum(record_sizes, dtype=np.uint64)
        self.starts: NDArray[np.uint64] = self.ends - record_sizes

    def records(self, start: int, stop: int) -> bytes:
        """Records ``start:stop``, concatenated."""
        return self.data[int(self.starts[start]) : int(self.ends[stop - 1])]


def _records(
    source: _Source, first_id: int, start: int, stop: int
) -> tuple[bytes, NDArray[np.void]]:
    """The message records of samples ``start:stop`` of ``source``, back to back, sample
    by sample, each sample's in channel order (ids from ``first_id``); and their headers.

    Every number is written once, all of a kind in one call (a sample's timestamp once
    for all its messages), and the records are joined once: the list of their pieces
    is one sample's layout repeated, each varying piece filled in for all samples at
    once by slice assignment (a record's header with its message's opening, its
    timestamp, each float).
    """
    channels = source.channels
    times = source.log_times[start:stop]
    n = times.size
    width = len(channels)
    header = np.empty(n * width, dtype=_MESSAGE_HEADER)
    if n == 0:
        return b"", header
    stamps = _stamp_texts(times)
    stamp_sizes = _sizes(stamps) - np.uint64(len(_NSEC_PIECE))
    values = np.array([column[start:stop] for channel in channels for column in channel.columns])
    texts, text_sizes = _float_texts(values)
    text_sizes = text_sizes.reshape(-1, n)
    layout: list[bytes | None] = []
    """One sample's records: None where they differ by sample, filled in below."""
    fills: list[tuple[int, list[bytes]]] = []
    openings: list[int] = []
    sizes = np.empty((n, width), dtype=np.uint64)
    first = 0
    for c, channel in enumerate(channels):
        openings.append(len(layout))
        fills.append((len(layout) + 1, stamps))
        layout += [None, None, channel.pieces[2]]
        for slot, piece in zip(channel.slots, channel.pieces[3:], strict=True):
            column = first + slot
            fills.append((len(layout), texts[column * n : (column + 1) * n]))
            layout += [None, piece]
        rows = first + np.array(channel.slots, dtype=np.intp)
        sizes[:, c] = channel.fixed_size + stamp_sizes + text_sizes[rows].sum(axis=0)
        first += len(channel.columns)
    header["opcode"] = Opcode.MESSAGE
    header["length"] = sizes.ravel() + np.uint64(_MESSAGE_FIELDS_SIZE)
    header["channel_id"] = np.tile(np.arange(first_id, first_id + width, dtype=np.uint16), n)
    header["sequence"] = np.repeat(np.arange(start, stop, dtype=np.uint32), width)
    header["log_time"] = np.repeat(times, width)
    header["publish_time"] = header["log_time"]
    header_bytes = header.view(np.uint8).reshape(n, width, _MESSAGE_HEADER.itemsize)
    for c, channel in enumerate(channels):
        opening = np.frombuffer(channel.pieces[0], dtype=np.uint8)
        joined = np.empty((n, _MESSAGE_HEADER.itemsize + opening.size), dtype=np.uint8)
        joined[:, : _MESSAGE_HEADER.itemsize] = header_bytes[:, c]
        joined[:, _MESSAGE_HEADER.itemsize :] = opening
        fills.append((openings[c], joined.view(f"V{joined.shape[1]}").ravel().tolist()))
    stride = len(layout)
    pieces = layout * n
    for position, texts_of_samples in fills:
        pieces[position::stride] = texts_of_samples
    return b"".join(pieces), header  # type: ignore[arg-type]


_NSEC_PIECE = b',"nsec":'
"""The text between a message's ``timestamp.sec`` and ``nsec`` (every channel's)."""


def _stamp_texts(times: NDArray[np.uint64]) -> list[bytes]:
    """The text from ``timestamp.sec`` to ``nsec`` of messages at ``times`` ns (not
    empty): ``sec,"nsec":nsec``."""
    stamps = np.stack([times // NS_PER_S, times % NS_PER_S], axis=1)
    text = orjson.dumps(stamps, option=orjson.OPT_SERIALIZE_NUMPY)[2:-2]  # a],[b],[...
    return text.replace(b"],[", b" ").replace(b",", _NSEC_PIECE).split(b" ")


# orjson writes each float64 with float.__repr__'s digits (both give the shortest text
# that round-trips, the nearest such when there are several) and layout, except in
# 1e-9 <= |x| < 1e-4: it writes 1e-05 <= |x| < 1e-04 positionally (0.000012 where
# Python writes 1.2e-05), and a one-digit exponent without its leading zero (1e-7 where
# Python writes 1e-07). These rewrite those forms, in a text of such values only, as
# Python writes them; the tests hold the result to float.__repr__ over every binade.
_REWRITTEN = (1e-10, 1e-4)
"""Magnitudes whose orjson text is rewritten: the above with a margin below (where
orjson's exponents have two digits, like Python's)."""
_ORJSON_SHORT_EXPONENT = re.compile(rb"e-([0-9])(?![0-9])")
_ORJSON_POSITIONAL = re.compile(rb"0\.0000([1-9])([0-9]+)")
_ORJSON_POSITIONAL_DIGIT = re.compile(rb"0\.0000([1-9])(?![0-9])")


def _float_texts(values: NDArray[np.float64]) -> tuple[list[bytes], NDArray[np.uint64]]:
    """``float.__repr__`` of each of ``values`` (C order, not empty), ASCII, and the
    length of each.

    orjson writes the whole array in one call, about 20x faster than one
    ``float.__repr__`` call per value; the few values it writes otherwise are then
    rewritten together.
    """
    flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
    text = orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY)
    # The texts end at the commas and at the closing bracket; the first starts at 1.
    ends = np.flatnonzero(np.frombuffer(text, dtype=np.uint8) == _COMMA).astype(np.uint64)
    sizes = np.empty(flat.size, dtype=np.uint64)
    sizes[:-1] = ends
    sizes[-1] = len(text) - 1
    sizes[1:] -= ends + np.uint64(1)
    sizes[0] -= 1
    texts = text[1:-1].split(b",")
    magnitudes = np.abs(flat)
    low, high = _REWRITTEN
    odd = np.flatnonzero((magnitudes >= low) & (magnitudes < high))
    if odd.size:
        where = odd.tolist()
        rewritten = b",".join([texts[i] for i in where])
        rewritten = _ORJSON_SHORT_EXPONENT.sub(rb"e-0\1", rewritten)
        rewritten = _ORJSON_POSITIONAL.sub(rb"\1.\2e-05", rewritten)
        rewritten = _ORJSON_POSITIONAL_DIGIT.sub(rb"\1e-05", rewritten)
        fixed = rewritten.split(b",")
        collections.deque(map(texts.__setitem__, where, fixed), maxlen=0)
        sizes[odd] = _sizes(fixed)
    return texts, sizes


_COMMA = ord(",")


def _sizes(texts: list[bytes]) -> NDArray[np.uint64]:
    return np.fromiter(map(len, texts), dtype=np.uint64, count=len(texts))


class _Chunks:
    """The chunks of the file, written to ``out`` as blocks of messages fill them, each
    followed by its message indexes; the first opens with the schemas and channels.

    Chunks are cut where mcap's writer cuts them: a chunk is closed after the message
    that takes its uncompressed size (opening included) past CHUNK_SIZE.
    """

    def __init__(self, out: _Output, opening: bytes, deadline: Deadline | None) -> None:
        self._out = out
        self._deadline = deadline
        self._parts: list[bytes] = [opening]
        """The open chunk's uncompressed records so far."""
        self._size = len(opening)
        """Their bytes, B."""
        self._times: list[NDArray[np.uint64]] = []
        self._ids: list[NDArray[np.uint16]] = []
        self._offsets: list[NDArray[np.uint64]] = []
        """Log times, channel ids and offsets in the chunk of its messages so far."""
        self.indexes: list[bytes] = []
        """The ChunkIndex record of each chunk written."""
        self.start_time = 2**64
        self.end_time = 0
        """The earliest and latest log time of the messages written, ns."""
        self.seen: dict[int, None] = {}
        """The ids of the channels with a message written, in the order of their first."""

    def add(self, block: _Block) -> None:
        """Add the block's messages, writing every chunk they fill."""
        first = 0
        while first < block.count:
            # The first message whose end takes the open chunk past CHUNK_SIZE closes it.
            limit = max(0, CHUNK_SIZE - self._size + int(block.starts[first]))
            last = max(first, int(np.searchsorted(block.ends, limit, side="right")))
            stop = min(last + 1, block.count)
            self._offsets.append(
                block.starts[first:stop] - block.starts[first] + np.uint64(self._size)
            )
            self._times.append(block.header["log_time"][first:stop])
            self._ids.append(block.header["channel_id"][first:stop])
            self._parts.append(block.records(first, stop))
            self._size += int(block.ends[stop - 1] - block.starts[first])
            if last < block.count:
                self._write()
            first = stop

    def finish(self) -> None:
        """Write the open chunk, if it holds any message."""
        if self._times:
            self._write()

    def _write(self) -> None:
        """Write the open chunk and its message indexes, and open a new one."""
        check(self._deadline, "the log")
        out = self._out
        records = b"".join(self._parts)
        self._parts = []
        times = np.concatenate(self._times)
        ids = np.concatenate(self._ids)
        offsets = np.concatenate(self._offsets)
        self._size, self._times, self._ids, self._offsets = 0, [], [], []
        # A compressor per chunk: ZstdCompressor objects must not be shared between threads.
        compressed = zstandard.ZstdCompressor(level=COMPRESSION_LEVEL).compress(records)
        start_time, end_time = int(times.min()), int(times.max())
        chunk_start = out.add(
            _CHUNK_START.pack(
                Opcode.CHUNK,
                _CHUNK_FIELDS_SIZE + len(compressed),
                start_time,
                end_time,
                len(records),
                zlib.crc32(records),
                len(COMPRESSION_NAME),
                COMPRESSION_NAME.encode(),
                len(compressed),
            )
        )
        out.add(compressed)
        chunk_length = out.offset - chunk_start
        index_offsets: dict[int, int] = {}
        index_start = out.offset
        # One message index per channel, in the order of the channel's first message.
        present, firsts = np.unique(ids, return_index=True)
        for channel_id in present[np.argsort(firsts)].tolist():
            self.seen.setdefault(channel_id)
            mine = ids == channel_id
            entries = np.empty(int(mine.sum()), dtype=_INDEX_ENTRY)
            entries["log_time"] = times[mine]
            entries["offset"] = offsets[mine]
            body = entries.tobytes()
            index_offsets[channel_id] = out.add(
                _MESSAGE_INDEX_START.pack(
                    Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body)
                )
                + body
            )
        self.start_time = min(self.start_time, start_time)
        self.end_time = max(self.end_time, end_time)
        offsets_of_indexes = b"".join(
            _MESSAGE_INDEX_OFFSET.pack(channel_id, offset)
            for channel_id, offset in index_offsets.items()
        )
        self.indexes.append(
            _record(
                Opcode.CHUNK_INDEX,
                _CHUNK_INDEX_START.pack(
                    start_time,
                    end_time,
                    chunk_start,
                    chunk_length,
                    len(offsets_of_indexes),
                ),
                offsets_of_indexes,
                _U64.pack(out.offset - index_start),
                _string(COMPRESSION_NAME),
                _U64.pack(len(compressed)),
                _U64.pack(len(records)),
            )
        )


def _record(opcode: int, *fields: bytes) -> bytes:
    """A record: its opcode, its fields' length, its fields."""
    body = b"".join(fields)
    return _RECORD_START.pack(opcode, len(body)) + body


def _string(value: str) -> bytes:
    """An MCAP string: its UTF-8 length, then its UTF-8 bytes."""
    data = value.encode()
    return _U32.pack(len(data)) + data


def _string_map(mapping: Mapping[str, str]) -> bytes:
    """An MCAP map of strings to strings: its entries' length, then key, value, ..."""
    body = b"".join([_string(key) + _string(value) for key, value in mapping.items()])
    return _U32.pack(len(body)) + body


@functools.lru_cache(maxsize=256)
def _definitions(number: int, name: str, schema: bytes, topic: str) -> tuple[bytes, bytes]:
    """The Schema and Channel records of channel ``number`` (its schema's id too): the
    same in the first chunk and in the summary, and for every log of such channels."""
    schema_record = _record(
        Opcode.SCHEMA,
        _U16.pack(number),
        _string(name),
        _string(SCHEMA_ENCODING),
        _U32.pack(len(schema)),
        schema,
    )
    channel_record = _record(
        Opcode.CHANNEL,
        _U16.pack(number) * 2,  # channel id, schema id
        _string(topic),
        _string(MESSAGE_ENCODING),
        _string_map({}),
    )
    return schema_record, channel_record


_HEADER_RECORD = _record(Opcode.HEADER, _string(""), _string(LIBRARY))
"""The file's Header record: no profile, library LIBRARY."""
