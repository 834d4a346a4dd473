"""The channels of an MCAP log as the writer takes them: a topic, a JSON schema, and the
text of its messages cut into fixed pieces around each message's own numbers (or, for
ROS 2, a fixed binary message with its numbers at fixed offsets); the time bases they
are sampled on; and the flat ``holoplan.<TopicName>`` channels of named signals. The
design is in docs/mcap.md.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

NS_PER_S = 1_000_000_000
MAX_LOG_TIME_S = 1.8e10
"""Largest sample time, s: its nanoseconds stay below 2**64 (uint64 log time)."""

_TOPIC = re.compile(r"(/[a-z][a-z0-9_]*)+")
_FIELD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_TIMESTAMP_FIELD = "timestamp"

# A channel's messages are the json.dumps text of a message whose values are these
# markers, cut at each marker's quoted form into fixed pieces (bytes) between which
# each message's own numbers go: its timestamp's sec and nsec (decimal integers), then
# its floats, each written as float.__repr__ writes it (the shortest text that
# round-trips, exactly what json.dumps writes; see service.artefacts.number_text). No
# marker can occur in the message otherwise: names are restricted above.
INT_MARKER = "\x00int\x00"
FLOAT_MARKER = "\x00float\x00"
_MARKER = re.compile(
    "|".join(re.escape(json.dumps(marker)) for marker in (INT_MARKER, FLOAT_MARKER))
)

NSEC_PIECE = b',"nsec":'
"""The text between a message's ``timestamp.sec`` and ``nsec`` (every channel's)."""

_TIME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": NS_PER_S - 1},
    },
    "required": ["sec", "nsec"],
}


@dataclass(frozen=True)
class Channel:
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
    schema_encoding: ClassVar[str] = "jsonschema"
    message_encoding: ClassVar[str] = "json"
    metadata: ClassVar[tuple[tuple[str, str], ...]] = ()

    @functools.cached_property
    def fixed_size(self) -> int:
        """Bytes of a message other than its numbers."""
        return sum(map(len, self.pieces))


@dataclass(frozen=True)
class BinaryChannel:
    """One channel of fixed-size binary messages (ROS 2 CDR): every message is
    ``template`` with, at each of ``fields``' byte offsets, that field's value at the
    sample (``(offset, dtype, values)``: a little-endian numpy dtype such as ``"<f8"``,
    one value per sample of the time base)."""

    topic: str
    schema_name: str
    schema: bytes
    template: bytes
    fields: Sequence[tuple[int, str, NDArray[Any]]]
    schema_encoding: str = "ros2msg"
    message_encoding: str = "cdr"
    metadata: tuple[tuple[str, str], ...] = ()
    """The channel record's metadata, ``(key, value)`` pairs in order."""

    def rows(self, start: int, stop: int) -> NDArray[np.uint8]:
        """The messages of samples ``start:stop``, shape (stop - start, len(template))."""
        template = np.frombuffer(self.template, dtype=np.uint8)
        out = np.tile(template, (stop - start, 1))
        for offset, dtype, values in self.fields:
            part = np.ascontiguousarray(values[start:stop], dtype=dtype)
            width = part.dtype.itemsize
            out[:, offset : offset + width] = part.view(np.uint8).reshape(-1, width)
        return out


@dataclass(frozen=True)
class Source:
    """Channels sampled on one time base: one message of each channel per time, the
    message of sample ``i`` with sequence number ``i``."""

    log_times: NDArray[np.uint64]
    """Log and publish times of the samples, non-decreasing, ns."""
    channels: Sequence[Channel] | Sequence[BinaryChannel]
    """The channels: all JSON or all binary."""


def log_times(times: NDArray[np.float64]) -> NDArray[np.uint64]:
    """Log times, ns, of sample times in s (non-decreasing, as the times are)."""
    return np.rint(times * NS_PER_S).astype(np.uint64)


def series_channel(
    topic: str, fields: Mapping[str, NDArray[np.float64]], n: int, argument: str = "series"
) -> Channel:
    """The channel of named signals ``fields`` of ``n`` samples each: schema
    ``holoplan.<TopicName>``, one number per field beside ``timestamp`` in every message
    (``argument``: the caller's argument, for errors)."""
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
        check_finite(array, where)
        columns.append(array)
    name, schema, pieces = _series_layout(topic, tuple(fields))
    return Channel(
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
    message = {
        _TIMESTAMP_FIELD: {"sec": INT_MARKER, "nsec": INT_MARKER},
        **dict.fromkeys(fields, FLOAT_MARKER),
    }
    return (
        name,
        canonical_json(schema, "schema", sort_keys=False).encode(),
        message_pieces(message, len(fields)),
    )


def message_pieces(message: Mapping[str, Any], floats: int) -> tuple[bytes, ...]:
    """The JSON text of ``message`` cut at its markers: its sec and nsec, then ``floats``
    floats."""
    text = canonical_json(message, "message", sort_keys=False)
    markers = _MARKER.findall(text)
    assert markers == [json.dumps(INT_MARKER)] * 2 + [json.dumps(FLOAT_MARKER)] * floats, markers
    pieces = tuple(piece.encode() for piece in _MARKER.split(text))
    assert pieces[1] == NSEC_PIECE, pieces[1]
    return pieces


def canonical_json(value: Any, where: str, *, sort_keys: bool = True) -> str:
    """Compact JSON text of ``value``, keys sorted unless told; ValueError (naming
    ``where``) for NaN or infinity, which JSON has not."""
    try:
        return json.dumps(value, sort_keys=sort_keys, separators=(",", ":"), allow_nan=False)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from error


def check_finite(array: NDArray[np.float64], where: str) -> None:
    """ValueError (naming ``where``) unless every value is finite."""
    if not np.isfinite(array).all():
        raise ValueError(f"{where}: NaN or infinite values cannot be written as JSON")
